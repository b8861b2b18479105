"""The one job runner, used by the REST service and by ``moldclean run``.

At most one job is active. A job runs in its own thread (:mod:`app.jobs.execution`): enable the
drives, a limit-checked move to the start, then every planned cycle unchanged, with progress at
``progress_hz`` (≥ 5 Hz), a checkpoint at every acknowledged layer boundary, and the stream's end
mapped to the job state. The runner takes the commands, refuses what the job's state does not
allow, and answers with the job's status (:mod:`app.jobs.answers`).

Hold, resume and abort go to the streamer, which stops along the path under the axis limits.
An interrupted or faulted job resumes from the next unfinished layer; finished layers are never
repeated.
"""
from __future__ import annotations

import logging
import threading
import time
from typing import Any

import numpy as np

from ..hardware.motion import Hardware
from ..planning.errors import InvalidRequest
from ..planning.machine import Machine
from ..planning.plan import Plan
from ..reasons import Reason, reason, said
from ..storage.database import Storage, new_id
from .answers import LiveJob, job_status, timing_json
from .errors import Busy, InvalidTransition, NotFound, NotReady, PlanMismatch, quoted_id
from .events import EventBroker
from .execution import ActiveJob, JobExecution
from .jog import Jogger
from .library import PlanLibrary
from .states import ACTIVE, RESUMABLE, JobState, check_transition

log = logging.getLogger("moldclean.jobs")
S = JobState
HOME_TIMEOUT_S = 60.0
JOIN_TIMEOUT_S = 15.0


class JobRunner:
    def __init__(self, storage: Storage, broker: EventBroker, hardware: Hardware, machine: Machine,
                 library: PlanLibrary, *, progress_hz: float = 10.0,
                 auto_home: bool = False, jog_v: np.ndarray | None = None) -> None:
        self.storage, self.broker, self.hardware = storage, broker, hardware
        self.machine, self.library = machine, library
        self.period_s = 1.0 / max(progress_hz, 5.0)
        self.auto_home = auto_home
        self._lock = threading.RLock()
        self._active: ActiveJob | None = None
        self._closed = False
        self._execution = JobExecution(storage, broker, hardware, machine, self._lock,
                                       period_s=self.period_s, auto_home=auto_home,
                                       release=self._release)
        self.jogger = Jogger(hardware, machine,
                             0.2 * machine.limits.v_max if jog_v is None else jog_v, self._lock)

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
            self.jogger.stop("service shutting down")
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
            self.storage.require_writable()  # a job the disk cannot record does not start
            with self.library.in_use:  # the plan is not deleted until the job is recorded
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
            self._execution.transition(a, S.HOLDING, reason("job.hold", who=who))
            return self.status(job_id)

    def resume(self, job_id: str, who: str) -> dict:
        with self._lock:
            self.storage.require_writable()  # motion the disk cannot record does not resume
            a = self._active
            if a is not None and a.job_id == job_id:
                check_transition(a.state, S.RUNNING, "resume")
                a.handle.resume()
                a.held_by_override = False
                if a.override == 0.0:  # the stream resumes a 0 % hold at 100 %
                    a.override = 100.0
                    self.storage.add_override(job_id, who, 100.0, None)
                self._execution.transition(a, S.RUNNING, reason("job.resumed", who=who))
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

    def override(self, job_id: str, percent: float, who: str) -> dict:
        """The feed override of the active job: the rest of the stream at ``percent`` of its
        planned rate along the same path (0: a hold; above 100 only where the axis limits
        allow). Recorded with the rate the path allows where the job stands."""
        with self._lock:
            a = self._require_active(job_id, "override")
            if a.state not in (S.RUNNING, S.HOLDING, S.HELD):
                raise InvalidTransition(f"override not allowed: job is {a.state.value}")
            a.override = float(percent)
            a.handle.set_rate(percent / 100.0)
            if percent == 0.0 and a.state == S.RUNNING:
                a.held_by_override = True
                self._execution.transition(a, S.HOLDING, reason("job.override_hold", who=who))
            elif percent > 0.0 and a.held_by_override:
                a.held_by_override = False
                self._execution.transition(a, S.RUNNING, reason(
                    "job.override_resumed", who=who, percent=f"{percent:g}"))
            handle = a.handle
        effective = self._effective_percent(handle, percent)
        self.storage.add_override(job_id, who, float(percent), effective)
        self.broker.publish(job_id, "override", {"percent": float(percent),
                                                 "effective_percent": effective, "by": who})
        out = self.status(job_id)
        out["override"]["effective_percent"] = effective  # read after the stream took it
        return out

    @staticmethod
    def _effective_percent(handle, percent: float, timeout_s: float = 1.0) -> float | None:
        """What the stream heads for once it has taken ``percent`` (None if it has not
        within ``timeout_s``: a stream that ended)."""
        deadline = time.monotonic() + timeout_s
        while True:
            snap = handle.snapshot()
            if abs(snap.rate_goal * 100.0 - percent) < 1e-6:
                return round(snap.rate_target * 100.0, 1)
            if handle.done or time.monotonic() > deadline:
                return None
            time.sleep(0.005)

    def abort(self, job_id: str, who: str, why: str = "abort") -> dict:
        with self._lock:
            a = self._active
            if a is not None and a.job_id == job_id:
                check_transition(a.state, S.ABORTING, why)
                a.abort_requested = True
                a.stopped_by = {"action": why, "who": who}
                if a.handle is not None:
                    a.handle.abort()
                self._execution.transition(a, S.ABORTING, reason("job.stopping", action=why, who=who))
                return self.status(job_id)
            row = self._row(job_id)
            check_transition(row["state"], S.ABORTED, why)  # interrupted/faulted: no motion
            self._transition_row(row, S.ABORTED, reason("job.stopped_idle", action=why, who=who))
            return self.status(job_id)

    # ---- jog -------------------------------------------------------------------------------
    def jog(self, axis: str, direction: int | None, distance: float | None, who: str) -> dict:
        """Start a jog (:meth:`app.jobs.jog.Jogger.start`); refused while a job is active."""
        with self._lock:
            self._refuse_if_busy(jog_ok=True)
            return self.jogger.start(axis, direction, distance, who)

    def jog_renew(self, jog_id: str) -> dict:
        return self.jogger.renew(jog_id)

    def jog_stop(self, who: str) -> dict:
        """Halt the jog in motion and wait for its standstill (outside the runner's lock: a
        quick stop never waits for it)."""
        return {"jog": self.jogger.stop(f"stop by {who}")}

    def quick_stop(self, who: str) -> dict:
        """Abort the active job along its path; with no job, stop and disable the drives."""
        with self._lock:
            a = self._active
            if a is not None and a.state not in (S.ABORTING, S.COMPLETING):
                self.abort(a.job_id, who, "quick-stop")
                return {"stopped_job": a.job_id, "detail": "job stopping along its path"}
            if self.jogger.quick_stop():
                return {"stopped_job": None, "detail": "jog stopping along its way, then the "
                                                        "drives are disabled"}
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
        overrides = self.storage.job_overrides(job_id)
        return job_status(row, plan_row["summary"], history, checkpoints, runs, live, overrides,
                          last_event_id=self.broker.last_seq(job_id),
                          default_cycle_s=self.machine.cycle_s)

    def stream_metrics(self) -> dict:
        a = self._active
        totals = self._execution.totals
        misses, cycles = totals["misses"], totals["cycles"]
        timing = self._execution.last_timing
        if a is not None and a.snap is not None:
            misses += a.snap.deadline_misses
            cycles += max(0, a.snap.cycle_acked + 1)
            timing = timing_json(a.snap)
        return {"misses_total": misses, "cycles_total": cycles, "timing": timing}

    # ---- the job thread --------------------------------------------------------------------
    def _launch(self, job_id: str, plan_id: str, plan: Plan, layer: int, state: JobState,
                why: Reason) -> None:
        a = ActiveJob(job_id, plan_id, plan, layer, state, next_layer=layer)
        changes = self.storage.job_overrides(job_id)
        if changes and changes[-1]["percent"] > 0.0:  # a resumed job keeps its override
            a.override = float(changes[-1]["percent"])
        elif changes:  # a 0 % hold is not resumed into: the new run goes at 100 %, and says so
            self.storage.add_override(job_id, "resume", 100.0, None)
        self._active = a
        self._execution.transition(a, S.STARTING, why)
        a.thread = threading.Thread(target=self._execution.run, args=(a,),
                                    name=f"moldclean-{job_id}", daemon=True)
        a.thread.start()

    def _release(self, a: ActiveJob) -> None:
        """Forget ``a`` as the active job (its thread calls this when the job has ended)."""
        with self._lock:
            if self._active is a:
                self._active = None

    # ---- helpers ---------------------------------------------------------------------------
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

    def _require_active(self, job_id: str, what: str) -> ActiveJob:
        a = self._active
        if a is not None and a.job_id == job_id:
            if a.handle is None:
                raise InvalidTransition(f"{what} not possible yet: job is {a.state.value} "
                                        "(drives being enabled)")
            return a
        row = self._row(job_id)
        raise InvalidTransition(f"{what} not allowed: job is {row['state']}, not running")

    def _refuse_if_busy(self, jog_ok: bool = False) -> None:
        if self._closed:
            raise NotReady("the service is shutting down")
        a = self._active
        if a is not None:
            raise Busy(f"job {a.job_id} is {a.state.value}: " + (
                "no jog while a job runs" if jog_ok else "only one job runs at a time"))
        j = self.jogger.active
        if j is not None and not jog_ok:
            raise Busy(f"axis {j.axis} is being jogged ({j.id}): stop the jog first")

    def _plan_for_motion(self, plan_id: str) -> Plan:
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
