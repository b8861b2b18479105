"""The shift report: molds cleaned per recipe per shift and per day, their cycle times, the
faults and the time jobs spent in each state; and the brush's life since its last change.

Shifts begin at the ``[production] shift_starts`` local times; a shift runs to the next one's
start (the day's last to the next day's first) and belongs to the day it begins on. A **mold
cleaned** is a job that completed, counted in the shift it completed in, under its plan's
recipe version (``None``: planned from a request). Its **cycle time** is from its first
``running`` to ``completed`` (holds and resumes included). The **time in each state** adds up
every job's state intervals cut at the shift's ends; an active state lasts until the next
change (or now), a faulted or interrupted job's wait only once it was resumed or discarded.

The **brush's life** counts the contour layers finished since the last recorded change
(``POST /brush/change``): brush hours are their planned contour time, the contact distance
their contour length — the brush is on the wall exactly then.
"""
from __future__ import annotations

import datetime as dt
from collections import defaultdict
from collections.abc import Iterable, Sequence
from typing import Any

from .states import ACTIVE, JobState

#: reports reach back at most this many days
MAX_DAYS = 62


def shift_windows(now: float, days: int, shift_starts: Sequence[str]) -> list[dict[str, Any]]:
    """The shifts from the first one of ``days`` days ago (today included) to the one ``now``
    is in: each ``{"day": "YYYY-MM-DD", "shift": n (1-based), "start", "end"}`` [s, epoch],
    local time."""
    today = dt.datetime.fromtimestamp(now).date()
    starts = [tuple(int(x) for x in s.split(":")) for s in shift_starts]

    def at(day: dt.date, k: int) -> float:
        h, m = starts[k]
        return dt.datetime.combine(day, dt.time(h, m)).timestamp()

    out: list[dict[str, Any]] = []
    for back in range(days, -1, -1):          # a day more: a night shift begun the day before
        day = today - dt.timedelta(days=back)
        for k in range(len(starts)):
            start = at(day, k)
            end = at(day, k + 1) if k + 1 < len(starts) else at(day + dt.timedelta(days=1), 0)
            if start <= now:
                out.append({"day": day.isoformat(), "shift": k + 1, "start": start, "end": end})
    first = at(today - dt.timedelta(days=days - 1), 0)
    return [w for w in out if w["start"] >= first or w["end"] > now]


def _intervals(states: Iterable[dict[str, Any]], now: float) -> list[tuple[str, str, float, float]]:
    """(job, state, from, to) for every state a job was in for a while (module doc)."""
    by_job: dict[str, list[dict[str, Any]]] = defaultdict(list)
    for row in states:
        by_job[row["job_id"]].append(row)
    out = []
    for job, rows in by_job.items():
        for i, row in enumerate(rows):
            state = JobState(row["state"])
            if i + 1 < len(rows):
                out.append((job, state.value, row["at"], rows[i + 1]["at"]))
            elif state in ACTIVE:
                out.append((job, state.value, row["at"], now))
    return out


def _key(recipe: dict[str, Any] | None) -> tuple[str, int] | None:
    return None if recipe is None else (recipe["id"], int(recipe["version"]))


def make_report(rows: dict[str, list[dict[str, Any]]], *, now: float, days: int,
                shift_starts: Sequence[str]) -> dict[str, Any]:
    """The report of ``storage.production_rows(since)`` (module doc): ``shifts`` (each window
    with ``molds``, ``recipes``, ``faults``, ``state_s``) and ``days`` (the same per day)."""
    windows = shift_windows(now, days, shift_starts)
    recipe_of = {j["id"]: j.get("recipe") for j in rows["jobs"]}
    spans = _intervals(rows["states"], now)
    first_run: dict[str, float] = {}
    completed: dict[str, float] = {}
    for job, state, a, _ in sorted(spans, key=lambda s: s[2]):
        if state == "running":
            first_run.setdefault(job, a)
    for row in rows["states"]:
        if row["state"] == "completed":
            completed[row["job_id"]] = row["at"]
    shifts = []
    for w in windows:
        a, b = w["start"], w["end"]
        state_s: dict[str, float] = defaultdict(float)
        for _, state, s0, s1 in spans:
            cut = min(s1, b) - max(s0, a)
            if cut > 0:
                state_s[state] += cut
        groups: dict[tuple[str, int] | None, list[float]] = defaultdict(list)
        names: dict[tuple[str, int] | None, dict[str, Any] | None] = {}
        for job, at in completed.items():
            if a <= at < b:
                key = _key(recipe_of.get(job))
                names[key] = recipe_of.get(job)
                groups[key].append(at - first_run.get(job, at))
        faults = sum(1 for f in rows["faults"] if a <= f["at"] < b)
        shifts.append({**w, "molds": sum(len(v) for v in groups.values()),
                       "recipes": [_group(names[k], v) for k, v in groups.items()],
                       "faults": faults, "state_s": {k: round(v, 1) for k, v in state_s.items()}})
    return {"shifts": shifts, "days": _by_day(shifts)}


def _group(recipe: dict[str, Any] | None, cycles: list[float]) -> dict[str, Any]:
    return {"recipe": recipe, "molds": len(cycles),
            "mean_cycle_s": round(sum(cycles) / len(cycles), 1),
            "worst_cycle_s": round(max(cycles), 1), "cycle_s": [round(c, 1) for c in cycles]}


def _by_day(shifts: list[dict[str, Any]]) -> list[dict[str, Any]]:
    days: dict[str, dict[str, Any]] = {}
    for s in shifts:
        d = days.setdefault(s["day"], {"day": s["day"], "molds": 0, "faults": 0,
                                       "state_s": defaultdict(float), "_cycles": {}})
        d["molds"] += s["molds"]
        d["faults"] += s["faults"]
        for k, v in s["state_s"].items():
            d["state_s"][k] += v
        for g in s["recipes"]:
            key = _key(g["recipe"])
            have = d["_cycles"].setdefault(key, (g["recipe"], []))
            have[1].extend(g["cycle_s"])
    out = []
    for d in days.values():
        groups = d.pop("_cycles")
        d["recipes"] = [_group(r, c) for r, c in groups.values()]
        d["state_s"] = {k: round(v, 1) for k, v in d["state_s"].items()}
        out.append(d)
    return out


def brush_life(layers: Iterable[dict[str, Any]], change: dict[str, Any] | None,
               replace_after_h: float) -> dict[str, Any]:
    """Hours and contact distance of the brush since ``change`` (None: since records began),
    from the finished layers (``storage.production_rows(change.at)["layers"]``)."""
    since = change["at"] if change else 0.0
    done = [lay for lay in layers if lay["at"] >= since]
    hours = sum(lay["duration_s"] for lay in done) / 3600.0
    return {"since": change["at"] if change else None,
            "diameter_mm": change["diameter_mm"] if change else None,
            "changed_by": change["by"] if change else None,
            "hours": round(hours, 3), "contact_m": round(sum(lay["path_length_mm"]
                                                             for lay in done) / 1000.0, 3),
            "layers": len(done), "replace_after_h": replace_after_h,
            "replace_due": hours >= replace_after_h}
