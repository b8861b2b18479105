"""0x603F after a drive alarm: read by SDO off the cycle thread (drivers.cycle.diagnosis) and
carried by the FaultInfo of the stream result, the snapshot, DriveFault and the fault events — or
left out when the drive does not answer, without holding up the stop."""
import numpy as np
import pytest
from drv_support import ramp, running, strict_tpdo_timeout

from drivers.errors import DriveFault
from drivers.protocol.cia402 import State
from drivers.sim.node import SimNode

HEALTHY_STOPPED = State.READY_TO_SWITCH_ON  # Shutdown at standstill after a fault stop


def streaming(ds, n=2000, sent=30):
    h = ds.start_stream(ramp(ds.actual_positions(), [40, -40, 40, 40], n))
    assert ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= sent, 5)
    return h


def fault_events(ds, node):
    return [ev.fault for ev in ds.events.drain() if ev.kind == "fault" and ev.node_id == node]


def test_emcy_fault_reports_603f(config):
    with running(config) as (sim, ds):
        h = streaming(ds)
        sim.raise_emcy(3, 0x2310, register=0x03)
        res = h.wait(5)
        assert res.reason == "faulted"
        f = res.fault
        assert (f.node_id, f.source, f.emcy_code) == (3, "emcy", 0x2310)
        assert f.error_code_603f == 0x2310 == sim.node(3)._get(0x603F)
        assert "0x603F=0x2310" in f.describe()
        assert res.message == f.describe()  # the stream's message is the completed one
        assert ds.snapshot().drives[2].last_fault.error_code_603f == 0x2310
        events = fault_events(ds, 3)
        assert events[0].error_code_603f is None  # reported at once, before the SDO read ...
        assert events[-1] == f  # ... and again once 0x603F is known
        with pytest.raises(DriveFault) as ei:
            ds.enable()
        assert ei.value.fault.error_code_603f == 0x2310
        assert all(sim.state(n) == HEALTHY_STOPPED for n in (1, 2, 4))
        assert ds._diagnosis.reads == 1 and ds._diagnosis.failures == 0


def test_statusword_fault_reads_the_drives_own_code(config):
    """No EMCY at all: only the statusword shows Fault; 0x603F is what the drive holds."""
    with running(config) as (sim, ds):
        sim.node(2).od[(0x603F, 0)][1] = 0x7121  # the drive's code (idle bus: no SDO running)
        h = streaming(ds)
        sim.stuck_statusword(2, 0x0208)  # Fault
        res = h.wait(5)
        assert res.reason == "faulted"
        f = res.fault
        assert (f.node_id, f.source, f.emcy_code) == (2, "statusword", None)
        assert f.error_code_603f == 0x7121
        assert "0x603F=0x7121" in f.describe()
        assert ds.snapshot().drives[1].last_fault.error_code_603f == 0x7121


def test_no_sdo_answer_stop_completes_without_603f(config):
    with running(config) as (sim, ds):
        h = streaming(ds)
        sim.mute_sdo(4)
        sim.raise_emcy(4, 0x3210)
        res = h.wait(5)
        assert res.reason == "faulted"
        f = res.fault
        assert (f.node_id, f.emcy_code, f.error_code_603f) == (4, 0x3210, None)
        assert "0x603F" not in f.describe() and "0x603F" not in res.message
        assert ds.cycler.stream is None
        assert all(sim.state(n) == HEALTHY_STOPPED for n in (1, 2, 3))
        # the result waits for the read for a bounded number of cycles only, which a loaded
        # machine may run through before the diagnosis thread's own SDO timeout: wait for it
        assert ds.cycler.wait_for(lambda: not ds._diagnosis.pending(), 5)
        assert ds.snapshot().drives[3].last_fault.error_code_603f is None
        assert all(e.error_code_603f is None for e in fault_events(ds, 4))
        assert ds._diagnosis.failures == 1 and ds._diagnosis.reads == 0


def test_slow_sdo_answer_never_delays_the_stop(config):
    """The drive answers the 0x603F read after half the read's timeout (0.25 s): the axes have
    stopped long before; only the result waits for the code. Measured in time on the
    simulator's SYNC timestamps, not in cycles: a loaded host skips deadlines."""
    with running(config) as (sim, ds):
        h = streaming(ds)
        delay = 0.5 * ds._diagnosis.timeout_s
        sim.delay_sdo(3, delay)
        sim.raise_emcy(3, 0x2310)
        res = h.wait(5)
        assert res.reason == "faulted" and res.fault.error_code_603f == 0x2310
        events = ds.events.drain()
        completed = next(ev for ev in events if ev.kind == "fault" and ev.fault.error_code_603f)
        final = next(ev for ev in events if ev.kind == "state" and ev.state == "faulted")
        assert completed.sync_index <= final.sync_index
        assert sim.wait_for(lambda: sim.sync_index >= completed.sync_index, 2)
        trace = sim.trace()
        rows = {r[0]: np.array(r[2:]) for r in trace}
        t_sync = {r[0]: r[1] for r in trace}
        applied = np.array([rows[k] for k in range(h.first_sync, completed.sync_index + 1)])
        moving = np.flatnonzero(np.abs(np.diff(applied, axis=0)).sum(axis=1))
        still_from = h.first_sync + int(moving[-1]) + 1  # the SYNC from which nothing moved
        # standstill well before the answer: at least half the answer's delay
        assert t_sync[completed.sync_index] - t_sync[still_from] >= 0.5 * delay, \
            (still_from, completed.sync_index)
        assert all(sim.state(n) == HEALTHY_STOPPED for n in (1, 2, 4))


def test_silent_drive_stop_completes_without_603f(strict_config):
    with running(strict_config) as (sim, ds):
        h = streaming(ds)
        strict_tpdo_timeout(ds)
        sim.silence(1)  # no TPDO, heartbeat, EMCY or SDO answer
        res = h.wait(5)
        assert res.reason == "faulted"
        assert (res.fault.node_id, res.fault.source) == (1, "tpdo-timeout")
        assert res.fault.error_code_603f is None
        rows = {r[0]: np.array(r[2:]) for r in sim.trace()}
        applied = np.array([rows[k] for k in range(h.first_sync, max(rows) + 1)])
        assert (np.diff(applied[:, 1]) <= 0).all()  # y still stopped along the path
        assert all(sim.state(n) == HEALTHY_STOPPED for n in (2, 3, 4))


def test_sdo_abort_leaves_603f_out(config):
    with running(config) as (sim, ds):
        h = streaming(ds)
        sim.abort_sdo(1)  # every SDO answered with abort 0x08000020
        sim.raise_emcy(1, 0x8611)
        res = h.wait(5)
        assert res.reason == "faulted" and res.fault.emcy_code == 0x8611
        assert res.fault.error_code_603f is None
        assert ds.cycler.wait_for(lambda: not ds._diagnosis.pending(), 5)
        assert ds._diagnosis.failures == 1
        assert sim.error is None


def test_idle_alarm_also_diagnosed(config):
    """No stream: the snapshot's last fault gets the code too."""
    with running(config) as (sim, ds):
        sim.raise_emcy(2, 0x4310)
        assert ds.cycler.wait_for(
            lambda: (f := ds.snapshot().drives[1].last_fault) is not None
            and f.error_code_603f == 0x4310, 2)
        ds.reset_faults()
        assert sim.node(2)._get(0x603F) == 0  # cleared by the reset in the drive


def test_sim_sets_603f_to_the_emcy_code():
    node = SimNode(7)
    node.boot(0.0)
    frames = node.fault(0xFF23, 0.0, register=0x81)
    assert node._get(0x603F) == 0xFF23 and node._get(0x1001) == 0x81
    assert frames and frames[0][0] == 0x87
