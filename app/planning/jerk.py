"""Jerk-limited s(t) that stays exactly on the path: q(t) = path(s(t)).

Along a path the per-axis jerk is  q⃛ = q''' ṡ³ + 3 q'' ṡ s̈ + q' s⃛.  The profile is one TOPP
solve (:func:`app.planning.topp.solve_schedule`, acceleration budget α·a_max) against a
*jerk-consistent speed cap*, then a moving average (FIR, width W) over s(t)
(:func:`app.planning.sampling.filtered_schedule`), then a uniform stretch until the sampled
stream passes every v/a/j limit (:func:`app.planning.sampling.sample_schedule`).

The cap, per grid interval i (n intervals, ṡ² units):

1. *Windowed geometry.* The filtered speed at s is an average of the base speed over about
   ±ṡ·W/2 around s, so every |q'|, |q''|, |q'''| (per jerk-limited axis, max over the interval's
   start/middle/end) is replaced by its maximum over that s-window: c1, c2, c3 (n, m).
2. *Geometric cap* x ≤ (j / c3)^(2/3): the q''' ṡ³ term alone stays within j_max. Also the
   velocity cap (v / |q'|)² of the jerk-limited axes and the tangential feed cap, so that TOPP
   never has to switch hard between caps.
3. *Transition envelope.* Where the cap changes, the speed must change slowly enough that the
   other two terms fit into what the geometric term leaves: with base s̈ bounded by σ, the FIR
   gives |s⃛| ≤ κ·σ / W, so σ(x) = min_k (j_k − c3_k x^{3/2}) / (κ c1_k / W + 3 c2_k √x). A
   forward and a backward pass limit the cap's slope: x_{i+1} ≤ x_i + 2 Δs_i σ_i(x_i).
4. *Transition lines.* The same budget enters TOPP as lines |s̈| ≤ j (1 − x/x_j) / (κ c1/W +
   3 c2 √cap) (conservative, since j − c3 x^{3/2} is concave in x), so the ramps from rest and
   any TOPP switch are jerk-consistent too.

Candidates are window widths W = f·α·min(a_max / j_max) for f in ``window_factors`` (default
two); the fastest sampled result wins. The stretch makes every candidate feasible; the cap only
decides how fast. Rest points split the path into pieces filtered separately, so the motion
starts and ends (and passes every rest point) at rest with zero acceleration.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeAlias, TypedDict

import numpy as np

from .errors import InfeasiblePlan
from .machine import AXES, AxisLimits
from .path import FloatArray, IntArray, Path
from .reachability import LineData, ULines
from .sampling import filtered_schedule, sample_schedule
from .topp import (
    MAX_DURATION_S,
    GridInfo,
    JerkInfo,
    Profile,
    Schedule,
    auto_per_segment,
    binding_shares,
    make_grid,
    solve_schedule,
)
from .verify import Peaks

DEFAULT_ACC_SCALE = 0.9
DEFAULT_WINDOW_FACTORS = (1.0, 1.25)    # W = factor · α · min(a_max / j_max) over jerk axes
DEFAULT_SPREAD = 0.5                   # half-width of the geometry window, in units of ṡ·W
DEFAULT_KAPPA = 1.0                    # |Δs̈| over one window, in units of the s̈ bound σ


#: one tried window: (K, s, q, stretch, peaks, filtered duration, base schedule, grid, lines, W)
_Candidate: TypeAlias = tuple[int, FloatArray, FloatArray, float, Peaks, float, Schedule,
                              GridInfo, LineData, float]


class JerkOptions(TypedDict, total=False):
    """Keyword options of :func:`make_jerk_profile` a caller may pass through
    ``make_profile(..., jerk_options=...)``."""

    intervals_per_segment: int | None
    acc_scale: float
    window_factors: Sequence[float]
    spread: float
    kappa: float
    transition_lines: bool


def range_max(v: FloatArray, lo: IntArray, hi: IntArray) -> FloatArray:
    """Maximum of v[lo_i : hi_i + 1] along axis 0 for every query i (inclusive bounds, clipped).

    v : (n,) or (n, m);  lo, hi : (q,) int → (q,) or (q, m). Sparse table, O(n log n + q).
    """
    n = len(v)
    lo = np.clip(lo, 0, n - 1)
    hi = np.clip(hi, lo, n - 1)
    table, k = [v], 1
    while 2 * k <= n:
        prev = table[-1]
        table.append(np.maximum(prev[:-k], prev[k:]))
        k *= 2
    level = np.floor(np.log2(hi - lo + 1)).astype(int)
    out = np.empty((len(lo),) + v.shape[1:])
    for lev in np.unique(level):
        sel = level == lev
        t = table[lev]
        out[sel] = np.maximum(t[lo[sel]], t[hi[sel] - (1 << lev) + 1])
    return out


def _interval_abs(path: Path, s: FloatArray, order: int) -> FloatArray:
    """(n, dof) max |d^order q / ds^order| over the start, middle and end of every interval."""
    n = len(s) - 1
    ds = np.diff(s)
    eps = 1e-9 * ds
    pts = np.concatenate([s[:-1] + eps, s[:-1] + 0.5 * ds, s[1:] - eps])
    peak: FloatArray = np.abs(path(pts, order)).reshape(3, n, -1).max(axis=0)
    return peak


def _envelope(x: FloatArray, ds: FloatArray, c1: FloatArray, c2: FloatArray, c3: FloatArray,
              j: FloatArray, W: float, kappa: float) -> FloatArray:
    """Slope-limit the cap x (n,) [ṡ²]: x_{i±1} ≤ x_i + 2 Δs σ(x_i) (see module doc).
    c1, c2, c3 : (n, m) windowed |q'|, |q''|, |q'''| of the m jerk axes;  j : (m,) j_max."""
    a1 = (kappa * c1 / W).tolist()
    a2 = (3.0 * c2).tolist()
    a3 = c3.tolist()
    jl = j.tolist()
    xl, dl = x.tolist(), ds.tolist()

    def sigma(xv: float, i: int) -> float:
        r = math.sqrt(xv)
        best = math.inf
        for jk, p1, p2, p3 in zip(jl, a1[i], a2[i], a3[i]):
            budget = jk - p3 * xv * r
            if budget <= 0.0:
                return 0.0
            den = p1 + p2 * r
            if den > 0.0 and budget < best * den:
                best = budget / den
        return best

    n = len(xl)
    for i in range(1, n):                       # rising: limited by interval i's budget
        if xl[i] > xl[i - 1]:
            lim = xl[i - 1] + 2.0 * dl[i] * sigma(xl[i - 1], i)
            if lim < xl[i]:
                xl[i] = lim
    for i in range(n - 2, -1, -1):              # falling: reached before interval i + 1
        if xl[i] > xl[i + 1]:
            lim = xl[i + 1] + 2.0 * dl[i] * sigma(xl[i + 1], i)
            if lim < xl[i]:
                xl[i] = lim
    return np.array(xl)


def jerk_cap(path: Path, s: FloatArray, limits: AxisLimits, W: float, *,
             feed_mm_s: float | None = None, feed_axes: Sequence[int] = (0, 1, 2),
             spread: float = DEFAULT_SPREAD, kappa: float = DEFAULT_KAPPA,
             acc_scale: float | None = None) -> tuple[FloatArray, ULines]:
    """Jerk-consistent cap on ṡ² per interval of the grid ``s`` (n+1,) for a FIR of width ``W``
    [s] (module doc). Returns (cap (n,) [units²/s²], +inf where nothing caps;
    lines (p, r), each (n, m): the TOPP bounds |s̈| ≤ p + r·ṡ² of step 4)."""
    j_all = np.asarray(limits.j_max, float)
    fin = np.isfinite(j_all)
    j = j_all[fin]
    d1 = _interval_abs(path, s, 1)
    d2_all = _interval_abs(path, s, 2)
    d2 = d2_all[:, fin]
    d3 = _interval_abs(path, s, 3)[:, fin]
    with np.errstate(divide="ignore"):
        x = np.min((j / d3) ** (2.0 / 3.0), axis=1)
        x = np.minimum(x, np.min((np.asarray(limits.v_max, float)[fin] / d1[:, fin]) ** 2,
                                 axis=1))
        if feed_mm_s is not None:
            x = np.minimum(x, feed_mm_s ** 2 / np.sum(d1[:, list(feed_axes)] ** 2, axis=1))
    mid = 0.5 * (s[1:] + s[:-1])
    half = spread * W * np.sqrt(np.minimum(x, 1e300))
    lo = np.searchsorted(s, mid - half, side="right") - 1
    hi = np.searchsorted(s, mid + half, side="left") - 1
    c1, c2, c3 = (range_max(d, lo, hi) for d in (d1[:, fin], d2, d3))
    with np.errstate(divide="ignore"):
        xw = np.min((j / c3) ** (2.0 / 3.0), axis=1)
        if acc_scale is not None:     # curvature cap |q''| ṡ² ≤ α·a_max (all axes)
            a = np.asarray(limits.a_max, float) * acc_scale
            xw = np.minimum(xw, np.min(a / range_max(d2_all, lo, hi), axis=1))
    cap = _envelope(np.minimum(x, xw), np.diff(s), c1, c2, c3, j, W, kappa)
    # transition budget as lines in (ṡ², s̈): j − c3 x^{3/2} ≥ j (1 − x / x_j) (concave), and
    # √x ≤ √cap, so |s̈| ≤ j (1 − x / x_j) / (κ c1 / W + 3 c2 √cap) is conservative
    with np.errstate(divide="ignore", invalid="ignore"):
        den = kappa * c1 / W + 3.0 * c2 * np.sqrt(np.minimum(cap, 1e300))[:, None]
        p = np.where(den > 0, j / den, np.inf)
        xj = (j / c3) ** (2.0 / 3.0)
        r = np.where(np.isfinite(p) & np.isfinite(xj), -p / xj, 0.0)
    p = np.where(np.isfinite(p), p, 1e300)
    return cap, (p, r)


def make_jerk_profile(path: Path, limits: AxisLimits, cycle_s: float, *,
                      feed_mm_s: float | None = None, feed_axes: Sequence[int] = (0, 1, 2),
                      max_duration_s: float = MAX_DURATION_S,
                      intervals_per_segment: int | None = None,
                      acc_scale: float = DEFAULT_ACC_SCALE,
                      window_factors: Sequence[float] = DEFAULT_WINDOW_FACTORS,
                      spread: float = DEFAULT_SPREAD, kappa: float = DEFAULT_KAPPA,
                      transition_lines: bool = True) -> Profile:
    """Jerk-limited :class:`Profile` (same fields as ``make_profile``).

    acc_scale : α, the TOPP acceleration budget α·a_max (the FIR averages accelerations, so it
        keeps a little room);  window_factors : candidate W = f·α·min(a_max/j_max) [s]
    spread, kappa : cap window half-width (× ṡ·W) and transition factor (module doc)
    ``Profile.jerk`` holds acc_scale, window_s W, base_s (TOPP duration), filtered_s, the
    peak/limit ratios of the sampled stream and the candidates (W, duration_s) tried.
    Raises InfeasiblePlan if the base schedule would exceed ``max_duration_s``.
    """
    per = intervals_per_segment or auto_per_segment(path)
    fin = np.isfinite(np.asarray(limits.j_max, float))
    tau = float(np.min(np.asarray(limits.a_max, float)[fin] / np.asarray(limits.j_max)[fin]))
    rests = np.asarray(path.rest_points, float)
    grid = make_grid(path, per)
    best: _Candidate | None = None
    tried: list[tuple[float, float]] = []
    for wf in window_factors:
        W = max(wf * acc_scale * tau, 2.0 * cycle_s)
        cap, lines = jerk_cap(path, grid, limits, W, feed_mm_s=feed_mm_s, feed_axes=feed_axes,
                       spread=spread, kappa=kappa, acc_scale=acc_scale)
        sched, info, L = solve_schedule(path, limits, per_segment=per, feed_mm_s=feed_mm_s,
                                        feed_axes=feed_axes, acc_scale=acc_scale,
                                        x_cap_extra=np.stack([cap, cap, cap]),
                                        u_lines=lines if transition_lines else None, refine=0)
        T0 = sched.duration_s
        if not math.isfinite(T0) or T0 > max_duration_s:
            raise InfeasiblePlan(f"needs {T0:.6g} s > max_duration_s {max_duration_s:g}; a "
                                 "limit is too low for the path to move", field="limits")
        at, Tf, _ = filtered_schedule(sched, W, rests)
        s, q, K, lam, peaks = sample_schedule(path, at, Tf, cycle_s, limits, feed_mm_s,
                                              feed_axes)
        tried.append((W, K * cycle_s))
        if best is None or K < best[0]:
            best = (K, s, q, lam, peaks, Tf, sched, info, L, W)
    assert best is not None, "window_factors is empty"
    K, s, q, lam, peaks, Tf, sched, info, L, W = best
    shares = binding_shares(sched, L, limits, feed_mm_s, feed_axes)
    ratios: dict[str, float] = {}
    for name, attr in (("v", "v_max"), ("a", "a_max"), ("j", "j_max")):
        lim = np.asarray(getattr(limits, attr), float)
        for k in range(len(lim)):
            if math.isfinite(lim[k]):
                ratios[f"{AXES[k]}.{name}"] = float(peaks[name][k] / lim[k])
    top = max(ratios, key=ratios.__getitem__)
    jerk = JerkInfo(acc_scale=acc_scale, window_s=W, base_s=sched.duration_s, filtered_s=Tf,
                     peak_ratios=ratios, candidates=tried)
    return Profile(s, q, float(cycle_s), K * float(cycle_s), Tf, lam, shares, top, peaks,
                   info, jerk)


__all__ = ["make_jerk_profile", "jerk_cap", "range_max"]
