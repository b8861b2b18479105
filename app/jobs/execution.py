"""The execution of the active job in its own thread, for :class:`app.jobs.runner.JobRunner`.

The thread enables the drives (homing the unreferenced axes when ``auto_home``), makes a
limit-checked move from the drives' actual position to the start (the plan's first point, or
the start of a later layer; ``planning.travel``), then streams every planned cycle unchanged.
While streaming it publishes progress at the runner's rate (≥ 5 Hz), commits a checkpoint at
every layer boundary the drives have acknowledged, and maps the stream's end to the job state:
completed, aborted, faulted (decoded reason) or interrupted (service shutdown).

:class:`ActiveJob` is what the runner's commands and the thread share of the one active job;
every change of its state goes through :meth:`JobExecution.transition` (recorded, then
published) under the runner's lock.
"""
from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

from drivers.cycle.stream import StreamEvent, StreamResult, StreamSnapshot
from drivers.errors import DriveError, DriveTimeout, FaultInfo

from ..hardware.motion import Hardware, fault_json
from ..planning.errors import PlanningError
from ..planning.machine import Machine
from ..planning.plan import Plan
from ..reasons import Reason, reason, said
from ..storage.database import Storage, StorageFull
from .answers import progress_event, timing_json
from .errors import PlanMismatch
from .events import EventBroker
from .motion import Segment, acked_row, build_segment, layers_done
from .states import (
    CAUSE_DRIVE,
    CAUSE_INFEASIBLE,
    CAUSE_INTERNAL,
    CAUSE_INVALID,
    CAUSE_STORAGE,
    JobState,
    check_transition,
)

log = logging.getLogger("moldclean.jobs")
S = JobState
#: how long a failed supervision waits for the stream to confirm its stop along the path [s]
STOP_WAIT_S = 120.0


@dataclass
class ActiveJob:
    """The one job in motion (or being started), shared by the runner and the job thread."""

    job_id: str
    plan_id: str
    plan: Plan
    start_layer: int
    state: JobState
    thread: threading.Thread | None = None
    handle: Any = None  # the stream handle of ``Hardware.start_stream``, once it streams
    segment: Segment | None = None
    run: int = -1
    abort_requested: bool = False
    stopped_by: dict[str, str] | None = None  # {action, who} of an abort or quick stop, for the end
    shutdown: bool = False
    next_layer: int = 0          # first layer not yet checkpointed
    plan_cycle: int = -1         # last plan cycle acknowledged (lower bound)
    snap: StreamSnapshot | None = None
    storage_stop: dict[str, str] | None = None  # {dir, cause}: the data directory stopped the job
    override: float = 100.0      # feed override [%] the stream is given (and every later one)
    held_by_override: bool = False  # HOLDING/HELD because the override went to 0 %
    started: float = field(default_factory=time.monotonic)


class JobExecution:
    """Runs the active job's thread (:meth:`run`) and records its state changes.

    lock : the runner's lock, held for every state change
    period_s : the progress events' period [s]
    release : called with the job once it has ended (the runner forgets it as active)
    totals : misses and acknowledged cycles of the finished streams; last_timing : the timing
        of the last one (``/metrics``)
    """

    def __init__(self, storage: Storage, broker: EventBroker, hardware: Hardware, machine: Machine,
                 lock: threading.RLock, *, period_s: float, auto_home: bool,
                 release: Callable[[ActiveJob], None]) -> None:
        self.storage, self.broker, self.hardware, self.machine = storage, broker, hardware, machine
        self._lock = lock
        self.period_s = period_s
        self.auto_home = auto_home
        self._release = release
        self.totals = {"misses": 0, "cycles": 0}
        self.last_timing: dict[str, Any] = {}

    def transition(self, a: ActiveJob, new: JobState, why: Reason,
                   stats: dict[str, Any] | None = None) -> None:
        """Move ``a`` to ``new`` (a valid transition), record it and publish it."""
        with self._lock:
            check_transition(a.state, new)
            self.storage.set_job_state(a.job_id, new.value, why, stats)
            self.broker.publish(a.job_id, "state", {"state": new.value,
                                                    "previous": a.state.value, **said(why)})
            a.state = new

    # ---- the job thread --------------------------------------------------------------------
    def run(self, a: ActiveJob) -> None:
        try:
            self.hardware.prepare_motion(auto_home=self.auto_home)
            actual = self.hardware.actual_positions()
            seg = build_segment(a.plan, self.machine, actual, a.start_layer)
            with self._lock:
                if a.abort_requested:
                    self._end(a, S.INTERRUPTED if a.shutdown else S.ABORTED,
                              reason("job.stopped_before_motion"))
                    return
                a.segment = seg
                a.run = self.storage.start_run(a.job_id, a.start_layer, seg.first_cycle,
                                               seg.prefix)
                a.handle = self.hardware.start_stream(seg.targets)
                if a.override != 100.0:  # a resumed job keeps its feed override
                    a.handle.set_rate(a.override / 100.0)
                # for the operator: layers counted from 1, times in seconds
                cyc = self.machine.cycle_s
                self.transition(a, S.RUNNING, reason(
                    "job.cleaning", layer=a.start_layer + 1,
                    approach_s=f"{seg.prefix * cyc:.1f}", total_s=f"{len(seg.targets) * cyc:.0f}"))
            try:
                result = self._monitor(a)
            except BaseException:
                self._stop_motion(a)  # whatever failed here, the axes stop along the path first
                raise
            self._finish(a, result)
        except DriveError as exc:
            self._fault(a, f"{type(exc).__name__}: {exc}", getattr(exc, "fault", None))
        except PlanningError as exc:  # e.g. the connecting move leaves the joint range
            self._fault(a, f"{type(exc).__name__}: {exc}", None, cause=CAUSE_INFEASIBLE)
        except PlanMismatch as exc:
            self._fault(a, f"{type(exc).__name__}: {exc}", None, cause=CAUSE_INVALID)
        except Exception as exc:  # keep the service alive, the job record tells why
            log.exception("job %s failed", a.job_id)
            self._fault(a, f"{type(exc).__name__}: {exc}", None, cause=CAUSE_INTERNAL)
        finally:
            self._release(a)

    def _monitor(self, a: ActiveJob) -> StreamResult:
        next_at = time.monotonic()
        while True:
            # absolute deadlines: the snapshot's own time does not stretch the period (a
            # relative wait would publish 9.6 instead of 10 per second); no burst after a stall
            now = time.monotonic()
            next_at = max(next_at + self.period_s, now)
            try:
                result = a.handle.wait(next_at - now)
            except DriveTimeout:
                result = None
            self._observe(a, a.handle.snapshot())
            for ev in a.handle.events().drain():
                self._stream_event(a, ev)
            if result is not None:
                return result
            if a.storage_stop is None:
                self._watch_storage(a)

    def _watch_storage(self, a: ActiveJob) -> None:
        """Records of this job wait for a disk that cannot take them: a checkpoint that is not
        on disk cannot be resumed from after a power cut, so the job stops along the path and
        ends faulted; the records are written once the disk has room again."""
        trouble, waiting, _ = self.storage.trouble()
        if trouble is None or not waiting:
            return
        a.storage_stop = {"dir": str(self.storage.data_dir), "cause": trouble.cause}
        log.error("job %s: stopping along the path: %s", a.job_id,
                  StorageFull(self.storage.data_dir, trouble.cause))
        a.handle.abort()

    def _stop_motion(self, a: ActiveJob) -> None:
        """Stop the stream along the path and wait for its end (bounded), after a failure of
        the job's own supervision; never raises."""
        handle = a.handle
        if handle is None or handle.done:
            return
        try:
            handle.abort()
            handle.wait(STOP_WAIT_S)
        except Exception:  # the stream's own checks still stop the drives
            log.exception("job %s: the stream did not confirm its stop", a.job_id)

    def _observe(self, a: ActiveJob, snap: StreamSnapshot) -> None:
        a.snap = snap
        seg = a.segment
        assert seg is not None  # set before the stream that is observed started
        c = seg.plan_cycle(acked_row(snap))
        a.plan_cycle = max(a.plan_cycle, c)
        done = layers_done(a.plan, a.plan_cycle)
        for layer in range(max(a.next_layer, a.start_layer), done):
            end = int(a.plan.layer_cycles[layer, 1])
            self.storage.checkpoint(a.job_id, layer, max(a.plan_cycle, end - 1))
            self.broker.publish(a.job_id, "layer_done", {"layer": layer, "cycle": a.plan_cycle})
            a.next_layer = layer + 1
        self.broker.publish(a.job_id, "progress", progress_event(
            a.state, a.plan, a.plan_cycle, snap, self.machine.cycle_s,
            self.machine.pulses_per_unit))

    def _stream_event(self, a: ActiveJob, ev: StreamEvent) -> None:
        if ev.kind == "state" and ev.state == "held":
            with self._lock:
                if a.state == S.HOLDING:
                    self.transition(a, S.HELD, reason("job.held"))
        elif ev.kind in ("fault", "bus"):
            detail = fault_json(ev.fault)
            self.broker.publish(a.job_id, "fault", {"message": ev.message, "node_id": ev.node_id,
                                                    "fault": detail})

    def _finish(self, a: ActiveJob, result: StreamResult) -> None:
        snap: StreamSnapshot = a.handle.snapshot()
        self._observe(a, snap)
        self.totals["misses"] += snap.deadline_misses
        self.totals["cycles"] += max(0, snap.cycle_acked + 1)
        self.last_timing = timing_json(snap)
        ended = result.reason
        if a.storage_stop is not None and ended != "completed":
            self._fault(a, "", None, cause=CAUSE_STORAGE)
            return
        if ended == "completed":
            with self._lock:
                self.transition(a, S.COMPLETING, reason("job.completing"))
            lc = a.plan.layer_cycles
            last = len(a.plan.q) - 1
            for layer in range(max(a.next_layer, a.start_layer), len(lc)):
                self.storage.checkpoint(a.job_id, layer, last)
                self.broker.publish(a.job_id, "layer_done", {"layer": layer, "cycle": last})
            a.plan_cycle = last
            self.storage.set_last_cycle(a.job_id, last)
            self._end(a, S.COMPLETED, reason("job.completed"))
        elif a.shutdown:
            self._end(a, S.INTERRUPTED, reason("job.shutdown", detail=result.message))
        elif ended == "aborted":
            self._end(a, S.ABORTED, reason("job.stopped", **a.stopped_by) if a.stopped_by
                      else reason("job.stopped_by_stream", detail=result.message or "aborted"))
        else:  # faulted / stopped: a drive, bus or timing stop condition
            self._fault(a, result.message or ended, result.fault)

    def _fault(self, a: ActiveJob, message: str, fault: FaultInfo | None,
               cause: str = CAUSE_DRIVE) -> None:
        """End the job as faulted. ``cause`` (stored in the job's stats) tells a drive or bus
        stop from a refused move, a plan that does not fit, or an internal error."""
        detail = fault_json(fault)
        if cause == CAUSE_STORAGE:
            why = reason("fault.storage", **(a.storage_stop or {"dir": "?", "cause": "?"}))
        elif fault is None:
            why = reason("fault.internal" if cause == CAUSE_INTERNAL else "fault.stream",
                         detail=message)
        elif message and message not in fault.describe():
            why = reason("fault.drive_detail", fault=fault.describe(), detail=message)
        else:
            why = reason("fault.drive", fault=fault.describe())
        # a drive fault stays active until the drives are reset; a job stopped by the service
        # itself was a moment, cleared when recorded (both wait for an acknowledgement)
        self.storage.add_fault("drive_fault" if fault is not None else "job_fault", why,
                               a.job_id, detail, active=fault is not None)
        self.broker.publish(a.job_id, "fault", {**said(why, "message"), "fault": detail})
        with self._lock:
            if a.shutdown and fault is None:
                self._end(a, S.INTERRUPTED, reason("job.shutdown_fault", detail=message))
            else:
                self._end(a, S.FAULTED, why, cause)

    def _end(self, a: ActiveJob, state: JobState, why: Reason, cause: str | None = None) -> None:
        with self._lock:
            if a.run >= 0:
                self.storage.end_run(a.job_id, a.run, state.value, a.plan_cycle)
            if a.plan_cycle >= 0:
                self.storage.set_last_cycle(a.job_id, a.plan_cycle)
            stats: dict[str, Any] = {"timing": timing_json(a.snap)}
            if cause is not None:
                stats["cause"] = cause
            self.transition(a, state, why, stats=stats)
            self._release(a)
