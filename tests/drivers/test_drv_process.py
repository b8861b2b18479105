"""DriveProcess: the drive layer in a spawned motion process, against the simulated drives that
live in the same child (the in-process virtual bus is per process; with MOLDCLEAN_CAN_INTERFACE=
socketcan the child opens vcan0 the same way)."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
from drv_support import SIM_SYNC_LOSS_PERIODS, START, applied_rows, make_config, ramp, wait_state
from polling import until

from drivers.errors import (
    ConfigError,
    DriveError,
    DriveFault,
    DriveTimeout,
    FaultInfo,
    MotionProcessDied,
    SdoAbort,
    StreamRefused,
)
from drivers.motion_process.client import DriveProcess
from drivers.motion_process.server import RemoteTraceback, pack_error, unpack_error
from drivers.protocol.cia402 import State

ROOT = Path(__file__).resolve().parents[2]
SIM = {"positions": START, "sync_loss_periods": SIM_SYNC_LOSS_PERIODS}


def opened(config, **kw) -> DriveProcess:
    kw.setdefault("sim_options", SIM)
    return DriveProcess(config, simulated=True, **kw)


def enabled(dp: DriveProcess) -> DriveProcess:
    dp.commission(timeout_s=5.0)
    dp.enable()
    return dp


def applied(dp, handle, n=None) -> np.ndarray:
    """Targets the simulator applied from the stream's first SYNC (``n`` rows: once it has
    processed them all; it may run behind the host)."""
    if n is not None:
        return applied_rows(dp.sim, handle.first_sync, n)
    rows = {r[0]: r[2:] for r in dp.sim.trace()}
    return np.array([rows[k] for k in range(handle.first_sync, max(rows) + 1)], dtype=np.int64)


def feedback_reaches(dp, positions, timeout=5.0) -> bool:
    """Wait (re-checked as the simulator makes progress) until the host reports ``positions``."""
    want = np.asarray(positions)
    return dp.sim.wait_for(lambda: (dp.actual_positions() == want).all(), timeout)


def wait_sent(handle, n, timeout=5.0):
    deadline = time.monotonic() + timeout
    while handle.snapshot().cycle_sent < n:
        assert time.monotonic() < deadline and not handle.done, handle.snapshot()


def wait_report(path: Path, timeout=20.0) -> dict:
    until(path.exists, timeout, "the motion process's exit report written")
    return json.loads(path.read_text())


def gone(pid: int) -> bool:
    try:
        status = Path(f"/proc/{pid}/status").read_text()
    except FileNotFoundError:
        return True
    return "\nState:\tZ" in status  # an orphan nobody reaps yet: it has exited


# --- errors across the pipe (pure) --------------------------------------------------------
@pytest.mark.parametrize("exc", [
    DriveFault(FaultInfo(2, "emcy", emcy_code=0x2310, error_register=3,
                         register_bits=("generic", "current"), vendor=b"\x01\x02")),
    DriveTimeout("stuck", node_id=3, observed="0x0240"),
    StreamRefused("step too big", axis="y", index=17),
    ConfigError("axes[0].mode", "no csp"),
    SdoAbort(1, 0x2345, 0, 0x06020000, "object does not exist"),
    DriveError("plain"), ValueError("builtin"),
])
def test_errors_round_trip_with_type_and_fields(exc):
    back = unpack_error(*pack_error(exc))
    assert type(back) is type(exc) and back.args == exc.args and str(back) == str(exc)
    assert vars(back) == vars(exc)
    assert isinstance(back.__cause__, RemoteTraceback)


def test_no_process_before_open(config):
    dp = opened(config)
    assert dp.pid is None and not dp.alive and not dp.commissioned
    assert dp.snapshot().drives == ()
    dp.close()


# --- streaming through the proxy ----------------------------------------------------------
def test_stream_received_exactly_by_the_simulator(config):
    with opened(config) as dp:
        enabled(dp)
        assert dp.commissioned and dp.alive and dp.pid != os.getpid()
        start = dp.actual_positions()
        assert start.dtype == np.int64 and start.tolist() == [START[n] for n in (1, 2, 3, 4)]
        tg = ramp(start, [37, -21, 9, 55], 400, rest=5)
        h = dp.start_stream(tg)
        res = h.wait(15)
        assert res.reason == "completed" and res.last_cycle_acked == len(tg) - 1, res
        assert h.done and h.state == "completed"
        assert (applied(dp, h, len(tg)) == tg).all()  # every cycle, none missing or repeated
        assert [ev.state for ev in h.events().drain()][-1] == "completed"
        snap = h.snapshot()
        assert snap.state == "completed" and snap.cycle_acked == len(tg) - 1
        assert feedback_reaches(dp, tg[-1])
        system = dp.snapshot()
        assert system.cycling and [d.state for d in system.drives] == ["operation_enabled"] * 4
        assert "completed" in [ev.state for ev in dp.events.drain()]  # system-wide queue too
        assert all(dp.sim.state(n) == State.OPERATION_ENABLED for n in (1, 2, 3, 4))
    assert not dp.alive and dp.failure is None


def test_hold_resume_abort(config):
    with opened(config) as dp:
        enabled(dp)
        tg = ramp(dp.actual_positions(), [150, 90, -60, 200], 600)
        h = dp.start_stream(tg)
        wait_sent(h, 100)
        h.hold()
        held = wait_state(h, "held")  # the row sent after this SYNC is the standstill row
        still = applied_rows(dp.sim, held.sync_index + 1, 6)  # applied, and 5 SYNCs more
        held_at = still[0]
        assert (still == held_at).all()
        assert feedback_reaches(dp, held_at)
        s0 = dp.snapshot().sync_index
        assert dp.sim.wait_for(lambda: dp.sim.sync_index >= s0 + 5, 2)
        assert (dp.actual_positions() == held_at).all() and h.state == "held"
        h.resume()
        wait_state(h, "running")
        wait_sent(h, h.snapshot().cycle_sent + 50)
        h.abort()
        res = h.wait(5)
        assert res.reason == "aborted" and h.state == "aborted"
        path = applied(dp, h)
        steps = np.abs(np.diff(path, axis=0))
        assert steps.max() <= np.abs(np.diff(tg, axis=0)).max() + 1  # no jump, ever
        assert (steps == 0).all(axis=1).any()  # the hold stood still
        assert path[-1, 0] < tg[-1, 0]  # the abort stopped before the end
        assert all(dp.sim.state(n) == State.READY_TO_SWITCH_ON for n in (1, 2, 3, 4))
        h.abort()  # on a finished stream: nothing, like StreamHandle


def test_injected_fault_propagates_as_the_same_error(config):
    with opened(config) as dp:
        enabled(dp)
        h = dp.start_stream(ramp(dp.actual_positions(), [40, 40, 40, 40], 3000))
        wait_sent(h, 30)
        dp.sim.raise_emcy(4, 0x2310, register=0x03, vendor=b"\x11\x22\x33\x44\x55")
        res = h.wait(5)
        assert res.reason == "faulted" and isinstance(res.fault, FaultInfo)
        f = res.fault
        assert (f.node_id, f.emcy_code, f.error_register) == (4, 0x2310, 0x03)
        assert f.register_bits == ("generic", "current") and f.vendor == b"\x11\x22\x33\x44\x55"
        assert f.error_code_603f == 0x2310 and "0x603F=0x2310" in f.describe()  # read by SDO
        assert dp.snapshot().drives[3].last_fault == f
        ev = None
        while ev is None or ev.kind != "fault" or ev.fault.error_code_603f is None:
            ev = dp.events.get(5)  # the follow-up fault event crosses the pipe too
            assert ev is not None
        assert ev.fault == f
        with pytest.raises(DriveFault) as ei:
            dp.enable()
        assert ei.value.fault.node_id == 4 and ei.value.fault.emcy_code == 0x2310
        assert ei.value.fault.error_code_603f == 0x2310
        assert "node 4" in str(ei.value) and isinstance(ei.value.__cause__, RemoteTraceback)
        dp.reset_faults()
        dp.enable()
        assert dp.sim.state(4) == State.OPERATION_ENABLED


def test_refusals_reraised_with_fields(config):
    with opened(config) as dp:
        enabled(dp)
        start = dp.actual_positions()
        bad = ramp(start, [10, 10, 10, 10], 50)
        bad[:, 1] += 7
        with pytest.raises(StreamRefused) as ei:
            dp.start_stream(bad)
        assert (ei.value.axis, ei.value.index) == ("y", 0) and isinstance(ei.value, ValueError)
        jump = ramp(start, [10, 10, 10, 10], 50)
        jump[20:, 2] += 1000
        with pytest.raises(StreamRefused) as ei:
            dp.start_stream(jump)
        assert (ei.value.axis, ei.value.index) == ("z", 19)
        with pytest.raises(StreamRefused, match="integer counts"):
            dp.start_stream(jump.astype(float))
        h = dp.start_stream(ramp(start, [5, 5, 5, 5], 40))  # nothing half-done by the refusals
        assert h.wait(5).reason == "completed"


def test_commissioning_errors_reraised_with_fields(can_channel):
    with opened(make_config(*can_channel), sim_options={**SIM, "supported_modes": 0x41}) as dp:
        with pytest.raises(ConfigError) as ei:
            dp.commission(timeout_s=2)
        assert ei.value.key == "axes[0].mode" and not dp.commissioned
    with opened(make_config(*can_channel)) as dp:
        dp.sim.silence(3)
        with pytest.raises(DriveTimeout) as ei:
            dp.commission(timeout_s=0.5)
        assert (ei.value.node_id, ei.value.observed) == (3, "no boot-up")


# --- one side dies ---------------------------------------------------------------------------
def test_child_killed_parent_reports_every_axis_faulted(config):
    with opened(config) as dp:
        enabled(dp)
        h = dp.start_stream(ramp(dp.actual_positions(), [50, 50, 50, 50], 5000))
        wait_sent(h, 30)
        os.kill(dp.pid, signal.SIGKILL)
        res = h.wait(5)
        assert res.reason == "faulted" and res.fault.source == "motion-process"
        assert "SIGKILL" in res.message and "died" in res.message
        assert h.state == "faulted" and h.snapshot().state == "faulted"
        assert not dp.alive and not dp.commissioned and "SIGKILL" in dp.failure
        drives = dp.snapshot().drives
        assert [d.state for d in drives] == ["fault"] * 4
        assert all(d.alarm and not d.referenced and d.last_fault.source == "motion-process"
                   and "SIGKILL" in d.last_fault.describe() for d in drives)
        assert any(ev.kind == "fault" and ev.fault.source == "motion-process"
                   for ev in dp.events.drain())
        with pytest.raises(MotionProcessDied, match="SIGKILL"):
            dp.actual_positions()
        with pytest.raises(MotionProcessDied):
            dp.enable()
        h.abort()  # a dead stream: no error


def test_parent_connection_dropped_child_stops_along_the_path(config, tmp_path):
    report = tmp_path / "exit.json"
    with opened(config, exit_report=str(report)) as dp:
        enabled(dp)
        tg = ramp(dp.actual_positions(), [200, 0, 0, 0], 1000)
        h = dp.start_stream(tg)
        wait_sent(h, 200)
        dp._cmd.conn.close()  # what the child sees when the parent's end of the pipe goes away
        rep = wait_report(report)
        assert rep["reason"] == "parent connection closed"
        assert rep["streams"][-1]["result"] == "aborted"
        assert set(rep["sim_states"].values()) == {State.READY_TO_SWITCH_ON.value}
        _assert_stopped_along_the_path(rep, tg)


def test_parent_killed_child_stops_along_the_path_and_exits(can_channel, tmp_path):
    """A real kill -9 of the process that owns the DriveProcess."""
    report = tmp_path / "exit.json"
    code = f"""
import sys, time
sys.path[:0] = [{str(ROOT)!r}, {str(ROOT / 'tests' / 'drivers')!r}]
from drv_support import START, make_config, ramp
from drivers.motion_process.client import DriveProcess
dp = DriveProcess(make_config(*{tuple(can_channel)!r}), simulated=True,
                  sim_options={SIM!r}, exit_report={str(report)!r}).open()
dp.commission(5.0); dp.enable()
h = dp.start_stream(ramp(dp.actual_positions(), [200, 0, 0, 0], 1000))
while h.snapshot().cycle_sent < 200 and not h.done: time.sleep(0.01)
print(dp.pid, h.state, flush=True)
time.sleep(60)
"""
    parent = subprocess.Popen([sys.executable, "-c", code], stdout=subprocess.PIPE, text=True)
    try:
        pid, state = parent.stdout.readline().split()
        assert state == "running", state  # still streaming when its parent dies
        child = int(pid)
        parent.send_signal(signal.SIGKILL)
        parent.wait(5)
        rep = wait_report(report)
    finally:
        parent.kill()
        parent.wait()
        parent.stdout.close()
    assert rep["pid"] == child and "parent" in rep["reason"]
    assert rep["streams"][-1]["result"] == "aborted"
    assert set(rep["sim_states"].values()) == {State.READY_TO_SWITCH_ON.value}
    tg = ramp(np.array([START[n] for n in (1, 2, 3, 4)]), [200, 0, 0, 0], 1000)
    _assert_stopped_along_the_path(rep, tg)
    until(lambda: gone(child), 10, "the orphaned motion process exited")


def _assert_stopped_along_the_path(rep: dict, tg: np.ndarray) -> None:
    rows = np.array([r[2:] for r in rep["trace"] if None not in r[2:]], dtype=np.int64)
    assert (rows[:, 1:] == tg[0, 1:]).all()  # the axes that do not move never moved
    x = rows[:, 0]
    v = np.diff(x)
    assert (v >= 0).all() and v.max() <= np.abs(np.diff(tg[:, 0])).max()  # on the path, no jump
    peak = int(np.argmax(v == v.max()))
    assert (np.diff(v[peak:]) <= 1).all()  # decelerating to standstill, never accelerating again
    assert v[-1] == 0 and x[-1] < tg[-1, 0]  # stopped before the planned end
