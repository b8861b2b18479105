"""Protocol tests: DriveSystem against the simulated drives on a real python-can bus
(in-process virtual by default; set MOLDCLEAN_CAN_INTERFACE/CHANNEL for vcan0)."""
import dataclasses

import numpy as np
import pytest
from drv_support import (
    SIM_SYNC_LOSS_PERIODS,
    START,
    applied_rows,
    axis,
    feedback_reaches,
    last_answered_sync,
    make_config,
    ramp,
    running,
    strict_tpdo_timeout,
    wait_state,
)

from drivers.config import BusConfig
from drivers.errors import ConfigError, DriveError, DriveFault, DriveTimeout, SdoAbort, StreamRefused
from drivers.protocol import codec
from drivers.protocol.cia402 import State
from drivers.sim import SimulatedDrives
from drivers.system import DriveSystem
from drivers.transport.virtual_io import open_can


def stream_rows(sim, handle, n):
    return applied_rows(sim, handle.first_sync, n)


def test_commission_writes_and_reads_back(config):
    with running(config, enable=False) as (sim, ds):
        for a in config.axes:
            node = sim.node(a.node_id)
            assert node._get(0x6060) == 8 and node._get(0x6061) == 8
            assert node._get(0x1006) == config.cycle_us
            assert node._get(0x1017) == config.drive_heartbeat_ms
            assert node._get(0x1016, 1) == (127 << 16) | config.heartbeat_timeout_ms
            assert node._get(0x6007) == 3
            assert node._get(0x6065) == a.following_error_window
            assert node._get(0x6085) == a.quick_stop_decel
            assert node._get(0x1A00, 1) == 0x60410010 and node._get(0x1A00, 2) == 0x60640020
            assert node._get(0x1800, 2) == 1 and node._get(0x1400, 2) == 1
            assert all(node._get(0x1800 + k, 1) & 0x80000000 for k in (1, 2, 3))
            assert node.nmt.name == "OPERATIONAL"
        snap = ds.snapshot()
        assert snap.cycling and all(d.heartbeat_state == "operational" for d in snap.drives)


def test_commission_names_missing_node(can_channel):
    cfg = make_config(*can_channel)
    sim = SimulatedDrives(can_channel, (1, 2, 4))
    with sim, DriveSystem(cfg) as ds:
        with pytest.raises(DriveTimeout, match=r"node\(s\) \[3\]") as ei:
            ds.commission(timeout_s=0.5)
        assert ei.value.node_id == 3


def test_sdo_abort_on_unknown_object(config):
    with running(config, enable=False) as (sim, ds):
        with pytest.raises(SdoAbort) as ei:
            ds._sdo.upload(1, 0x2345, 0, "u32")
        assert ei.value.code == 0x06020000
        with pytest.raises(SdoAbort) as ei:
            ds._sdo.download(1, 0x6502, 0, 0, "u32")
        assert ei.value.code == 0x06010002


def test_unsupported_mode_is_config_error(can_channel):
    cfg = make_config(*can_channel)
    sim = SimulatedDrives(can_channel, (1, 2, 3, 4), supported_modes=0x41)  # PP + IP only
    with sim, DriveSystem(cfg) as ds:
        with pytest.raises(ConfigError) as ei:
            ds.commission(timeout_s=2)
        assert ei.value.key == "axes[0].mode"


def test_enable_with_target_equal_actual(config):
    with running(config) as (sim, ds):
        assert (ds.actual_positions() == [START[n] for n in (1, 2, 3, 4)]).all()
        for n in (1, 2, 3, 4):
            assert sim.state(n) == State.OPERATION_ENABLED
            assert sim.node(n).target == START[n]
        rows = sim.trace()
        # every target applied since start equals the drive's own position: no jump on enable
        assert all(r[2:] == tuple(START[n] for n in (1, 2, 3, 4)) for r in rows)


def test_enable_step_timeout_reports_statusword(config):
    with running(config, enable=False) as (sim, ds):
        sim.refuse_transition(2, State.READY_TO_SWITCH_ON)
        with pytest.raises(DriveTimeout) as ei:
            ds.enable()
        assert ei.value.node_id == 2
        assert "ready_to_switch_on" in str(ei.value) and ei.value.observed.startswith("0x")


def test_stream_refused_before_any_frame(config):
    with running(config) as (sim, ds):
        start = ds.actual_positions()
        n_before = len(sim.trace())
        bad = ramp(start + np.array([0, 50, 0, 0]), [5, 5, 5, 5], 50)
        with pytest.raises(StreamRefused, match="'y'.*actual") as ei:
            ds.start_stream(bad)
        assert ei.value.axis == "y"
        big = ramp(start, [0, 0, 0, config.axes[3].max_step + 10], 40)
        with pytest.raises(StreamRefused, match="max_step") as ei:
            ds.start_stream(big)
        assert ei.value.axis == "c"
        with pytest.raises(StreamRefused):
            ds.start_stream(start[None, :].astype(float))
        assert ds.cycler.stream is None
        # nothing but the hold targets reached the drives
        assert all(r[2:] == tuple(start) for r in sim.trace()[n_before:])


def test_soft_limits_refused(can_channel):
    axes = tuple(axis(n, i, max_counts=START[i] + 100) for n, i in zip("xyzc", (1, 2, 3, 4)))
    cfg = make_config(*can_channel, axes=axes)
    with running(cfg) as (sim, ds):
        with pytest.raises(StreamRefused, match="soft limits") as ei:
            ds.start_stream(ramp(ds.actual_positions(), [10, 0, 0, 0], 60))
        assert ei.value.axis == "x"


def test_stream_received_exactly_as_sent(config):
    with running(config) as (sim, ds):
        tg = ramp(ds.actual_positions(), [120, -80, 35, 300], 250)
        h = ds.start_stream(tg)
        res = h.wait(10)
        assert res.reason == "completed", res
        assert res.last_cycle_acked == len(tg) - 1
        got = stream_rows(sim, h, len(tg))
        assert (got == tg).all()  # no missing, repeated or altered cycle
        syncs = [r[0] for r in sim.trace()]
        assert syncs == list(range(syncs[0], syncs[0] + len(syncs)))
        assert all(sim.actual(n) == tg[-1, i] for i, n in enumerate((1, 2, 3, 4)))
        assert feedback_reaches(ds, tg[-1])  # ... and the host hears it from the TPDOs
        snap = h.snapshot()
        assert snap.state == "completed" and snap.cycle_acked == len(tg) - 1
        # the drives keep holding the end position
        assert all(s == State.OPERATION_ENABLED for s in map(sim.state, (1, 2, 3, 4)))


def test_hold_resume_continuity(config):
    with running(config) as (sim, ds):
        tg = ramp(ds.actual_positions(), [150, 90, -60, 200], 300)
        h = ds.start_stream(tg)
        assert ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= 100, 5)
        h.hold()
        held = wait_state(h, "held")  # the row sent after this SYNC is the standstill row
        # the drives applied it and 5 SYNCs more (waiting on the simulator, which may lag)
        still = applied_rows(sim, held.sync_index + 1, 6)
        held_at = still[0]
        assert (still == held_at).all()  # holds position ...
        assert all(sim.actual(n) == held_at[i] for i, n in enumerate((1, 2, 3, 4)))
        assert feedback_reaches(ds, held_at)  # ... the host hears it ...
        rx = [a.tpdo_rx for a in ds.cycler.axes]
        assert ds.cycler.wait_for(lambda: all(a.tpdo_rx >= r + 5 for a, r in zip(ds.cycler.axes, rx)), 5)
        assert (ds.actual_positions() == held_at).all()  # ... for 5 more TPDOs, still enabled
        assert sim.state(1) == State.OPERATION_ENABLED
        h.resume()
        res = h.wait(10)
        assert res.reason == "completed"
        rows = {r[0]: np.array(r[2:]) for r in sim.trace()}
        applied = np.array([rows[k] for k in range(h.first_sync, max(rows) + 1)])
        steps = np.abs(np.diff(applied, axis=0))
        assert steps.max() <= np.abs(np.diff(tg, axis=0)).max() + 1  # no jump, ever
        assert (applied[-1] == tg[-1]).all()  # exact planned end


def test_abort_stops_along_path_then_disables(config):
    with running(config) as (sim, ds):
        tg = ramp(ds.actual_positions(), [200, 0, 0, 0], 400)
        h = ds.start_stream(tg)
        assert ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= 150, 5)
        h.abort()
        res = h.wait(5)
        assert res.reason == "aborted"
        rows = {r[0]: r[2] for r in sim.trace()}
        xs = np.array([rows[k] for k in range(h.first_sync + 140, max(rows) + 1)])
        v = np.diff(xs)
        i0 = int(np.argmax(v < v.max() - 1))
        assert (np.diff(v[i0:]) <= 1).all()  # decelerating, never accelerating again
        assert xs[-1] < tg[-1, 0]
        assert all(sim.state(n) == State.READY_TO_SWITCH_ON for n in (1, 2, 3, 4))


def test_step_fault_on_one_axis_stops_others_along_path(can_channel):
    cfg = make_config(*can_channel)
    with running(cfg, sim_kw={"node_options": {2: {"step_limit": 50}}}) as (sim, ds):
        start = ds.actual_positions()
        tg = ramp(start, [150, 100, 120, 200], 300)  # y exceeds the drive's own 50/SYNC limit
        h = ds.start_stream(tg)
        res = h.wait(10)
        assert res.reason == "faulted"
        assert res.fault.node_id == 2 and res.fault.emcy_code == 0xFF01
        assert sim.state(2) == State.FAULT
        rows = {r[0]: np.array(r[2:]) for r in sim.trace()}
        applied = np.array([rows[k] for k in range(h.first_sync, max(rows) + 1)])
        # the healthy axes decelerated along the planned path (inside the planned polyline)
        for i in (0, 2, 3):
            assert (np.diff(applied[:, i]) >= 0).all()
            assert applied[-1, i] < tg[-1, i]
            assert set(applied[:, i]) <= set(range(int(tg[0, i]), int(tg[-1, i]) + 1))
        assert all(sim.state(n) == State.READY_TO_SWITCH_ON for n in (1, 3, 4))
        assert ds.snapshot().drives[1].last_fault.emcy_code == 0xFF01


def test_silent_drive_detected_within_three_cycles(strict_config):
    with running(strict_config) as (sim, ds):
        h = ds.start_stream(ramp(ds.actual_positions(), [50, 50, 50, 50], 2000))
        assert ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= 50, 5)
        rule = strict_tpdo_timeout(ds)
        at = sim.silence(3)  # node 3 answered SYNC `at`, none after
        ev = None
        while ev is None or ev.kind != "fault":
            ev = ds.events.get(5)
            assert ev is not None
        assert ev.node_id == 3 and ev.fault.source == "tpdo-timeout", ev
        # the host credits the answer to `at` to the newest SYNC sent before it arrived: `at`,
        # or a later one when the simulator ran behind
        last = last_answered_sync(ev.fault)
        assert at <= last <= at + rule, (at, ev)
        assert ev.sync_index == last + rule + 1, ev  # the first SYNC past the rule, not later
        res = h.wait(5)
        assert res.reason == "faulted" and res.fault.node_id == 3


def test_emcy_decoded_and_reported(config):
    with running(config) as (sim, ds):
        h = ds.start_stream(ramp(ds.actual_positions(), [40, 40, 40, 40], 2000))
        assert ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= 30, 5)
        sim.raise_emcy(4, 0x2310, register=0x03, vendor=b"\x11\x22\x33\x44\x55")
        res = h.wait(5)
        assert res.reason == "faulted"
        f = res.fault
        assert (f.node_id, f.emcy_code, f.error_register) == (4, 0x2310, 0x03)
        assert f.register_bits == ("generic", "current") and f.vendor == b"\x11\x22\x33\x44\x55"
        assert "0x2310" in res.message
        assert ds._sdo.upload(4, 0x603F, 0, "u16") == 0x2310


def test_host_heartbeat_loss_quick_stops_drives(can_channel):
    """The host dies mid-stream: every drive's consumer (0x1016) trips no earlier than its
    time-out after the last host heartbeat it heard, and quick-stops (0x6007 = 3) at 0x6085
    from the velocity of the last applied SYNC: the distance is v²/(2·0x6085)."""
    cfg = make_config(*can_channel)
    sim_kw = {"sync_loss_periods": None, "rpdo_loss_syncs": None}
    with running(cfg, sim_kw=sim_kw) as (sim, ds):
        listener = open_can(cfg.interface, cfg.channel)  # every frame, timed
        try:
            # cruise at 100 counts/cycle from row 200 to 600
            h = ds.start_stream(ramp(ds.actual_positions(), [100, 100, 100, 100], 800))
            assert ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= 250, 5)
            # the drives' consumer gets the production time-out only now (commissioned with the
            # suite's stall tolerance, so that a loaded machine raised no false alarm before)
            production = BusConfig.__dataclass_fields__["heartbeat_timeout_ms"].default
            for n in (1, 2, 3, 4):
                ds._sdo.download(n, 0x1016, 1, (cfg.host_node_id << 16) | production, "u32")
            ds._crash_for_test()  # the host dies: no SYNC, RPDO, heartbeat, no shutdown frames
            assert sim.wait_for(lambda: all(sim.state(n) == State.SWITCH_ON_DISABLED
                                            for n in (1, 2, 3, 4)), 3)
            frames = []
            while (m := listener.recv(0)) is not None:
                frames.append(m)
        finally:
            listener.shutdown()
        host_hb = [m.timestamp for m in frames if m.arbitration_id == 0x700 + cfg.host_node_id]
        rows = sim.trace()
        for i, n in enumerate((1, 2, 3, 4)):
            assert sim.node(n).emcy_log[-1].code == 0x8130
            emcy = [m for m in frames if m.arbitration_id == 0x80 + n]
            assert [codec.decode_emcy(bytes(m.data)).code for m in emcy] == [0x8130]
            assert emcy[0].timestamp - max(host_hb) >= production / 1000
            v = (rows[-1][2 + i] - rows[-2][2 + i]) / cfg.cycle_s  # counts/s
            assert abs(v) >= 0.9 * 100 / cfg.cycle_s, (n, v)  # at cruise
            expected = v * abs(v) / (2 * cfg.axes[i].quick_stop_decel)
            moved = sim.node(n).pos - rows[-1][2 + i]
            assert abs(moved - expected) <= 0.05 * abs(expected) + 1, (n, moved, expected)
        h.wait(1)  # the handle is resolved


def test_fault_reset_and_restart_from_actual(config):
    with running(config) as (sim, ds):
        h = ds.start_stream(ramp(ds.actual_positions(), [60, 60, 60, 60], 2000))
        assert ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= 40, 5)
        sim.raise_emcy(1, 0x3210)
        assert h.wait(5).reason == "faulted"
        with pytest.raises(StreamRefused):
            ds.start_stream(ramp(ds.actual_positions(), [1, 1, 1, 1], 10))
        with pytest.raises(DriveFault):
            ds.enable()
        ds.reset_faults()
        assert sim.state(1) == State.SWITCH_ON_DISABLED
        ds.enable()
        here = ds.actual_positions()
        h2 = ds.start_stream(ramp(here, [30, -30, 30, -30], 100))
        assert h2.wait(5).reason == "completed"
        got = stream_rows(sim, h2, 100)
        assert (got[0] == here).all()


def test_homing_sets_reference(can_channel):
    axes = tuple(axis(n, i, homing_method=1 if i == 2 else 35) for n, i in zip("xyzc", (1, 2, 3, 4)))
    cfg = make_config(*can_channel, axes=axes)
    with running(cfg) as (sim, ds):
        assert not any(d.referenced for d in ds.snapshot().drives)
        ds.home(["x", "y"], timeout_s=5)
        snap = ds.snapshot()
        assert [d.referenced for d in snap.drives] == [True, True, False, False]
        assert ds.actual_positions()[0] == 0 and ds.actual_positions()[1] == 0
        assert sim.node(1)._get(0x6061) == 8
        h = ds.start_stream(ramp(ds.actual_positions(), [10, 10, 10, 10], 50))
        assert h.wait(5).reason == "completed"
        sim.raise_emcy(1, 0x7305)  # encoder fault loses the reference
        assert ds.cycler.wait_for(lambda: not ds.snapshot().drives[0].referenced, 2)


def test_host_stall_skips_never_bursts_and_stops(can_channel):
    import time
    cfg = make_config(*can_channel, max_consecutive_misses=2)
    with running(cfg) as (sim, ds):
        cy = ds.cycler
        n0 = len(sim.trace())
        before = cy.deadline_misses
        h = ds.start_stream(ramp(ds.actual_positions(), [80, 80, 80, 80], 3000))
        # a loaded machine may stall the cycle thread on its own first (the production rule of
        # 2 misses is in force): then that stall is the one whose handling is checked
        assert cy.wait_for(lambda: h.snapshot().cycle_sent >= 20 or h.done, 5)
        attempts = 0
        while not h.done and attempts < 20:
            # stall the cycle thread for ~5 cycles: it blocks on the lock it notifies under
            # (the native core takes it when it hands back: kicked, within one cycle). A kick
            # that lands before the core is armed for its next run is not seen, and the core
            # runs through the stall without the lock: then the stall is made again.
            with cy.cycle_done.cond:
                cy.kick()
                t_end = time.monotonic() + 6.5 * cfg.cycle_s
                while time.monotonic() < t_end:
                    pass
            attempts += 1
            cy.wait_for(lambda: h.done, 20 * cfg.cycle_s)
        res = h.wait(5)
        assert res.reason == "stopped" and "consecutive deadline misses" in res.message
        assert cy.deadline_misses >= before + 3
        ts = np.array([r[1] for r in sim.trace()[n0:]])
        # skipped, not burst: never more than 2 SYNCs within half a cycle
        window = 0.5 * cfg.cycle_s
        assert max(int(((ts >= t) & (ts < t + window)).sum()) for t in ts) <= 2


def test_close_disables_and_preoperational(config):
    sim = SimulatedDrives((config.interface, config.channel), (1, 2, 3, 4), positions=START,
                          sync_loss_periods=SIM_SYNC_LOSS_PERIODS)
    with sim:
        with DriveSystem(config) as ds:
            ds.commission()
            ds.enable()
        assert sim.wait_for(lambda: all(n.nmt.name == "PRE_OPERATIONAL" for n in sim.nodes.values()), 2)
        assert all(sim.state(n) == State.READY_TO_SWITCH_ON for n in (1, 2, 3, 4))


def test_stream_needs_open_system(config):
    ds = DriveSystem(dataclasses.replace(config))
    with pytest.raises(DriveError, match="not open"):
        ds.start_stream(np.zeros((3, 4), dtype=np.int64))
