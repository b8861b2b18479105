"""The JSON of a job as the job runner answers and publishes it.

- :func:`job_status`: a job's status, the answer of ``GET /jobs/{id}`` and of every job command
  (documented by ``app.api.responses.JobStatus``): the stored record with its history,
  checkpoints and runs, the plan's size, and while the job is active its layer, stream, timing
  and drives; then the cycle reached, the event stream's position, percent done and ETA.
- :func:`progress_event`: the data of a ``progress`` event, published while a job streams.
- :func:`timing_json`, :func:`stream_json`, :func:`stream_drives_json`: the parts of a stream
  snapshot (``drivers.cycle.stream.StreamSnapshot``) that both show.

Plain functions of stored rows, the plan and the last snapshot: the runner owns the state, these
only shape it.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from drivers.cycle.stream import StreamSnapshot

from ..planning.path import FloatArray
from ..planning.plan import Plan
from .motion import layer_at
from .states import JobState


@dataclass(frozen=True)
class LiveJob:
    """What a status shows of the active job, read from it at one moment.

    plan_cycle : last plan cycle the drives acknowledged (a lower bound; −1: none yet)
    snap : the stream's last snapshot (None before the stream started)
    drives : the hardware's drives (``Hardware.drives()``), shown while there is no snapshot
    """

    state: JobState
    plan: Plan
    plan_cycle: int
    snap: StreamSnapshot | None
    drives: list[dict[str, Any]] | None = None


def job_status(row: dict[str, Any], summary: dict[str, Any], history: list[dict[str, Any]],
               checkpoints: list[dict[str, Any]], runs: list[dict[str, Any]],
               live: LiveJob | None, overrides: list[dict[str, Any]] | None = None, *,
               last_event_id: int,
               default_cycle_s: float) -> dict[str, Any]:
    """The status of the job stored as ``row``, planned as ``summary`` (the plan's summary;
    empty when the plan is gone); ``live`` when it is the active job.

    default_cycle_s : the machine's servo cycle [s], for a summary without ``cycle_s``
    last_event_id : the job's last event sequence number (subscribe to the events from here)
    """
    total = int(summary.get("n_cycles") or 0)
    cycle_s = float(summary.get("cycle_s") or default_cycle_s)
    out = dict(row, history=history, checkpoints=checkpoints, runs=runs,
               n_layers=len(summary.get("layers") or []), n_cycles=total)
    cycle = int(row["last_cycle_acked"])
    if live is not None:
        out["state"] = live.state.value
        cycle = max(cycle, live.plan_cycle)
        out["layer"] = layer_at(live.plan, max(cycle, 0))
        out["stream"] = stream_json(live.snap)
        out["timing"] = timing_json(live.snap)
        out["drives"] = stream_drives_json(live.snap) if live.snap is not None else live.drives
    else:
        out["timing"] = row["stats"].get("timing")
    changes = overrides or []
    snap = live.snap if live is not None else None
    out["override"] = {
        "percent": changes[-1]["percent"] if changes else 100.0,
        # what the stream heads for where the job stands (the path's limits cap above 100 %)
        "effective_percent": round(snap.rate_target * 100.0, 1) if snap is not None else None,
        "changes": changes}
    out["cycle"] = cycle
    out["last_event_id"] = last_event_id
    out["percent"] = round(100.0 * (cycle + 1) / total, 2) if total else 0.0
    out["eta_s"] = (eta_s(total, cycle, cycle_s, live.snap) if live is not None else None)
    return out


def progress_event(state: JobState, plan: Plan, plan_cycle: int, snap: StreamSnapshot,
                   cycle_s: float,
                   pulses_per_unit: FloatArray | Sequence[float]) -> dict[str, Any]:
    """The data of a ``progress`` event of a job in ``state`` whose drives acknowledged
    ``plan_cycle`` of ``plan``, as its stream's ``snap`` shows it.

    cycle_s : servo cycle [s];  pulses_per_unit : shape (4,), [pulses/mm, …, pulses/deg]
    """
    total = len(plan.q)
    return {
        "state": state.value, "stream_state": snap.state, "cycle": plan_cycle,
        "n_cycles": total, "percent": round(100.0 * (plan_cycle + 1) / total, 2),
        "eta_s": eta_s(total, plan_cycle, cycle_s, snap),
        "layer": layer_at(plan, max(plan_cycle, 0)), "rate": round(snap.rate, 4),
        "override_percent": round(snap.rate_goal * 100.0, 1),
        "effective_percent": round(snap.rate_target * 100.0, 1),
        "position": positions(snap, pulses_per_unit), "timing": timing_json(snap)}


def eta_s(total: int, cycle: int, cycle_s: float, snap: StreamSnapshot | None) -> float:
    """Seconds left [s]: the planned cycles after ``cycle`` at the rate the stream heads for
    (the feed override where the path allows it; as planned while it holds or stands still)."""
    rate = snap.rate_target if snap is not None and snap.rate_target > 0.0 else 1.0
    return round(max(0, total - 1 - cycle) * cycle_s / rate, 3)


def positions(snap: StreamSnapshot,
              pulses_per_unit: FloatArray | Sequence[float]) -> list[float | None]:
    """The drives' actual positions, shape (4,), [mm, mm, mm, deg]; None for a drive whose
    position has not been seen."""
    return [None if d.actual is None else round(d.actual / float(k), 3)
            for d, k in zip(snap.drives, pulses_per_unit)]


def timing_json(snap: StreamSnapshot | None) -> dict[str, Any]:
    """The stream's wake-up lateness [µs], deadline misses and ENOBUFS retries; empty without
    a snapshot."""
    if snap is None:
        return {}
    return {"lateness_p50_us": snap.lateness_p50_us, "lateness_p99_us": snap.lateness_p99_us,
            "lateness_max_us": snap.lateness_max_us, "deadline_misses": snap.deadline_misses,
            "enobufs_retries": snap.enobufs_retries}


def stream_json(snap: StreamSnapshot | None) -> dict[str, Any] | None:
    """The stream's state, rate and cycles sent and acknowledged; None without a snapshot."""
    if snap is None:
        return None
    return {"state": snap.state, "rate": snap.rate, "cycle_sent": snap.cycle_sent,
            "cycle_acked": snap.cycle_acked, "message": snap.message}


def stream_drives_json(snap: StreamSnapshot) -> list[dict[str, Any]]:
    """Each drive as the stream last saw it (statusword, actual position and following error
    [pulses], cycles since its last TPDO)."""
    return [{"node_id": d.node_id, "statusword": d.statusword, "actual": d.actual,
             "following_error": d.following_error, "tpdo_age_cycles": d.tpdo_age_cycles}
            for d in snap.drives]
