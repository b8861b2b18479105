"""Time-optimal time parameterization (TOPP) of a joint-space path on a grid: the solver that
both the plain profile (:mod:`app.planning.profile`) and the jerk-limited one
(:mod:`app.planning.jerk`) use, and the sampled :class:`Profile` both return.

TOPP on a grid aligned to ``path.breakpoints``: the state is x = ṡ² at gridpoints, the path
acceleration u = s̈ is constant on every interval, so x is linear in s there and the motion stays
exactly on the path. Constraints, all linear in (x_i, u_i), are imposed at the start, the middle
and the end of every interval (so the continuous motion between gridpoints is checked, not only
the gridpoints):

    |q'_k ṡ| ≤ v_max_k,   |q'_k s̈ + q''_k ṡ²| ≤ a_max_k   (every axis k)
    ‖q'_xyz‖ ṡ ≤ feed_mm_s                                (optional tangential cleaning feed)
    ṡ = 0 at s = 0, s_end and every ``path.rest_points``

A backward pass builds the largest controllable x per gridpoint, a greedy forward pass takes the
largest reachable one (the discrete time-optimal solution for this constraint set); two
gridpoints before a stop the backward cap keeps the speed next to the stop > 0 (finite time).
Per interval the constraints reduce to a few lines u ≤ p + r·x; dominated lines are pruned
vectorized so the two scalar loops touch only the 1–3 lines that can bind. Those lines and
passes are in :mod:`app.planning.reachability`; this module holds the solver around them (the
grid, its refinement where an acceleration limit binds, the schedule), the binding diagnostics
and the types the solver and the profile makers return.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TypedDict

import numpy as np

from .machine import AXES, AxisLimits
from .path import BoolArray, FloatArray, Path
from .reachability import LineData, ULines, constraint_lines, grid_passes, prune_lines
from .verify import Peaks

#: a constraint counts as binding in the time shares when within 0.5 % of its limit
BINDING_RTOL = 5e-3
#: the longest one profile may take (``max_duration_s`` of the profile makers) [s]
MAX_DURATION_S = 3600.0


@dataclass(frozen=True)
class Schedule:
    """Continuous time law on a grid: x = ṡ² at gridpoints, constant s̈ per interval.

    s : (n+1,) gridpoints [path units];  x : (n+1,) ṡ² [units²/s²];  u : (n,) s̈ [units/s²]
    t : (n+1,) time at each gridpoint [s]
    """

    s: FloatArray
    x: FloatArray
    u: FloatArray
    t: FloatArray

    @property
    def duration_s(self) -> float:
        return float(self.t[-1])

    def at(self, times: FloatArray) -> FloatArray:
        """s(t) for times in [0, duration] [s] → (m,) path parameter (exact piecewise quadratic)."""
        i = np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, len(self.u) - 1)
        tau = times - self.t[i]
        s = self.s[i] + np.sqrt(self.x[i]) * tau + 0.5 * self.u[i] * tau * tau
        return np.clip(s, self.s[i], self.s[i + 1])


@dataclass(frozen=True)
class GridInfo:
    """Grid diagnostics: n_intervals, intervals_per_segment, gridpoints s (n+1,), speed ṡ at them
    (n+1,), the velocity/acceleration cap x_max = ṡ²_max per gridpoint (n+1,), and the number
    of candidate constraint lines left after pruning (max per interval)."""

    n_intervals: int
    intervals_per_segment: int
    s: FloatArray
    sdot: FloatArray
    x_max: FloatArray
    lines_kept: int


class JerkInfo(TypedDict, total=False):
    """Parameters of the jerk stage (:func:`app.planning.jerk.make_jerk_profile`); empty
    without a jerk limit. Times [s]; peak_ratios "x.v" … → peak / limit; candidates (W, duration_s)."""

    acc_scale: float
    window_s: float
    base_s: float
    filtered_s: float
    peak_ratios: dict[str, float]
    candidates: list[tuple[float, float]]


@dataclass(frozen=True)
class Profile:
    """s(t) sampled at every servo cycle.

    s : (K+1,) path parameter at t_k = k·cycle_s, s[0] = 0, s[-1] = s_end exactly
    q : (K+1, dof) joint positions path(s) [mm, mm, mm, deg]
    cycle_s : servo cycle [s];  duration_s = K·cycle_s [s]
    optimal_s : duration of the continuous schedule before the stretch to whole cycles [s]
    stretch : uniform time stretch λ ≥ 1 applied to it
    binding : share of the motion time spent at each limit, keys like "x.v", "y.a", "feed",
        "x.j" (values in [0, 1]; simultaneous limits both count)
    binding_axis : the key with the largest share ("" if nothing binds)
    peaks : measured per-axis maxima of the sampled stream, dict "v", "a", "j" → (dof,) arrays
    grid : :class:`GridInfo`;  jerk : dict of jerk-stage parameters (empty without a jerk limit)
    """

    s: FloatArray
    q: FloatArray
    cycle_s: float
    duration_s: float
    optimal_s: float
    stretch: float
    binding: dict[str, float]
    binding_axis: str
    peaks: Peaks
    grid: GridInfo
    jerk: JerkInfo = field(default_factory=JerkInfo)

    @property
    def t(self) -> FloatArray:
        """(K+1,) sample times [s]."""
        return np.arange(len(self.s), dtype=float) * self.cycle_s


#: automatic grid: about this many intervals per path, at least AUTO_MIN per segment
AUTO_TARGET, AUTO_MIN, AUTO_MAX = 1440, 4, 64
REFINE_SPLIT = 4


def _segments(path: Path) -> FloatArray:
    b = np.unique(np.r_[0.0, np.asarray(path.breakpoints, float), float(path.s_end)])
    return b[(b >= 0.0) & (b <= path.s_end)]


def auto_per_segment(path: Path) -> int:
    """Intervals per segment for ≈ AUTO_TARGET intervals in all (clipped to [4, 64])."""
    m = max(len(_segments(path)) - 1, 1)
    return int(min(AUTO_MAX, max(AUTO_MIN, math.ceil(AUTO_TARGET / m))))


def make_grid(path: Path, per_segment: int) -> FloatArray:
    """Gridpoints (n+1,): ``per_segment`` equal intervals inside every breakpoint segment."""
    b = _segments(path)
    frac = np.arange(per_segment) / per_segment
    g = (b[:-1, None] + np.diff(b)[:, None] * frac[None, :]).ravel()
    grid: FloatArray = np.r_[g, b[-1]]
    return grid


def solve_schedule(path: Path, limits: AxisLimits, *, per_segment: int = 16,
                   feed_mm_s: float | None = None, feed_axes: Sequence[int] = (0, 1, 2),
                   x_cap_extra: FloatArray | None = None, acc_scale: float = 1.0,
                   u_lines: ULines | None = None,
                   refine: int = 1) -> tuple[Schedule, GridInfo, LineData]:
    """TOPP core: the discrete time-optimal :class:`Schedule` plus (GridInfo, raw line data).

    x_cap_extra : optional (3, n) extra caps on ṡ² at the start/mid/end of each interval (the
    jerk stage passes ∛-caps here); acc_scale scales a_max (≤ 1 leaves room for jerk filtering).
    u_lines : optional (p, r), each (n, m): extra bounds |s̈| ≤ p + r·ṡ² (r ≤ 0) on every
    interval (the jerk stage's transition budget); only with refine = 0 (grid unchanged).
    refine : passes that split every interval where an acceleration limit binds (and its two
    neighbours) into REFINE_SPLIT parts and re-solve: constant s̈ per interval loses O(Δs) time
    at every accelerate/brake switch, so the grid is made finer only there.
    """
    while True:
        s = make_grid(path, per_segment)
        out = _solve(path, s, limits, per_segment, feed_mm_s, feed_axes, x_cap_extra, acc_scale,
                     u_lines)
        # two adjacent zero speeds (a coarse-grid artifact on sharply curved intervals): refine
        if math.isfinite(out[0].duration_s) or per_segment >= AUTO_MAX or x_cap_extra is not None:
            break
        per_segment = min(AUTO_MAX, 2 * per_segment)
    for _ in range(refine):
        sched, _, L = out
        act = _accel_active(sched, L, limits, acc_scale)
        if not act.any() or not math.isfinite(sched.duration_s):
            break
        act = act | np.r_[act[1:], False] | np.r_[False, act[:-1]]
        s = sched.s
        frac = np.arange(REFINE_SPLIT) / REFINE_SPLIT
        sub = (s[:-1][act, None] + np.diff(s)[act, None] * frac[None, 1:]).ravel()
        s = np.union1d(s, sub)
        cap = None
        if x_cap_extra is not None:     # caps are per interval: carry them to the sub-intervals
            owner = np.clip(np.searchsorted(sched.s, s[:-1], side="right") - 1, 0,
                            len(sched.s) - 2)
            c = x_cap_extra.min(axis=0)[owner]
            cap = np.stack([c, c, c])
        out = _solve(path, s, limits, per_segment, feed_mm_s, feed_axes, cap, acc_scale)
    return out


def _accel_active(sched: Schedule, L: LineData, limits: AxisLimits, acc_scale: float) -> BoolArray:
    """(n,) intervals where some axis is within BINDING_RTOL of its acceleration budget."""
    acc = L["A"] * sched.u[None, :, None] + L["d2"] * sched.x[None, :-1, None]
    ratio = np.abs(acc) / (np.asarray(limits.a_max, float) * acc_scale)
    active: BoolArray = (ratio >= 1.0 - BINDING_RTOL).any(axis=(0, 2))
    return active


def _solve(path: Path, s: FloatArray, limits: AxisLimits, per_segment: int,
           feed_mm_s: float | None, feed_axes: Sequence[int], x_cap_extra: FloatArray | None,
           acc_scale: float,
           u_lines: ULines | None = None) -> tuple[Schedule, GridInfo, LineData]:
    L = constraint_lines(path, s, limits, feed_mm_s, feed_axes, x_cap_extra, acc_scale, u_lines)
    X = L["X"]
    z = np.zeros(len(s) - 1)
    fa, fb, mf = prune_lines(L["fa"], L["fb"], z, X[:-1], X[1:])    # x_{i+1} ≤ fa + fb·x_i
    bd, bc, mb = prune_lines(L["bd"], L["bc"], z, X[1:], X[:-1])    # x_i ≤ bd + bc·x_{i+1}
    rest = np.asarray(path.rest_points, float)
    rest_idx = np.searchsorted(s, rest) if rest.size else np.zeros(0, int)
    rest_idx = rest_idx[(rest_idx > 0) & (rest_idx < len(s) - 1)]
    ds = np.diff(s)
    x = grid_passes(X, fa, fb, bc, bd, rest_idx, ds)
    u = (x[1:] - x[:-1]) / (2.0 * ds)
    sd = np.sqrt(x)
    with np.errstate(divide="ignore"):
        dt = 2.0 * ds / (sd[:-1] + sd[1:])
    t = np.r_[0.0, np.cumsum(dt)]
    info = GridInfo(len(s) - 1, int(per_segment), s, sd, X, max(mf, mb))
    return Schedule(s, x, u, t), info, L


def binding_shares(sched: Schedule, L: LineData, limits: AxisLimits, feed_mm_s: float | None,
                   feed_axes: Sequence[int]) -> dict[str, float]:
    """Share of motion time at each limit ("x.v", "x.a", …, "feed"), from the three check points
    of every interval; a limit binds when within BINDING_RTOL of its value."""
    dt = np.diff(sched.t)
    T = float(sched.t[-1])
    ds = np.diff(sched.s)
    xp = np.stack([sched.x[:-1], sched.x[:-1] + sched.u * ds, sched.x[1:]])       # (3, n)
    spd = np.sqrt(np.maximum(xp, 0.0))[:, :, None]
    vr = np.abs(L["d1"]) * spd / np.asarray(limits.v_max, float)
    acc = L["A"] * sched.u[None, :, None] + L["d2"] * sched.x[None, :-1, None]
    ar = np.abs(acc) / np.asarray(limits.a_max, float)
    out = {}
    thr = 1.0 - BINDING_RTOL
    for k, ax in enumerate(AXES[: vr.shape[2]]):
        for name, ratio in (("v", vr), ("a", ar)):
            share = float(dt[(ratio[:, :, k] >= thr).any(axis=0)].sum() / T)
            if share > 0:
                out[f"{ax}.{name}"] = share
    if feed_mm_s is not None:
        fr = np.sqrt(np.sum(L["d1"][:, :, list(feed_axes)] ** 2, axis=2)) * spd[:, :, 0]
        share = float(dt[(fr / feed_mm_s >= thr).any(axis=0)].sum() / T)
        if share > 0:
            out["feed"] = share
    return out


def binding_axis_at_zero(L: LineData, limits: AxisLimits, s: FloatArray,
                         sched: Schedule | None = None) -> str:
    """Velocity limit behind the slowest interval of ``sched`` (else the smallest speed cap), for
    infeasibility messages: the axis with the smallest v cap at its three check points."""
    if sched is not None and len(sched.s) > 1:
        sd = np.sqrt(sched.x)
        with np.errstate(divide="ignore"):
            i = int(np.argmax(np.diff(sched.s) / (sd[:-1] + sd[1:])))
    else:
        i = int(np.argmin(L["X"][:-1]))
    with np.errstate(divide="ignore"):
        caps = (np.asarray(limits.v_max) / np.abs(L["d1"][:, i])) ** 2      # (3, dof)
    k = int(np.argmin(caps.min(axis=0)))
    return f"axis {AXES[k]} v_max {limits.v_max[k]:g} (near path parameter s = {s[i]:.6g})"
