"""The one job runner, used by the REST service and by ``moldclean run``.

At most one job is active. A job runs in its own thread: enable the drives (homing the
unreferenced axes when ``auto_home``), a limit-checked move from the drives' actual position to
the start (the plan's first point, or the start of a later layer; ``planning.travel``), then every planned
cycle unchanged. While streaming it publishes progress at ``progress_hz`` (≥ 5 Hz), commits a
checkpoint at every layer boundary the drives have acknowledged, and maps the stream's end to
the job state: completed, aborted, faulted (decoded reason) or interrupted (service shutdown).

Hold, resume and abort go to the streamer, which stops along the path under the axis limits.
An interrupted or faulted job resumes from the next unfinished layer; finished layers are never
repeated.
"""
from __future__ import annotations

import logging
import threading
import time
from dataclasses import dataclass, field
from typing import Any

from drivers.errors import DriveError, DriveTimeout

from ..hardware.motion import fault_json
from ..planning.errors import InvalidRequest, PlanningError
from ..planning.plan import Plan
from ..reasons import Reason, reason, said
from ..storage.database import Storage, new_id
from .answers import LiveJob, job_status, progress_event, timing_json
from .errors import Busy, InvalidTransition, NotFound, NotReady, PlanMismatch, quoted_id
from .events import EventBroker
from .library import PlanLibrary
from .motion import Segment, acked_row, build_segment, layers_done
from .states import (
    ACTIVE,
    CAUSE_DRIVE,
    CAUSE_INFEASIBLE,
    CAUSE_INTERNAL,
    CAUSE_INVALID,
    RESUMABLE,
    JobState,
    check_transition,
)

log = logging.getLogger("moldclean.jobs")
S = JobState
HOME_TIMEOUT_S = 60.0
JOIN_TIMEOUT_S = 15.0


@dataclass
class _Active:
    job_id: str
    plan_id: str
    plan: Plan
    start_layer: int
    state: JobState
    thread: threading.Thread | None = None
    handle: Any = None
    segment: Segment | None = None
    run: int = -1
    abort_requested: bool = False
    stopped_by: dict | None = None  # {action, who} of an abort or quick stop, for the end
    shutdown: bool = False
    next_layer: int = 0          # first layer not yet checkpointed
    plan_cycle: int = -1         # last plan cycle acknowledged (lower bound)
    snap: Any = None
    started: float = field(default_factory=time.monotonic)


class JobRunner:
    def __init__(self, storage: Storage, broker: EventBroker, hardware, machine,
                 library: PlanLibrary, *, progress_hz: float = 10.0, auto_home: bool = False):
        self.storage, self.broker, self.hardware = storage, broker, hardware
        self.machine, self.library = machine, library
        self.period_s = 1.0 / max(progress_hz, 5.0)
        self.auto_home = auto_home
        self._lock = threading.RLock()
        self._active: _Active | None = None
        self._closed = False
        self._totals = {"misses": 0, "cycles": 0}
        self._last_timing: dict[str, float] = {}

    # ---- life cycle ----------------------------------------------------------------------
    def recover(self) -> list[str]:
        """Mark jobs left active by a previous process as interrupted; returns their ids."""
        found = self.storage.list_jobs(limit=10_000, states=[s.value for s in ACTIVE])
        for row in found:
            self._transition_row(row, S.INTERRUPTED, reason("job.restarted", state=row["state"]))
        self.storage.close_open_runs(S.INTERRUPTED.value)  # runs[] of a killed process
        return [r["id"] for r in found]

    def close(self) -> None:
        """Controlled stop of an active job (→ interrupted, resumable) and join its thread."""
        with self._lock:
            self._closed = True
            a = self._active
            if a is not None:
                a.shutdown = a.abort_requested = True
                if a.handle is not None:
                    a.handle.abort()
        if a is not None and a.thread is not None:
            a.thread.join(JOIN_TIMEOUT_S)
            if a.thread.is_alive():  # pragma: no cover - would be a drive-layer hang
                log.error("job thread %s did not stop within %s s", a.job_id, JOIN_TIMEOUT_S)

    # ---- commands --------------------------------------------------------------------------
    def start(self, plan_id: str, start_layer: int | None, who: str) -> dict:
        with self._lock:
            self._refuse_if_busy()
            plan = self._plan_for_motion(plan_id)
            layer = start_layer or 0
            n = len(plan.layer_cycles)
            if not 0 <= layer < n:
                raise InvalidRequest(f"must be within 0..{n - 1} (the plan has {n} layers), "
                                     f"got {layer}", field="start_layer")
            self._check_ready()
            job_id = new_id("j")
            queued = reason("job.queued", who=who)
            self.storage.add_job(job_id, plan_id, who, S.QUEUED.value, layer, queued)
            self.broker.publish(job_id, "state", {"state": S.QUEUED.value, "previous": None,
                                                  **said(queued)})
            self._launch(job_id, plan_id, plan, layer, S.QUEUED, reason("job.started", who=who))
            return self.status(job_id)

    def hold(self, job_id: str, who: str) -> dict:
        with self._lock:
            a = self._require_active(job_id, "hold")
            check_transition(a.state, S.HOLDING, "hold")
            a.handle.hold()
            self._transition(a, S.HOLDING, reason("job.hold", who=who))
            return self.status(job_id)

    def resume(self, job_id: str, who: str) -> dict:
        with self._lock:
            a = self._active
            if a is not None and a.job_id == job_id:
                check_transition(a.state, S.RUNNING, "resume")
                a.handle.resume()
                self._transition(a, S.RUNNING, reason("job.resumed", who=who))
                return self.status(job_id)
            row = self._row(job_id)
            if S(row["state"]) not in RESUMABLE:
                check_transition(row["state"], S.STARTING, "resume")
            self._refuse_if_busy()
            plan = self._plan_for_motion(row["plan_id"])
            self._check_ready()
            layer = int(row["last_completed_layer"]) + 1
            self._launch(job_id, row["plan_id"], plan, layer, S(row["state"]),
                         reason("job.resumed_from", who=who, layer=layer + 1))
            return self.status(job_id)

    def abort(self, job_id: str, who: str, why: str = "abort") -> dict:
        with self._lock:
            a = self._active
            if a is not None and a.job_id == job_id:
                check_transition(a.state, S.ABORTING, why)
                a.abort_requested = True
                a.stopped_by = {"action": why, "who": who}
                if a.handle is not None:
                    a.handle.abort()
                self._transition(a, S.ABORTING, reason("job.stopping", action=why, who=who))
                return self.status(job_id)
            row = self._row(job_id)
            check_transition(row["state"], S.ABORTED, why)  # interrupted/faulted: no motion
            self._transition_row(row, S.ABORTED, reason("job.stopped_idle", action=why, who=who))
            return self.status(job_id)

    def quick_stop(self, who: str) -> dict:
        """Abort the active job along its path; with no job, stop and disable the drives."""
        with self._lock:
            a = self._active
            if a is not None and a.state not in (S.ABORTING, S.COMPLETING):
                self.abort(a.job_id, who, "quick-stop")
                return {"stopped_job": a.job_id, "detail": "job stopping along its path"}
        self.hardware.quick_stop()
        return {"stopped_job": None, "detail": "no job active: drives stopped and disabled"}

    def home(self, axes: list[str] | None, force: bool, who: str) -> dict:
        with self._lock:
            self._refuse_if_busy()
            self.hardware.home(axes, force=force, timeout_s=HOME_TIMEOUT_S)
        return {"drives": self.hardware.drives()}

    def reset_faults(self, who: str) -> dict:
        with self._lock:
            self._refuse_if_busy()
            self.hardware.reset()
            self.storage.clear_faults(["drive_fault"])  # the drives' alarms have cleared
        return {"drives": self.hardware.drives()}

    # ---- queries ---------------------------------------------------------------------------
    def wait_idle(self, poll_s: float = 0.5) -> None:
        """Block until no job is active (its thread has ended). Waits in slices so the main
        thread still runs its signal handlers (Ctrl-C → controlled stop)."""
        while True:
            a = self._active
            if a is None or a.thread is None:
                return
            a.thread.join(poll_s)

    def active_job(self) -> dict | None:
        a = self._active
        return None if a is None else {"id": a.job_id, "state": a.state.value}

    def state_of(self, job_id: str) -> JobState | None:
        a = self._active
        if a is not None and a.job_id == job_id:
            return a.state
        row = self.storage.get_job(job_id)
        return None if row is None else S(row["state"])

    def status(self, job_id: str) -> dict[str, Any]:
        """The job's status (:func:`app.jobs.answers.job_status`)."""
        row = self._row(job_id)
        plan_row = self.storage.get_plan(row["plan_id"]) or {"summary": {}}
        history = self.storage.job_history(job_id)
        checkpoints = self.storage.job_checkpoints(job_id)
        runs = self.storage.job_runs(job_id)
        a = self._active
        live = None
        if a is not None and a.job_id == job_id:
            snap = a.snap
            live = LiveJob(a.state, a.plan, a.plan_cycle, snap,
                           self.hardware.drives() if snap is None else None)
        return job_status(row, plan_row["summary"], history, checkpoints, runs, live,
                          last_event_id=self.broker.last_seq(job_id),
                          default_cycle_s=self.machine.cycle_s)

    def stream_metrics(self) -> dict:
        a = self._active
        misses, cycles = self._totals["misses"], self._totals["cycles"]
        timing = self._last_timing
        if a is not None and a.snap is not None:
            misses += a.snap.deadline_misses
            cycles += max(0, a.snap.cycle_acked + 1)
            timing = timing_json(a.snap)
        return {"misses_total": misses, "cycles_total": cycles, "timing": timing}

    # ---- the job thread --------------------------------------------------------------------
    def _launch(self, job_id: str, plan_id: str, plan, layer: int, state: JobState,
                why: Reason) -> None:
        a = _Active(job_id, plan_id, plan, layer, state, next_layer=layer)
        self._active = a
        self._transition(a, S.STARTING, why)
        a.thread = threading.Thread(target=self._run, args=(a,), name=f"moldclean-{job_id}",
                                    daemon=True)
        a.thread.start()

    def _run(self, a: _Active) -> None:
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
                # for the operator: layers counted from 1, times in seconds
                cyc = self.machine.cycle_s
                self._transition(a, S.RUNNING, reason(
                    "job.cleaning", layer=a.start_layer + 1,
                    approach_s=f"{seg.prefix * cyc:.1f}", total_s=f"{len(seg.targets) * cyc:.0f}"))
            result = self._monitor(a)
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
            with self._lock:
                if self._active is a:
                    self._active = None

    def _monitor(self, a: _Active):
        next_at = time.monotonic()
        while True:
            # absolute deadlines: the snapshot's own time does not stretch the period (a
            # relative wait published 9.6 instead of 10 per second); no burst after a stall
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

    def _observe(self, a: _Active, snap) -> None:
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

    def _stream_event(self, a: _Active, ev) -> None:
        if ev.kind == "state" and ev.state == "held":
            with self._lock:
                if a.state == S.HOLDING:
                    self._transition(a, S.HELD, reason("job.held"))
        elif ev.kind in ("fault", "bus"):
            detail = fault_json(ev.fault)
            self.broker.publish(a.job_id, "fault", {"message": ev.message, "node_id": ev.node_id,
                                                    "fault": detail})

    def _finish(self, a: _Active, result) -> None:
        self._observe(a, a.handle.snapshot())
        self._totals["misses"] += a.snap.deadline_misses
        self._totals["cycles"] += max(0, a.snap.cycle_acked + 1)
        self._last_timing = timing_json(a.snap)
        ended = result.reason
        if ended == "completed":
            with self._lock:
                self._transition(a, S.COMPLETING, reason("job.completing"))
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

    def _fault(self, a: _Active, message: str, fault, cause: str = CAUSE_DRIVE) -> None:
        """End the job as faulted. ``cause`` (stored in the job's stats) tells a drive or bus
        stop from a refused move, a plan that does not fit, or an internal error."""
        detail = fault_json(fault)
        if fault is None:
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

    def _end(self, a: _Active, state: JobState, why: Reason, cause: str | None = None) -> None:
        with self._lock:
            if a.run >= 0:
                self.storage.end_run(a.job_id, a.run, state.value, a.plan_cycle)
            if a.plan_cycle >= 0:
                self.storage.set_last_cycle(a.job_id, a.plan_cycle)
            stats: dict[str, Any] = {"timing": timing_json(a.snap)}
            if cause is not None:
                stats["cause"] = cause
            self._transition(a, state, why, stats=stats)
            if self._active is a:
                self._active = None

    # ---- helpers ---------------------------------------------------------------------------
    def _transition(self, a: _Active, new: JobState, why: Reason, stats: dict | None = None):
        with self._lock:
            check_transition(a.state, new)
            self.storage.set_job_state(a.job_id, new.value, why, stats)
            self.broker.publish(a.job_id, "state", {"state": new.value,
                                                    "previous": a.state.value, **said(why)})
            a.state = new

    def _transition_row(self, row: dict, new: JobState, why: Reason) -> None:
        check_transition(row["state"], new)
        self.storage.set_job_state(row["id"], new.value, why)
        self.broker.publish(row["id"], "state", {"state": new.value, "previous": row["state"],
                                                 **said(why)})

    def _row(self, job_id: str) -> dict:
        row = self.storage.get_job(job_id)
        if row is None:
            raise NotFound(f"no job {quoted_id(job_id)}", field="job_id")
        return row

    def _require_active(self, job_id: str, what: str) -> _Active:
        a = self._active
        if a is not None and a.job_id == job_id:
            if a.handle is None:
                raise InvalidTransition(f"{what} not possible yet: job is {a.state.value} "
                                        "(drives being enabled)")
            return a
        row = self._row(job_id)
        raise InvalidTransition(f"{what} not allowed: job is {row['state']}, not running")

    def _refuse_if_busy(self) -> None:
        if self._closed:
            raise NotReady("the service is shutting down")
        a = self._active
        if a is not None:
            raise Busy(f"job {a.job_id} is {a.state.value}: only one job runs at a time")

    def _plan_for_motion(self, plan_id: str):
        row = self.library.record(plan_id)
        if row["machine_hash"] != self.library.machine_hash:
            raise PlanMismatch(f"plan {plan_id} was made for machine config "
                               f"{row['machine_hash']}, this service runs "
                               f"{self.library.machine_hash}: plan it again", field="plan_id")
        return self.library.load(plan_id)

    def _check_ready(self) -> None:
        ok, why = self.hardware.readiness(for_motion=not self.auto_home)
        if not ok:
            raise NotReady(why.text)
