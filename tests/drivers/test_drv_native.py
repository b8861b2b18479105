"""The native cycle core (drivers.native, drivers/native/_cyclecore.c): built with the package, the same
frames as the Python cycle, and every reason to hand a cycle back honoured.

These run on the test's bus (the in-process virtual bus by default: the wire's rings,
drivers.transport.wire; on the HIL harness's SocketCAN: the raw socket)."""
from __future__ import annotations

import dataclasses
import threading

import numpy as np
from drv_support import (
    NODES,
    START,
    applied_rows,
    make_config,
    ramp,
    running,
    strict_tpdo_timeout,
    wait_state,
)

from drivers import native
from drivers.system import DriveSystem

START_ARR = np.array([START[n] for n in NODES], dtype=np.int64)


def rows_of(sim, handle, n):
    return applied_rows(sim, handle.first_sync, n)


def test_the_core_is_built_with_the_package():
    assert native.load() is not None, native.status()
    assert native.status().startswith("native (")


def test_ring_keeps_order_refuses_when_full_and_wraps():
    lib = native.load()
    ring = native.Ring(lib, 4, 16)
    recs = [bytes([i]) * 16 for i in range(40)]
    assert ring.pop() is None
    for r in recs[:4]:
        assert ring.push(r)
    assert not ring.push(recs[4]) and len(ring) == 4
    assert [ring.pop() for _ in range(4)] == recs[:4]
    for r in recs[4:]:  # many times round the ring
        assert ring.push(r)
        assert ring.pop() == r
    assert ring.pop() is None and len(ring) == 0


def test_disabled_by_environment(monkeypatch, config):
    monkeypatch.setenv("MOLDCLEAN_NATIVE", "0")
    assert native.load() is None and "MOLDCLEAN_NATIVE=0" in native.status()
    with DriveSystem(config) as ds:
        assert ds.cycler.cycle_core == "python"


def test_steady_stream_runs_in_the_core_and_applies_every_planned_row(config):
    with running(config) as (sim, ds):
        cy = ds.cycler
        assert cy.cycle_core == "native"
        before = cy.native_cycles
        t0 = ds.cycle_timing(measure_work=True)
        t = ramp(ds.actual_positions(), [40, -30, 20, 10], 400, rest=5)
        h = ds.start_stream(t)
        res = h.wait(30)
        assert res.reason == "completed", res.message
        assert cy.native_cycles - before >= len(t) // 2, cy.native_reasons
        d = ds.cycle_timing(measure_work=False).since(t0)  # the benches' split of own work
        assert 0 < d.native_work_cycles <= d.work_cycles and d.native_cycles <= d.cycles
        assert 0 < d.native_work_ns <= d.work_ns
        np.testing.assert_array_equal(rows_of(sim, h, len(t)), t)
        snap = h.snapshot()
        assert snap.cycle_acked == len(t) - 1


def test_same_rows_as_the_python_cycle(monkeypatch, can_channel):
    """One plan, streamed once natively and once in Python: the drives apply the same rows."""
    got = {}
    for mode in ("1", "0"):
        monkeypatch.setenv("MOLDCLEAN_NATIVE", mode)
        cfg = make_config(can_channel[0], f"{can_channel[1]}-{mode}")
        with running(cfg) as (sim, ds):
            assert ds.cycler.cycle_core == ("native" if mode == "1" else "python")
            t = ramp(ds.actual_positions(), [25, 25, -25, 5], 300, rest=3)
            h = ds.start_stream(t)
            assert h.wait(30).reason == "completed"
            got[mode] = rows_of(sim, h, len(t))
    np.testing.assert_array_equal(got["1"], got["0"])


def test_hold_resume_abort_reach_a_native_stream(config):
    with running(config) as (sim, ds):
        cy = ds.cycler
        t = ramp(ds.actual_positions(), [30, 30, 30, 30], 3000)
        h = ds.start_stream(t)
        assert cy.wait_for(lambda: cy.native_cycles > 20, 10)
        h.hold()
        wait_state(h, "held", 10)
        held_at = h.snapshot().cycle_sent
        assert held_at < len(t) - 100
        h.resume()
        wait_state(h, "running", 10)
        assert cy.wait_for(lambda: h.snapshot().cycle_sent > held_at + 50, 10)
        h.abort()
        res = h.wait(10)
        assert res.reason == "aborted"
        # every row the drives applied moves within the plan's own steps (a stop along the path)
        rows = rows_of(sim, h, res.last_cycle_acked + 1)
        assert np.abs(np.diff(rows, axis=0)).max() <= 30 + 1


def test_silent_drive_trips_the_tpdo_rule_inside_the_core(strict_config):
    with running(strict_config) as (sim, ds):
        cy = ds.cycler
        h = ds.start_stream(ramp(ds.actual_positions(), [10, 10, 10, 10], 5000))
        assert cy.wait_for(lambda: cy.native_cycles > 20, 10)
        rule = strict_tpdo_timeout(ds)
        sim.drop_tpdo(3)
        res = h.wait(10)
        assert res.reason == "faulted" and res.fault.source == "tpdo-timeout", res
        assert res.fault.node_id == 3 and f"for {rule + 1} cycles" in res.message
        assert cy.native_reasons.get(native.C.R_CHECK, 0) >= 1


def test_following_error_trips_inside_the_core(can_channel):
    cfg = make_config(*can_channel)
    cfg = dataclasses.replace(cfg, axes=tuple(dataclasses.replace(a, following_error_window=50)
                                               for a in cfg.axes))
    with running(cfg) as (sim, ds):
        cy = ds.cycler
        h = ds.start_stream(ramp(ds.actual_positions(), [20, 20, 20, 20], 5000))
        assert cy.wait_for(lambda: cy.native_cycles > 20, 10)
        sim.set_step_limit(2, 1)  # drive 2 falls behind by ~19 counts a cycle
        res = h.wait(10)
        assert res.reason == "faulted" and res.fault.node_id == 2, res
        # the host's rule (or the drive's own 0x6065 check, whichever sees it first)
        assert res.fault.source in ("following-error", "statusword", "emcy"), res


def test_disable_during_a_native_stream_is_sent_at_once(config):
    with running(config) as (sim, ds):
        cy = ds.cycler
        h = ds.start_stream(ramp(ds.actual_positions(), [10, 10, 10, 10], 5000))
        assert cy.wait_for(lambda: cy.native_cycles > 20, 10)
        ds.disable(timeout_s=2.0)  # fails unless the new controlword reached the drives
        res = h.wait(10)
        assert res.reason in ("faulted", "stopped")


def test_closing_leaves_no_wire_thread(config):
    with running(config) as (_sim, ds):
        assert any(t.name == "drivers-wire" for t in threading.enumerate())
        ds.start_stream(ramp(ds.actual_positions(), [10, 10, 10, 10], 2000))
    # the autouse fixture checks that no thread is left; say it here too
    assert not any(t.name in ("drivers-wire", "drivers-cycle") and t.is_alive()
                   for t in threading.enumerate())
