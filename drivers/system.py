"""DriveSystem: commissioning, enable, homing, fault reset and streaming of N CiA 402 drives.

Owns (or borrows) one python-can bus and the one cycle thread (:mod:`drivers.cycle.cycler`). All
methods run in the caller's thread and *wait on cycle events* with explicit timeouts; they never
block the cycle thread and never talk to the socket directly. Three layers, each typed by the
one beneath: open/close (:mod:`drivers.lifecycle`), the step sequences — commissioning, enable,
disable, fault reset, homing (:mod:`drivers.sequences`) — and, here, observation and streaming.
It satisfies :class:`drivers.control.DriveControl`.
"""
from __future__ import annotations

import time
from typing import TYPE_CHECKING

import numpy as np

from .control import LATENESS_BOUNDS_US, DriveControl, DriveSnapshot, LatenessHistogram, SystemSnapshot
from .cycle import rt
from .cycle.scaling import RATE_MAX
from .cycle.stream import DriveStatus, EventQueue, StreamHandle, StreamRun, StreamSnapshot
from .errors import DriveError, StreamRefused
from .protocol.cia402 import State
from .sequences import DriveSequences


class DriveSystem(DriveSequences):
    """The drives on one bus (see the module docstring). Use as a context manager."""

    # --- observation --------------------------------------------------------------------
    def actual_positions(self) -> np.ndarray:
        """Position actual of every axis, shape (n_axes,), int64 counts (latest TPDO1)."""
        cy = self.cycler
        missing = [a.node_id for a in cy.axes if a.actual is None]
        if missing:
            raise DriveError(f"no position from node(s) {missing} yet")
        return np.array([a.actual for a in cy.axes], dtype=np.int64)

    def snapshot(self) -> SystemSnapshot:
        cy = self._cycler
        if cy is None:
            return SystemSnapshot.closed()
        now = time.monotonic_ns()
        drives = []
        for ax in cy.axes:
            st = self._state(ax)
            drives.append(DriveSnapshot(
                name=ax.name, node_id=ax.node_id, state=st.value, statusword=ax.statusword,
                actual=ax.actual, following_error=ax.fe, last_fault=ax.fault, alarm=ax.alarm,
                referenced=ax.referenced,
                tpdo_age_cycles=None if ax.tpdo_sync < 0 else cy.sync_index - ax.tpdo_sync,
                heartbeat_state=ax.hb_state.name.lower() if ax.hb_state is not None else None,
                heartbeat_age_ms=(now - ax.hb_ns) / 1e6 if ax.hb_ns else None))
        return SystemSnapshot(cy.sync_enabled, cy.sync_index, cy.deadline_misses,
                              cy.enobufs_retries, cy.stream is not None, tuple(drives))

    def lateness_histogram(self) -> LatenessHistogram:
        """Cumulative lateness histogram of the cycle thread (for metrics; O(bins), so ask for
        it when scraping, not every poll)."""
        cy = self._cycler
        if cy is None:
            return LatenessHistogram.empty()
        le, count, total_us = cy.hist.cumulative(LATENESS_BOUNDS_US)
        return LatenessHistogram(LATENESS_BOUNDS_US, le, count, total_us)

    def cycle_timing(self, measure_work: bool | None = None) -> rt.CycleTiming:
        """The cycle thread's cumulative timing counters (:class:`drivers.cycle.rt.CycleTiming`);
        ``measure_work`` True/False first switches the per-cycle work clock on/off (two CPU
        clock reads a cycle; benchmarks only). O(bins): not for every poll."""
        cy = self.cycler
        if measure_work is not None:
            cy.measure_work = bool(measure_work)
        return rt.CycleTiming(tuple(cy.hist.bins), cy.cycles, cy.deadline_misses,
                              cy.thread_cpu_ns() or 0, cy.work_ns_total, cy.work_cycles,
                              cy.sched, cy.cycle_ns, cy.thread_id,
                              cy.cycle_core, cy.native_cycles, cy.native_work_ns,
                              cy.native_work_cycles)

    # --- streaming ----------------------------------------------------------------------
    def start_stream(self, targets: np.ndarray, *, first_cycle: int = 0,
                     lease_cycles: int | None = None, from_outside: bool = False) -> StreamHandle:
        """Stream ``targets`` (shape (n, n_axes), int64 counts, one row per cycle) from row
        ``first_cycle``. Refused before any frame if the first row is not the actual position
        (± ``config.start_tolerance``), a step exceeds ``max_step`` or a target leaves the soft
        limits, or a drive is not enabled. With ``lease_cycles`` the stream halts along its
        path unless :meth:`StreamHandle.renew` comes within that many cycles each time (a
        jog's deadman). The feed override (:meth:`StreamHandle.set_rate`) goes up to
        :data:`drivers.cycle.scaling.RATE_MAX` where the axes' v/a/j limits allow. With
        ``from_outside`` an axis that stands outside its soft limits may be streamed between
        where it stands and its range (back into it, never further out)."""
        cy = self.cycler
        cfg = self.config
        t = np.asarray(targets)
        m = len(cfg.axes)
        if t.ndim != 2 or t.shape[1] != m or t.shape[0] < 1:
            raise StreamRefused(f"targets must have shape (n, {m}), got {t.shape}")
        if not np.issubdtype(t.dtype, np.integer):
            raise StreamRefused(f"targets must be integer counts, got dtype {t.dtype}")
        t = t.astype(np.int64)
        if not 0 <= first_cycle < t.shape[0]:
            raise StreamRefused(f"first_cycle {first_cycle} outside 0..{t.shape[0] - 1}",
                                index=first_cycle)
        if cy.stream is not None:
            raise StreamRefused("a stream is already active")
        if not self.commissioned or not cy.sync_enabled:
            raise StreamRefused("drives are not commissioned / not cycling")
        for ax in cy.axes:
            st = self._state(ax)
            if ax.alarm or st != State.OPERATION_ENABLED:
                alarm = ""
                if ax.alarm:
                    alarm = " with an active alarm" + (f" ({ax.fault.describe()})"
                                                       if ax.fault is not None else "")
                raise StreamRefused(f"axis {ax.name!r} (node {ax.node_id}) is {st.value}{alarm}; "
                                    "enable() first", axis=ax.name)
        if (t < -2**31).any() or (t >= 2**31).any():
            raise StreamRefused("targets must fit 32-bit positions")
        tt = t[first_cycle:]
        actual = self.actual_positions()
        for i, ac in enumerate(cfg.axes):
            if abs(int(tt[0, i]) - int(actual[i])) > cfg.start_tolerance:
                raise StreamRefused(
                    f"axis {ac.name!r}: first target {int(tt[0, i])} != actual position "
                    f"{int(actual[i])} (tolerance {cfg.start_tolerance} counts)",
                    axis=ac.name, index=first_cycle)
            if tt.shape[0] > 1:
                steps = np.abs(np.diff(tt[:, i]))
                k = int(np.argmax(steps))
                if steps[k] > ac.max_step:
                    raise StreamRefused(
                        f"axis {ac.name!r}: step {int(steps[k])} counts at cycle "
                        f"{first_cycle + k}->{first_cycle + k + 1} exceeds max_step {ac.max_step}",
                        axis=ac.name, index=first_cycle + k)
            lo, hi = ac.min_counts, ac.max_counts
            if from_outside:  # the range widened to where the axis stands, no further
                here = int(actual[i])
                lo = None if lo is None else min(lo, here)
                hi = None if hi is None else max(hi, here)
            for bound, bad in ((lo, lambda b, i=i: tt[:, i] < b),
                               (hi, lambda b, i=i: tt[:, i] > b)):
                if bound is not None and bad(bound).any():
                    k = int(np.argmax(bad(bound)))
                    raise StreamRefused(
                        f"axis {ac.name!r}: target {int(tt[k, i])} at cycle {first_cycle + k} "
                        f"outside soft limits [{lo}, {hi}]",
                        axis=ac.name, index=first_cycle + k)
        if lease_cycles is not None and not (isinstance(lease_cycles, int) and lease_cycles >= 1):
            raise StreamRefused(f"lease_cycles {lease_cycles!r} must be a positive integer")
        a_max = np.array([ac.a_max for ac in cfg.axes], dtype=np.float64)
        v_max = np.array([ac.v_max for ac in cfg.axes], dtype=np.float64)
        j_max = None if any(ac.j_max is None for ac in cfg.axes) else \
            np.array([ac.j_max for ac in cfg.axes], dtype=np.float64)
        # a leased stream (a jog) takes no override: its envelope is never needed
        run = StreamRun(t, first_cycle, a_max, cfg.cycle_s, EventQueue(cfg.events_maxsize),
                        self.events, v_max=v_max, j_max=j_max,
                        rate_max=1.0 if lease_cycles is not None else RATE_MAX,
                        lease_cycles=lease_cycles)
        run.misses0, run.enobufs0 = cy.deadline_misses, cy.enobufs_retries
        run.gc.__enter__()
        cy.stream = run
        run.scaler.prepare_rate_soon()
        return StreamHandle(run, self._stream_snapshot)

    def _stream_snapshot(self, run: StreamRun) -> StreamSnapshot:
        cy = self._cycler
        sync_index, rows = cy.published if cy is not None and cy.published else (-1, ())
        lat = run.hist.summary()
        drives = tuple(DriveStatus(ax.node_id, sw, act, fe, sync_index - ts if ts >= 0 else -1)
                       for ax, (sw, act, fe, ts) in zip(cy.axes, rows)) if cy else ()
        return StreamSnapshot(
            state=run.state, cycle_sent=run.sent, cycle_acked=run.acked,
            path_index=run.scaler.u, rate=run.scaler.r, lateness_p50_us=lat["p50_us"],
            lateness_p99_us=lat["p99_us"], lateness_max_us=lat["max_us"],
            deadline_misses=cy.deadline_misses - run.misses0 if cy else 0,
            enobufs_retries=cy.enobufs_retries - run.enobufs0 if cy else 0, drives=drives,
            message=run.message, rate_goal=run.override,
            rate_target=run.override if run.override <= 1.0 else min(run.override, run.scaler.cap()),
            rate_sync=run.rate_sync)


if TYPE_CHECKING:  # mypy checks that the system answers every call of the Protocol
    _answers: type[DriveControl] = DriveSystem
