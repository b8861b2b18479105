"""Time-optimal profile s(t) of a joint-space path under per-axis limits, sampled every cycle.

The continuous schedule comes from the TOPP solver in :mod:`app.planning.topp` (constraints,
grid and passes are described there). It is then sampled at every servo cycle t_k = k·cycle_s
after a uniform time stretch λ ≥ 1 to a whole number of cycles (λ scales v by 1/λ and a by 1/λ²,
never violating a limit), and the sampled stream is measured (``verify.stream_peaks``): if float
rounding made any ratio exceed 1, the stretch grows until it does not. With ``limits.j_max``
finite on some axis the jerk-limited variant in :mod:`app.planning.jerk` is used (it runs the
same solver against a jerk-consistent cap).
"""
from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from .errors import InfeasiblePlan, InvalidRequest
from .jerk import JerkOptions, make_jerk_profile
from .machine import AXES, AxisLimits
from .path import Path
from .sampling import sample_schedule
from .topp import (
    MAX_DURATION_S,
    GridInfo,
    Profile,
    Schedule,
    auto_per_segment,
    binding_axis_at_zero,
    binding_shares,
    solve_schedule,
)

__all__ = ["make_profile", "Profile", "Schedule", "GridInfo"]


def _validate(path: Path, limits: AxisLimits, cycle_s: float, feed_mm_s: float | None,
              per_segment: int | None) -> None:
    if not (isinstance(cycle_s, (int, float)) and math.isfinite(cycle_s) and cycle_s > 0):
        raise InvalidRequest(f"must be a positive finite number of seconds, got {cycle_s!r}",
                             field="machine.cycle_ms")
    for name in ("v_max", "a_max"):
        arr = np.asarray(getattr(limits, name), float)
        bad = np.flatnonzero(~(arr > 0))
        if bad.size:
            k = int(bad[0])
            raise InvalidRequest(f"must be > 0, got {arr[k]!r}", field=f"axes.{AXES[k]}.{name}")
    if feed_mm_s is not None and not (math.isfinite(feed_mm_s) and feed_mm_s > 0):
        raise InvalidRequest(f"must be > 0 mm/s, got {feed_mm_s!r}", field="cleaning.feed_mm_s")
    if not (math.isfinite(path.s_end) and path.s_end > 0):
        raise InvalidRequest(f"path s_end must be > 0, got {path.s_end!r}", field="path")
    if per_segment is not None and int(per_segment) < 2:
        raise InvalidRequest("intervals_per_segment must be ≥ 2", field="intervals_per_segment")


def make_profile(path: Path, limits: AxisLimits, cycle_s: float, *,
                 feed_mm_s: float | None = None, feed_axes: Sequence[int] = (0, 1, 2),
                 intervals_per_segment: int | None = None,
                 max_duration_s: float = MAX_DURATION_S,
                 jerk_options: JerkOptions | None = None) -> Profile:
    """Time-optimal profile of ``path`` (any Path protocol object) under ``limits``.

    cycle_s : servo cycle [s];  feed_mm_s : tangential speed cap on ``feed_axes`` [mm/s] or None
    intervals_per_segment : grid intervals inside each breakpoint segment (≥ 2); None picks
        ``auto_per_segment(path)`` (4 for a 120-waypoint improved B-spline, 360 segments)
    max_duration_s : a plan needing longer is infeasible (names the binding limit)
    jerk_options : passed to :func:`app.planning.jerk.make_jerk_profile` when j_max is set
    Raises InvalidRequest (malformed input) or InfeasiblePlan (valid but not executable).
    """
    _validate(path, limits, cycle_s, feed_mm_s, intervals_per_segment)
    if limits.has_jerk:
        return make_jerk_profile(path, limits, cycle_s, feed_mm_s=feed_mm_s,
                                 feed_axes=feed_axes, max_duration_s=max_duration_s,
                                 **(jerk_options or {}))
    per = intervals_per_segment or auto_per_segment(path)
    sched, info, L = solve_schedule(path, limits, per_segment=per,
                                    feed_mm_s=feed_mm_s, feed_axes=feed_axes)
    T = sched.duration_s
    if not math.isfinite(T) or T > max_duration_s:
        raise InfeasiblePlan(
            f"needs {T:.6g} s > max_duration_s {max_duration_s:g}: the path cannot move at a "
            f"useful speed; binding: {binding_axis_at_zero(L, limits, sched.s, sched)}",
            field="limits")
    s, q, K, lam, peaks = sample_schedule(path, sched.at, T, cycle_s, limits, feed_mm_s,
                                          feed_axes)
    shares = binding_shares(sched, L, limits, feed_mm_s, feed_axes)
    top = max(shares, key=shares.__getitem__) if shares else ""
    return Profile(s, q, float(cycle_s), K * float(cycle_s), T, lam, shares, top, peaks, info)
