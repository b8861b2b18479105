"""The HIL scenarios: the drive layer on real SocketCAN with the simulated drives in another
process (``moldclean drives-sim --control`` on a vcan of the test's own).

The host's DriveSystem runs in the test process, or in a snippet process when it must be stalled
(SIGSTOP) or killed (SIGKILL). Faults are injected and drive states read with the simulator's
29-bit control frames (drivers.sim.control); what the drives applied comes from the trace CSV the
simulator writes on SIGTERM; what went over the wire from a recording socket on the same vcan.
"""
from __future__ import annotations

import json
import math
import os
import signal
import time

import numpy as np
import pytest

from drivers.errors import DriveFault, StreamRefused
from drivers.protocol import codec
from drivers.protocol.cia402 import State
from drivers.sim.control import SimControl, reply_filters
from drivers.system import DriveSystem

from .drives_hil import (
    A_MAX,
    CYCLE_S,
    NODES,
    QUICK_STOP_DECEL,
    START,
    STRICT_CYCLE_S,
    Recorder,
    SimProcess,
    hil_config,
    move,
    output_of,
    polyline_distance,
)
from .guest import MAX_CYCLE_S, TIMING

START_ROW = np.array([START[n] for n in NODES], dtype=np.int64)
# Simulator SYNC-loss monitor for the scenarios that are not about SYNC loss: 20 periods
# (200 ms), so that a scheduler hiccup of the single UML vCPU does not fault the drives.
TOLERANT = {"sync_loss_periods": 20}


@pytest.fixture
def bench(private_vcan, snippet, open_bus, tmp_path):
    """Factory ``bench(**drives_sim_options)`` -> (sim process, control client, channel)."""
    def start(**options):
        channel = private_vcan.channel
        sim = SimProcess(snippet, channel, tmp_path / "trace.csv", **options)
        ctl = SimControl(open_bus(channel=channel, can_filters=reply_filters()), timeout_s=5)
        assert ctl.ping() == -1  # the simulator answers and has seen no SYNC yet
        return sim, ctl, channel

    return start


@pytest.fixture
def recorder(open_bus):
    """Factory ``recorder(channel, ids)``: records the frames with the given 11-bit IDs."""
    made: list[Recorder] = []

    def start(channel, ids):
        flt = [{"can_id": i, "can_mask": 0x7FF, "extended": False} for i in ids]
        rec = Recorder(open_bus(channel=channel, can_filters=flt))
        made.append(rec)
        return rec

    yield start
    for rec in made:
        rec.stop()


@pytest.fixture
def host():
    """Factory ``host(channel, **config)`` -> a commissioned DriveSystem, closed afterwards."""
    made: list[DriveSystem] = []

    def start(channel, enable=True, **kw):
        ds = DriveSystem(hil_config(channel, **kw)).open()
        made.append(ds)
        ds.commission(timeout_s=20)
        # the harness depends on it where SCHED_FIFO can be had (the UML guest is root)
        assert ds.cycler.sched.startswith("fifo") or not TIMING.fifo, ds.cycler.sched
        if enable:
            ds.enable(timeout_s=10)
        return ds

    yield start
    for ds in made:
        ds.close()


RPDO_IDS = [codec.RPDO1_BASE + n for n in NODES]
EMCY_IDS = [codec.EMCY_BASE + n for n in NODES]


def applied(rows, first_sync, n):
    """Rows ``first_sync .. first_sync + n - 1`` of the trace as an (n, 4) int64 array."""
    by_sync = {r[0]: r[2:] for r in rows}
    return np.array([by_sync[first_sync + k] for k in range(n)], dtype=np.int64)


def assert_consecutive(rows, host_last_sync):
    syncs = [r[0] for r in rows]
    assert syncs == list(range(len(rows))), "missing or repeated SYNC in the simulator's trace"
    assert syncs[-1] == host_last_sync, (syncs[-1], host_last_sync)


def assert_stopped_along_path(stream_rows, planned, axes, a_max_counts):
    """The given axes' applied targets lie on the planned polyline, progress monotonically,
    then decelerate (never re-accelerate) under ``a_max`` to a standstill short of the end."""
    pts = stream_rows[:, axes]
    path = planned[:, axes]
    dist, seg = polyline_distance(pts, path)
    assert dist.max() <= 1.5, f"off the planned polyline by {dist.max():.2f} counts"
    assert (np.diff(seg) >= 0).all(), "moved backwards along the path"
    speed = np.linalg.norm(np.diff(pts, axis=0).astype(float), axis=1)
    peak = int(np.argmax(speed))
    assert (np.diff(speed[peak:]) <= 2.0).all(), "re-accelerated during the stop"
    assert speed[-3:].max() == 0.0, "not at standstill"
    acc = np.abs(np.diff(pts, n=2, axis=0))
    assert acc.max() <= a_max_counts + 2, f"stop above a_max: {acc.max()} counts/cycle²"
    assert not (pts[-1] == path[-1]).all(), "did not stop short of the planned end"


def wait_sent(ds, h, n, timeout=10.0):
    """Wait until the stream has sent ``n`` rows; fail with its state and result otherwise."""
    ok = ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= n or h.done, timeout)
    assert ok and not h.done, (f"stream {h.state} after {h.snapshot().cycle_sent} rows: "
                               f"{h.wait(0) if h.done else None}")


def wait_fault_event(ds, timeout=10.0, node_id=None):
    while True:
        ev = ds.events.get(timeout)
        assert ev is not None, "no fault event"
        if ev.kind == "fault" and node_id in (None, ev.node_id):
            return ev


# --- (1) ---------------------------------------------------------------------------------------
def test_multi_axis_move_is_received_exactly_as_planned(bench, host):
    sim, ctl, channel = bench(**TOLERANT)
    ds = host(channel)
    start = ds.actual_positions()
    tg = move(start, [150, -90, 40, 300], 400, 80)
    native0 = ds.cycler.native_cycles
    h = ds.start_stream(tg)
    res = h.wait(60)
    settled = ds.cycler.wait_for(lambda: (ds.actual_positions() == tg[-1]).all(), 2)
    first = h.first_sync
    # the steady cycles ran in the native core, on the raw CAN socket (drivers.native)
    assert ds.cycler.cycle_core == "native", ds.cycler.cycle_core_detail
    assert ds.cycler.native_cycles - native0 >= len(tg) // 2, ds.cycler.native_reasons
    ds.close()
    last_sync = ds.snapshot().sync_index
    rows = sim.stop()
    got = np.array([r[2:] for r in rows], dtype=np.int64)
    seg = got[first:first + len(tg)]
    bad = np.nonzero((seg != tg[:len(seg)]).any(axis=1))[0]
    assert res.reason == "completed", (res, f"first mismatching rows {bad[:5]}")
    assert res.last_cycle_acked == len(tg) - 1
    assert settled, f"host reports {ds.actual_positions()} != planned end {tg[-1]}"
    assert_consecutive(rows, last_sync)  # every SYNC the host sent, recorded once, in order
    assert (got[first:first + len(tg)] == tg).all()  # the move, cycle by cycle, unaltered
    assert (got[:first] == start).all()  # enabled and held at the actual position before
    assert (got[first + len(tg):] == tg[-1]).all()  # held at the end until shut down


# --- (2) ---------------------------------------------------------------------------------------
def test_enable_with_target_equal_to_actual(bench, host, recorder):
    sim, ctl, channel = bench(**TOLERANT)
    rec = recorder(channel, RPDO_IDS)
    ds = host(channel)
    assert (ds.actual_positions() == START_ROW).all()
    for n in NODES:
        rep = ctl.report(n)
        assert rep.state == State.OPERATION_ENABLED and rep.actual == START[n], rep

    def enabled_seen(frames) -> bool:  # the drives acted on it: it is on the wire, read it
        return all(any(m.arbitration_id == codec.RPDO1_BASE + n
                       and codec.decode_rpdo1(bytes(m.data))[0] == 0x000F for m in frames)
                   for n in NODES)

    assert rec.wait_for(enabled_seen, 10), "the recorder never saw controlword 0x000F"
    frames = rec.snapshot()
    for n in NODES:
        mine = [codec.decode_rpdo1(bytes(m.data)) for m in frames
                if m.arbitration_id == codec.RPDO1_BASE + n]
        assert mine, f"no RPDO1 to node {n}"
        cws = [cw for cw, _ in mine]
        sequence = [cw for i, cw in enumerate(cws) if i == 0 or cw != cws[i - 1]]
        assert sequence[-3:] == [0x0006, 0x0007, 0x000F], [hex(c) for c in sequence]
        # every frame of the enable path carries target = actual position
        assert {t for cw, t in mine if cw != 0x0000} == {START[n]}, f"node {n}"
        # (before the first TPDO the host sends target 0 with controlword 0x0000: harmless
        # for a drive in Switch On Disabled, and never after an actual position is known)
        first_known = next(i for i, (_, t) in enumerate(mine) if t == START[n])
        assert all(t == START[n] for _, t in mine[first_known:]), f"node {n}"
        assert all(cw == 0x0000 for cw, _ in mine[:first_known]), f"node {n}"
    ds.close()
    rows = sim.stop()
    assert rows and all(r[2:] == tuple(START_ROW) for r in rows)  # no target ever jumped


# --- (3) ---------------------------------------------------------------------------------------
def test_stream_refused_when_start_differs_from_actual(bench, host, recorder):
    sim, ctl, channel = bench(**TOLERANT)
    ds = host(channel)
    rec = recorder(channel, RPDO_IDS)
    start = ds.actual_positions()
    off = move(start + np.array([0, 50, 0, 0]), [50, 50, 50, 50], 100, 20)
    with pytest.raises(StreamRefused, match="'y'.*actual") as ei:
        ds.start_stream(off)
    assert ei.value.axis == "y"
    too_fast = move(start, [0, 0, 0, 2 * 400], 100, 10)
    with pytest.raises(StreamRefused, match="max_step") as ei:
        ds.start_stream(too_fast)
    assert ei.value.axis == "c"
    assert ds.cycler.stream is None
    seen = ds.snapshot().sync_index
    assert ds.cycler.wait_syncs(20, 5)  # plenty of cycles for any stream frame to show
    assert rec.wait_for(lambda fr: sum(1 for m in fr if m.arbitration_id == RPDO_IDS[0]) >= 20, 5)
    # the RPDO1 data frames (a UML run once recorded a 0-byte frame on an RPDO1 id here: not a
    # target the host sent, and not what this test is about)
    targets = {(m.arbitration_id, codec.decode_rpdo1(bytes(m.data))[1]) for m in rec.snapshot()
               if not m.is_remote_frame and not m.is_error_frame and len(m.data) == 6}
    assert targets == {(codec.RPDO1_BASE + n, START[n]) for n in NODES}, targets
    ds.close()
    rows = sim.stop()
    assert len(rows) > seen + 20
    assert all(r[2:] == tuple(START_ROW) for r in rows)  # no streamed frame reached a drive


# --- (4) ---------------------------------------------------------------------------------------
def test_step_fault_on_one_axis_stops_the_others_along_the_path(bench, host):
    sim, ctl, channel = bench(**TOLERANT)
    ds = host(channel)
    ctl.set_step_limit(2, 50)  # node 2 (y) faults on a step above 50 counts per SYNC
    start = ds.actual_positions()
    tg = move(start, [100, 120, 60, 200], 400, 80)  # y passes 50/cycle while accelerating
    h = ds.start_stream(tg)
    res = h.wait(60)
    assert res.reason == "faulted", res
    assert res.fault.node_id == 2 and res.fault.emcy_code == 0xFF01, res.fault
    vendor_step = int.from_bytes(res.fault.vendor[:4], "little")
    assert 50 < vendor_step <= 120  # the drive reports the offending step
    assert ctl.report(2).state == State.FAULT
    for n in (1, 3, 4):
        assert ctl.report(n).state == State.READY_TO_SWITCH_ON  # shut down at standstill
    first = h.first_sync
    ds.close()
    rows = sim.stop()
    got = np.array([r[2:] for r in rows[first:]], dtype=np.int64)
    assert_stopped_along_path(got, tg, [0, 2, 3], A_MAX * CYCLE_S ** 2)
    speed = np.abs(np.diff(got[:, 0]))
    print(f"HIL step: node 2 faulted at step {vendor_step}; x stopped over "
          f"{int((speed[int(np.argmax(speed)):] > 0).sum())} cycles")
    assert np.abs(np.diff(got[:, 1])).max() <= 50  # node 2 never applied the offending step


# --- (5) ---------------------------------------------------------------------------------------
def test_silent_drive_detected_within_three_cycles(bench, host):
    sim, ctl, channel = bench(**TOLERANT)
    # the production rule (3 cycles) at a 20 ms cycle: at 10 ms a loaded UML delays a healthy
    # drive's TPDO by 3 cycles now and then (35 ms measured), which would be a false alarm
    ds = host(channel, tpdo_timeout_cycles=3, cycle_s=STRICT_CYCLE_S)
    tg = move(ds.actual_positions(), [60, 60, 60, 60], 1500, 50)
    h = ds.start_stream(tg)
    wait_sent(ds, h, 80)
    silenced_after = ctl.silence(3)  # the last SYNC node 3 answered
    ev = wait_fault_event(ds, node_id=3)
    assert ev.fault.source == "tpdo-timeout", ev
    missing = ev.sync_index - silenced_after - 1  # TPDO cycles missed when the host alarmed
    # exactly the rule's 3 when the answer to SYNC `silenced_after` came before the next SYNC;
    # the host credits a later answer to the newest SYNC sent before it arrived, so up to 3 more
    assert 3 <= missing <= 6, (silenced_after, ev)
    print(f"HIL silent: node 3 silent after SYNC {silenced_after}, tpdo-timeout at SYNC "
          f"{ev.sync_index} ({missing} TPDO cycles missed)")
    res = h.wait(30)
    assert res.reason == "faulted"
    # (on a loaded UML another drive's TPDO may also come 3 cycles late: the first fault wins)
    assert res.fault.node_id == 3 or res.fault.source == "tpdo-timeout", res
    first = h.first_sync
    ds.close()
    rows = sim.stop()
    got = np.array([r[2:] for r in rows[first:]], dtype=np.int64)
    assert_stopped_along_path(got, tg, [0, 1, 3], A_MAX * STRICT_CYCLE_S ** 2)


HOST_VELOCITY = [100, 100, 50, 100]  # |counts per cycle| of the HOST snippet's cruise
HOST = """
    import json, os
    from drivers.system import DriveSystem
    from tests.hil.drives_hil import hil_config, move
    HOST_VELOCITY = [100, -100, 50, 100]
    cfg = hil_config(HIL_CHANNEL, **json.loads(os.environ["HOST_CONFIG"]))
    ds = DriveSystem(cfg).open()
    ds.commission(timeout_s=20)
    assert ds.cycler.sched.startswith("fifo") or not cfg.sched_fifo, ds.cycler.sched
    ds.enable(timeout_s=10)
    start = ds.actual_positions()
    tg = move(start, HOST_VELOCITY, 3000, 40)
    h = ds.start_stream(tg)
    if not ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= 60 or h.done, 20) or h.done:
        raise SystemExit(f"stream {h.state} after {h.snapshot().cycle_sent} rows: "
                         f"{h.wait(0) if h.done else None}")
    print("STREAMING " + json.dumps({"first_sync": h.first_sync, "start": start.tolist()}),
          flush=True)
    ready()
    res = h.wait(60)
    snap = ds.snapshot()
    print("RESULT " + json.dumps({
        "reason": res.reason, "message": res.message,
        "faults": [None if d.last_fault is None else
                   [d.last_fault.source, d.last_fault.emcy_code] for d in snap.drives],
        "states": [d.state for d in snap.drives]}), flush=True)
    ds.close()
"""


def _line(proc, tag):
    proc.wait_for(tag)
    line = next(ln for ln in proc.output.splitlines() if ln.startswith(tag))
    return json.loads(line[len(tag):])


def _emcy_from_all(code, after=0.0):
    """Predicate: every drive has sent EMCY ``code`` at kernel time ``after`` or later."""
    def pred(frames):
        return {m.arbitration_id & 0x7F for m in frames
                if m.arbitration_id in EMCY_IDS and m.timestamp >= after
                and codec.decode_emcy(bytes(m.data)).code == code} == set(NODES)
    return pred


# --- (6) ---------------------------------------------------------------------------------------
def test_host_stall_over_three_cycles_faults_the_drives(bench, snippet, recorder):
    # the simulator's production SYNC-loss monitor (3 periods of 0x1006) at a 20 ms cycle
    sim, ctl, channel = bench(sync_loss_periods=3)
    rec = recorder(channel, [codec.SYNC_ID] + EMCY_IDS)
    proc = snippet(HOST, channel=channel, env={"HOST_CONFIG": json.dumps(
        {"cycle_s": STRICT_CYCLE_S})}, timeout=60)
    os.kill(proc.pid, signal.SIGSTOP)  # the whole host process stalls
    try:
        assert rec.wait_for(_emcy_from_all(0x8100), 5), \
            [(hex(m.arbitration_id), bytes(m.data).hex()) for m in rec.snapshot()[-20:]]
    finally:
        os.kill(proc.pid, signal.SIGCONT)
    frames = rec.snapshot()
    for n in NODES:
        emcy = next(m for m in frames if m.arbitration_id == codec.EMCY_BASE + n
                    and codec.decode_emcy(bytes(m.data)).code == 0x8100)
        last_sync = max(m.timestamp for m in frames
                        if m.arbitration_id == codec.SYNC_ID and m.timestamp < emcy.timestamp)
        assert emcy.timestamp - last_sync >= 3 * STRICT_CYCLE_S  # only after 3 silent periods
        print(f"HIL stall: node {n} EMCY 0x8100 {1e3 * (emcy.timestamp - last_sync):.0f} ms "
              "after the last SYNC")
        assert "communication" in codec.decode_emcy(bytes(emcy.data)).register_bits
        assert ctl.wait_for(lambda n=n: ctl.report(n).state == State.FAULT, 5), ctl.report(n)
    result = _line(proc, "RESULT ")  # the host resumes, sees the faults and ends the stream
    assert result["reason"] in ("faulted", "stopped"), result
    assert result["faults"] == [["emcy", 0x8100]] * 4 or \
        all(f is not None and f[1] == 0x8100 for f in result["faults"]), result
    assert result["states"] == ["fault"] * 4, result
    assert proc.wait(30) == 0, output_of(proc)
    sim.stop()


# --- (7) ---------------------------------------------------------------------------------------
def test_kill9_of_the_streaming_host_quick_stops_the_drives(bench, snippet, recorder):
    # The drives consume the host heartbeat (0x1016) with a 300 ms timeout; their SYNC-loss
    # monitor is set to 60 periods (600 ms) so that the consumer is what reacts.
    sim, ctl, channel = bench(sync_loss_periods=60)
    rec = recorder(channel, [codec.SYNC_ID, codec.HEARTBEAT_BASE + 127] + EMCY_IDS)
    proc = snippet(HOST, channel=channel, env={"HOST_CONFIG": json.dumps(
        {"heartbeat_timeout_ms": 300})}, timeout=60)
    info = _line(proc, "STREAMING ")
    before = {n: ctl.report(n) for n in NODES}
    assert all(r.state == State.OPERATION_ENABLED for r in before.values()), before
    # only the EMCYs after the kill count: a host-heartbeat gap before (a guest stall during
    # commissioning) would quick-stop drives not yet enabled, and enable() walks them on
    killed_at = time.time()  # the kernel's frame timestamps are wall-clock time too
    proc.kill9()
    assert rec.wait_for(_emcy_from_all(0x8130, after=killed_at), 5), \
        "no heartbeat-loss EMCY from every drive"
    for n in NODES:
        assert ctl.wait_for(lambda n=n: ctl.report(n).state == State.SWITCH_ON_DISABLED, 5), \
            ctl.report(n)
        assert ctl.fault_report(n).last_emcy == 0x8130  # quick stop, no other fault after
    frames = rec.snapshot()
    last_hb = max(m.timestamp for m in frames if m.arbitration_id == codec.HEARTBEAT_BASE + 127)
    last_sync = max(m.timestamp for m in frames if m.arbitration_id == codec.SYNC_ID)
    for n in NODES:
        emcy = next(m for m in frames
                    if m.arbitration_id == codec.EMCY_BASE + n and m.timestamp >= killed_at)
        assert codec.decode_emcy(bytes(emcy.data)).code == 0x8130
        assert emcy.timestamp >= last_sync and emcy.timestamp - last_hb >= 0.300
        print(f"HIL kill9: node {n} EMCY 0x8130 {1e3 * (emcy.timestamp - last_hb):.0f} ms after "
              "the last host heartbeat")
    finals = {n: ctl.report(n).actual for n in NODES}
    rows = sim.stop()
    last = np.array(rows[-1][2:], dtype=float)
    prev = np.array(rows[-2][2:], dtype=float)
    assert rows[-1][0] > info["first_sync"] + 50
    for i, n in enumerate(NODES):
        v = (last[i] - prev[i]) / CYCLE_S  # counts/s at the last applied SYNC
        expected = np.sign(v) * v * v / (2 * QUICK_STOP_DECEL)  # ramp at 0x6085
        moved = finals[n] - last[i]
        assert abs(v) >= 0.9 * HOST_VELOCITY[i] / CYCLE_S, f"node {n} was not moving ({v})"
        assert abs(moved - expected) <= 0.25 * abs(expected) + 5, \
            (n, moved, expected, [(r[0], round(r[1], 4), r[2 + i]) for r in rows[-6:]])
        print(f"HIL kill9: node {n} quick-stop distance {moved:.0f} counts "
              f"(v²/2·0x6085 = {expected:.0f})")


# --- (8) ---------------------------------------------------------------------------------------
def test_emcy_is_decoded_and_reported(bench, host):
    sim, ctl, channel = bench(**TOLERANT)
    ds = host(channel)
    # a fault EMCY during motion: the stream ends faulted with the decoded reason
    h = ds.start_stream(move(ds.actual_positions(), [40, 40, 40, 40], 1500, 40))
    wait_sent(ds, h, 50)
    ctl.raise_emcy(4, 0x2310, register=0x03, vendor=b"\x11\x22\x33\x44\x55")
    res = h.wait(30)
    assert res.reason == "faulted"
    f = res.fault
    assert (f.node_id, f.source, f.emcy_code, f.error_register) == (4, "emcy", 0x2310, 0x03)
    assert f.register_bits == ("generic", "current") and f.vendor == b"\x11\x22\x33\x44\x55"
    assert "0x2310" in res.message and "continuous over-current" in res.message
    assert ds.snapshot().drives[3].last_fault.emcy_code == 0x2310
    fr = ctl.fault_report(4)
    assert (fr.error_code_603f, fr.error_register) == (0x2310, 0x03)
    assert ctl.report(4).state == State.FAULT
    # a warning EMCY (no fault) from a healthy drive at rest: reported, decoded
    ds.events.drain()
    ctl.raise_emcy(2, 0xFF42, register=0x81, vendor=b"\xde\xad\xbe\xef\x01", fault=False)
    ev = wait_fault_event(ds)
    f = ev.fault
    assert (ev.node_id, f.source, f.emcy_code, f.error_register) == (2, "emcy", 0xFF42, 0x81)
    assert f.register_bits == ("generic", "manufacturer") and f.vendor == b"\xde\xad\xbe\xef\x01"
    assert "device specific" in f.text and "0xFF42" in ev.message
    assert ctl.report(2).state == State.READY_TO_SWITCH_ON  # not a fault: the drive is as it was
    ds.close()
    sim.stop()


# --- (9) ---------------------------------------------------------------------------------------
def test_enobufs_under_tbf_is_retried_within_the_cycle(bench, host, netctl):
    sim, ctl, channel = bench(**TOLERANT)
    # 200 kbit/s with a bucket of one frame and a queue of one more: the host's SYNC + 4 RPDO
    # burst (one sendmmsg) overruns it in every cycle unless the guest stalls inside the call.
    # Every frame on the interface (the host's 5, the drives' 4 TPDOs) passes the one queue,
    # 640 µs a frame; the cycle gives the half-cycle retry budget room for that drain plus two
    # of the worst stalls the guest delivered (the qdisc's release timer waits for the guest),
    # and never less than 15 ms: a stall of the whole guest (its host preempted) does not show
    # in the 1.2 s the measurement samples. The overflow happens in every cycle at any length.
    drain_s = 9 * 16 * 8 / 200_000
    stall_room_s = max(2 * TIMING.rt_max_ms / 1e3, 0.015)
    cycle_s = min(MAX_CYCLE_S, max(STRICT_CYCLE_S,
                                   math.ceil(2 * (drain_s + stall_room_s) * 100) / 100))
    ds = host(channel, cycle_s=cycle_s)
    start = ds.actual_positions()
    tg = move(start, [80, -80, 40, 120], 200, 40)
    before = ds.snapshot().enobufs_retries
    with netctl.tbf(dev=channel, rate="200kbit", burst="16", limit="16") as qdisc:
        assert qdisc.startswith("qdisc tbf"), qdisc
        h = ds.start_stream(tg)
        res = h.wait(60)
        snap = h.snapshot()
        retries = snap.enobufs_retries - before
        end_sync = ds.snapshot().sync_index
    assert res.reason == "completed", (res, retries, f"cycle {cycle_s * 1e3:g} ms, lateness "
                                       f"max {snap.lateness_max_us} µs, misses {snap.deadline_misses}")
    assert retries > 0, "the tbf queue never overflowed: the scenario tested nothing"
    assert ds.cycler.native_cycles > 0  # retried by the native core too (its sendmmsg path)
    print(f"HIL enobufs: {retries} ENOBUFS retries over {len(tg)} cycles of "
          f"{cycle_s * 1e3:g} ms, stream completed")
    first = h.first_sync
    ds.close()
    rows = sim.stop()
    # (removing the qdisc afterwards purges the frames still queued in it: only the SYNCs up
    # to the end of the stream are sure to arrive)
    assert [r[0] for r in rows[:end_sync + 1]] == list(range(end_sync + 1))
    assert (applied(rows, first, len(tg)) == tg).all()  # no SYNC or RPDO lost or repeated


def test_persistent_enobufs_stops_the_job(bench, host, netctl):
    sim, ctl, channel = bench(**TOLERANT)
    ds = host(channel)
    h = ds.start_stream(move(ds.actual_positions(), [50, 50, 50, 50], 3000, 40))
    wait_sent(ds, h, 60)
    # 8 bit/s: nothing drains any more, every send ends in ENOBUFS
    with netctl.tbf(dev=channel, rate="8bit", burst="32", limit="32"):
        res = h.wait(10)
        snap = h.snapshot()
    assert res.reason == "stopped", res
    assert "ENOBUFS" in res.message, res.message
    assert snap.enobufs_retries > 0
    # the drives, cut off from their host, faulted on their own (SYNC loss)
    for n in NODES:
        assert ctl.wait_for(lambda n=n: ctl.report(n).state == State.FAULT, 5), ctl.report(n)
    ds.close()
    sim.stop()


# --- (10) --------------------------------------------------------------------------------------
def test_fault_reset_and_restart_from_the_actual_position(bench, host, recorder):
    sim, ctl, channel = bench(**TOLERANT)
    ds = host(channel)
    start = ds.actual_positions()
    tg = move(start, [70, 70, -70, 70], 1000, 50)
    h = ds.start_stream(tg)
    wait_sent(ds, h, 150)
    ctl.raise_emcy(1, 0x3210)
    res = h.wait(30)
    assert res.reason == "faulted" and res.fault.emcy_code == 0x3210
    assert ctl.report(1).state == State.FAULT
    with pytest.raises(StreamRefused):
        ds.start_stream(move(ds.actual_positions(), [1, 1, 1, 1], 10, 2))
    with pytest.raises(DriveFault):
        ds.enable()
    rec = recorder(channel, [codec.EMCY_BASE + 1])
    ds.reset_faults()
    assert rec.wait_for(lambda fr: any(codec.decode_emcy(bytes(m.data)).code == 0 for m in fr), 5)
    assert ctl.report(1).state == State.SWITCH_ON_DISABLED
    assert ctl.fault_report(1).error_code_603f == 0
    ds.enable()
    here = ds.actual_positions()
    assert [ctl.report(n).actual for n in NODES] == here.tolist()
    assert not (here == tg[-1]).all()
    # restart: a connecting move from where the drives stand to the planned end
    n2 = 300
    blend = 0.5 - 0.5 * np.cos(np.pi * np.linspace(0.0, 1.0, n2))
    tg2 = np.rint(here[None, :] + blend[:, None] * (tg[-1] - here)[None, :]).astype(np.int64)
    h2 = ds.start_stream(tg2)
    res2 = h2.wait(60)
    assert res2.reason == "completed", res2
    # (the host acknowledges by TPDO timestamps: a TPDO the simulator sends a few cycles late
    # counts for a later SYNC, so the final actual may show a moment after "completed")
    assert ds.cycler.wait_for(lambda: (ds.actual_positions() == tg[-1]).all(), 2), \
        (ds.actual_positions(), tg[-1])
    first2 = h2.first_sync
    ds.close()
    rows = sim.stop()
    got = applied(rows, first2, n2)
    assert (got == tg2).all() and (got[0] == here).all()


def test_one_axis_is_homed_on_its_own(bench, host, recorder):
    """Per-axis homing on the bus: only Z's drive is switched to homing mode (0x6060 = 6) and
    back, and only Z is referenced; X, Y and C get no mode write and stay unreferenced."""
    _, _, channel = bench()
    ds = host(channel)
    rec = recorder(channel, [codec.SDO_RX_BASE + n for n in NODES])
    ds.home(["z"], timeout_s=30)
    assert {d.name: d.referenced for d in ds.snapshot().drives} == \
        {"x": False, "y": False, "z": True, "c": False}
    writes = [(m.arbitration_id - codec.SDO_RX_BASE, bytes(m.data)) for m in rec.snapshot()]
    modes = [(node, data[4]) for node, data in writes if data[1:4] == b"\x60\x60\x00"]
    assert {node for node, _ in modes} == {3}, modes            # node 3 is Z
    assert [v for _, v in modes][0] == 6 and [v for _, v in modes][-1] != 6, modes
