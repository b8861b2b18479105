"""The simulator's remote control protocol (drivers.sim.control) and its ENOBUFS retry, on a real
python-can bus: the control client and the simulator only share the bus, as across processes."""
import struct

import can
import pytest
from drv_support import (
    SIM_SYNC_LOSS_PERIODS,
    START,
    STRICT_CYCLE_S,
    EnobufsBus,
    last_answered_sync,
    make_config,
    strict_tpdo_timeout,
)

from drivers.protocol import codec
from drivers.protocol.cia402 import State
from drivers.sim import SimulatedDrives
from drivers.sim.cli import build_parser, parse_positions
from drivers.sim.control import DEFAULT_CONTROL_BASE, Cmd, SimControl, SimControlError, reply_filters
from drivers.system import DriveSystem
from drivers.transport.virtual_io import open_can


def sync(bus, n=1):
    for _ in range(n):
        bus.send(can.Message(arbitration_id=codec.SYNC_ID, data=b"", is_extended_id=False))


def test_report_and_injections_over_the_bus(can_channel):
    host = open_can(*can_channel)
    with SimulatedDrives(can_channel, (1, 2), positions={1: 77, 2: -5},
                         control_base=DEFAULT_CONTROL_BASE) as sim, \
            SimControl(can_channel, timeout_s=2) as ctl:
        try:
            assert ctl.ping() == -1
            rep = ctl.report(1)
            assert (rep.state, rep.nmt, rep.actual) == (State.SWITCH_ON_DISABLED,
                                                       codec.NmtState.PRE_OPERATIONAL, 77)
            assert rep.statusword == sim.node(1).statusword()
            assert ctl.report(2).actual == -5
            host.send(can.Message(arbitration_id=0, data=codec.encode_nmt(codec.NmtCommand.START),
                                  is_extended_id=False))
            assert sim.wait_for(lambda: all(n.nmt == codec.NmtState.OPERATIONAL
                                            for n in sim.nodes.values()), 2)
            sync(host, 3)
            assert sim.wait_for(lambda: sim.sync_index == 2, 2)
            # settings are acknowledged with the SYNC index at which they took effect
            assert ctl.silence(2) == 2 and sim.node(2).inject.silent
            assert ctl.silence(2, False) == 2 and not sim.node(2).inject.silent
            assert ctl.drop_tpdo(1, 4) == 2 and sim.node(1).inject.drop_tpdo == 4
            assert ctl.delay_tpdo(1, 2) == 2 and sim.node(1).inject.delay_tpdo == 2
            ctl.refuse_transition(2, State.READY_TO_SWITCH_ON)
            assert sim.node(2).inject.refuse_from == State.READY_TO_SWITCH_ON
            ctl.refuse_transition(2, None)
            assert sim.node(2).inject.refuse_from is None
            ctl.stuck_statusword(1, 0x1234)
            assert ctl.report(1).statusword == 0x1234
            ctl.stuck_statusword(1, None)
            assert sim.node(1).inject.stuck_statusword is None
            ctl.set_step_limit(2, 50)
            assert sim.node(2).step_limit == 50
            ctl.set_step_limit(2, None)
            assert sim.node(2).step_limit is None
            # EMCY with register and vendor bytes: the frame on the bus and the drive's objects
            ctl.raise_emcy(2, 0x2310, register=0x03, vendor=b"\x01\x02\x03\x04\x05")
            emcy = None
            while emcy is None:
                m = host.recv(2)
                assert m is not None, "no EMCY frame"
                if m.arbitration_id == codec.EMCY_BASE + 2:
                    emcy = codec.decode_emcy(bytes(m.data))
            assert (emcy.code, emcy.register, emcy.vendor) == (0x2310, 0x03, b"\x01\x02\x03\x04\x05")
            fr = ctl.fault_report(2)
            assert (fr.last_emcy, fr.emcy_count, fr.error_code_603f, fr.error_register) == \
                (0x2310, 1, 0x2310, 0x03)
            assert ctl.report(2).state in (State.FAULT_REACTION_ACTIVE, State.FAULT)
            ctl.raise_emcy(1, 0x4310, fault=False)  # register from the code, no fault
            assert ctl.fault_report(1).error_register == 0x09
            assert ctl.report(1).state == State.SWITCH_ON_DISABLED
        finally:
            host.shutdown()


def test_refusals_and_timeouts(can_channel):
    with SimulatedDrives(can_channel, (1,), control_base=DEFAULT_CONTROL_BASE), \
            SimControl(can_channel, timeout_s=1) as ctl:
        with pytest.raises(SimControlError, match="UNKNOWN_NODE"):
            ctl.report(9)
        with pytest.raises(SimControlError, match="BAD_DATA"):
            ctl.request(Cmd.SILENCE, 1, b"\x01\x02")
        with pytest.raises(SimControlError, match="BAD_DATA"):
            ctl.request(Cmd.EMCY, 1, b"\x10\x23\x01")
        with pytest.raises(SimControlError, match="UNKNOWN_COMMAND"):
            ctl.request(0x3F, 1)  # type: ignore[arg-type]
    # without control_base the simulator ignores control frames: the client times out
    with SimulatedDrives(can_channel, (1,)), SimControl(can_channel, timeout_s=0.3) as ctl:
        with pytest.raises(SimControlError, match="no reply"):
            ctl.ping()


def test_control_frames_never_reach_a_canopen_host(can_channel):
    """Control traffic is 29-bit: the DriveSystem keeps working while a test injects faults."""
    cfg = make_config(*can_channel, cycle_s=STRICT_CYCLE_S)
    with SimulatedDrives(can_channel, (1, 2, 3, 4), positions=START,
                         sync_loss_periods=SIM_SYNC_LOSS_PERIODS,
                         control_base=DEFAULT_CONTROL_BASE) as sim, DriveSystem(cfg) as ds, \
            SimControl(can_channel) as ctl:
        ds.commission()
        ds.enable()
        for _ in range(5):
            ctl.report(1)
        rule = strict_tpdo_timeout(ds)
        at = ctl.silence(3)
        ev = ds.events.get(5)
        while ev is not None and ev.kind != "fault":
            ev = ds.events.get(5)
        assert ev is not None and ev.node_id == 3 and ev.fault.source == "tpdo-timeout"
        last = last_answered_sync(ev.fault)  # `at`, or later when the simulator ran behind
        assert at <= last <= at + rule, (at, ev)
        assert ev.sync_index == last + rule + 1, ev
        assert sim.node(3).inject.silent


def test_reply_filters_pass_replies_only():
    (flt,) = reply_filters()
    assert flt["extended"] and flt["can_id"] == DEFAULT_CONTROL_BASE | 0x8000
    reply = DEFAULT_CONTROL_BASE | (0x10 | 0x80) << 8 | 3
    request = DEFAULT_CONTROL_BASE | 0x10 << 8 | 3
    assert reply & flt["can_mask"] == flt["can_id"] & flt["can_mask"]
    assert request & flt["can_mask"] != flt["can_id"] & flt["can_mask"]
    with pytest.raises(ValueError):
        reply_filters(0x1D5C0001)


def test_cli_options():
    args = build_parser().parse_args(["--interface", "virtual", "--channel", "x", "--control",
                                      "--positions", "1:10,3:-7", "--sync-loss-periods", "0"])
    assert args.control == DEFAULT_CONTROL_BASE and args.sync_loss_periods == 0
    assert build_parser().parse_args(["--interface", "v", "--channel", "x"]).control is None
    assert build_parser().parse_args(["--interface", "v", "--channel", "x", "--control",
                                      "0x1A000000"]).control == 0x1A000000
    assert parse_positions("1:10,3:-7", (1, 2, 3)) == {1: 10, 3: -7}
    for bad in ("5:1", "1=3", "1:x"):
        with pytest.raises(SystemExit, match="--positions"):
            parse_positions(bad, (1, 2, 3))


def test_simulator_retries_a_full_tx_queue(can_channel):
    rx = open_can(*can_channel)
    flaky = EnobufsBus(open_can(*can_channel), fail=3)
    try:
        sim = SimulatedDrives(flaky, (1, 2), tx_retry_s=0.5)
        with sim:
            ids = set()
            while ids != {0x701, 0x702}:  # boot-up heartbeats get through after the retries
                m = rx.recv(2)
                assert m is not None, f"boot-up lost; retries {sim.tx_retries}"
                ids.add(m.arbitration_id)
        assert sim.tx_retries == 3 and sim.tx_dropped == 0
        flaky.fail = 10**6  # persistent: given up after tx_retry_s, then no more waiting
        sim2 = SimulatedDrives(flaky, (1, 2), tx_retry_s=0.05)
        sim2._send([(0x701, b"\x00"), (0x702, b"\x00"), (0x703, b"\x00")])
        assert sim2.tx_dropped == 3 and 0 < sim2.tx_retries < 10**6
    finally:
        flaky.shutdown()
        rx.shutdown()
    assert struct.calcsize("<BBHi") == 8


def test_quick_stop_ramp_is_exact_constant_deceleration():
    """One autonomous step longer than the ramp still moves v²/(2·0x6085) (the first step after
    a silent host spans the whole heartbeat timeout)."""
    from drivers.sim import SimNode

    node = SimNode(1, position=1000)
    node.od[(0x6085, 0)][1] = 200_000
    node.state = State.QUICK_STOP_ACTIVE
    node.vel = -10_000.0
    node._autonomous(0.15, 0.0, [])
    assert node.vel == 0.0 and node.pos == pytest.approx(1000 - 250)
    assert node.state == State.SWITCH_ON_DISABLED  # 0x605A = 2
    node = SimNode(2)
    node.od[(0x6085, 0)][1] = 200_000
    node.state, node.vel = State.FAULT_REACTION_ACTIVE, 10_000.0
    node._autonomous(0.01, 0.0, [])  # 10 ms of a 50 ms ramp
    assert node.vel == pytest.approx(8_000.0) and node.pos == pytest.approx(90.0)


def test_stop_handles_what_had_arrived(can_channel):
    """Frames received before stop() are still handled and recorded (the CLI writes the trace
    right after SIGTERM; a simulator lagging behind must not lose the last SYNCs)."""
    host = open_can(*can_channel)
    try:
        sim = SimulatedDrives(can_channel, (1,))
        with sim:
            host.send(can.Message(arbitration_id=0, data=codec.encode_nmt(codec.NmtCommand.START),
                                  is_extended_id=False))
            assert sim.wait_for(lambda: sim.node(1).nmt == codec.NmtState.OPERATIONAL, 2)
            with sim._lock:  # hold the simulator thread while 200 SYNCs queue up
                sync(host, 200)
        assert len(sim.trace()) == 200
    finally:
        host.shutdown()


def test_next_due_names_the_nearest_time_driven_event():
    from drivers.sim import SimNode

    node = SimNode(1, sync_loss_periods=3)
    node.boot(10.0)
    assert node.next_due(10.0) == pytest.approx(10.05)  # first heartbeat (50 ms)
    node.od[(0x1006, 0)][1] = 10_000
    node.od[(0x1016, 1)][1] = (127 << 16) | 150
    node.state, node.last_sync, node.last_host_hb = State.OPERATION_ENABLED, 10.0, 10.0
    node.nmt = codec.NmtState.OPERATIONAL
    node.tick(10.0)  # the event-driven TPDO1 (type 255) goes out; no timer: nothing due for it
    assert node.next_due(10.0) == pytest.approx(10.03, abs=1e-3)  # SYNC loss after 30 ms
    node.state = State.QUICK_STOP_ACTIVE
    assert node.next_due(10.0) == 10.0  # the statusword changed: TPDO1 is due
    node.tick(10.0)
    assert node.next_due(10.0) == pytest.approx(10.002)  # a running ramp
