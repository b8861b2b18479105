"""Jerk-limited s(t) that stays exactly on the path: q(t) = path(s(t)).

Per-axis jerk along a path is  q⃛ = q''' ṡ³ + 3 q'' ṡ s̈ + q' s⃛.  Stage 1 plans the TOPP base
schedule (:func:`app.planning.profile.solve_schedule`) with a reduced acceleration budget
α·a_max and the geometric speed cap  ṡ ≤ ∛(γ·j_max / |q'''|)  on every jerk-limited axis (the cap
is smoothed by a running minimum over ``cap_window`` segments, so the speed does not ripple with
the curvature). Stage 2 runs a moving-average (FIR, width W) over the path parameter s(t): the
average of a monotone s(t) is monotone, so the motion stays on the path; ṡ and s̈ become
continuous, s⃛ = Δs̈/W is bounded, and the motion starts and ends at rest with zero
acceleration. Rest points split the path into pieces that are filtered separately.

Each candidate (α, γ, W) is sampled at the servo cycle and uniformly stretched until the sampled
stream meets every v/a/j limit (``verify.stream_peaks``); the fastest candidate wins. The
result is therefore always feasible; the search only decides how fast.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from .errors import InfeasiblePlan
from .machine import AXES, AxisLimits
from .profile import (GridInfo, Profile, auto_per_segment, binding_shares, make_grid,
                      sample_schedule, solve_schedule)

DEFAULT_ACC_SCALES = (0.5, 0.8, 1.0)
DEFAULT_JERK_SCALES = (1.0,)
DEFAULT_WINDOW_FACTORS = (1.0, 1.5, 2.0, 4.0)   # W = factor · α·a_max / j_max (tightest axis)


def _antiderivative(sched, c: float):
    """Gridpoint values of S̃(t) = ∫_0^t (s(τ) − c·τ) dτ (subtracting c·τ keeps S̃ small)."""
    dt = np.diff(sched.t)
    sd = np.sqrt(sched.x[:-1])
    inc = sched.s[:-1] * dt + sd * dt ** 2 / 2 + sched.u * dt ** 3 / 6 - c * (
        sched.t[1:] ** 2 - sched.t[:-1] ** 2) / 2
    return np.r_[0.0, np.cumsum(inc)]


def _filtered(sched, W: float, rests: np.ndarray):
    """Return (at(t), duration) of the FIR-filtered schedule, pieces split at rest times."""
    T = sched.duration_s
    c = float(sched.s[-1]) / T
    S = _antiderivative(sched, c)

    def S_of(t):      # t within [0, T]
        i = np.clip(np.searchsorted(sched.t, t, side="right") - 1, 0, len(sched.u) - 1)
        tau = t - sched.t[i]
        return (S[i] + sched.s[i] * tau + np.sqrt(sched.x[i]) * tau ** 2 / 2
                + sched.u[i] * tau ** 3 / 6 - c * (t ** 2 - sched.t[i] ** 2) / 2)

    # piece boundaries in base time: 0, every rest time, T
    tr = np.interp(rests, sched.s, sched.t) if rests.size else np.zeros(0)
    bounds = np.r_[0.0, tr, T]
    starts = np.r_[0.0, np.cumsum(np.diff(bounds) + W)][:-1]   # filtered piece start times

    def at(t):
        t = np.asarray(t, float)
        p = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(bounds) - 2)
        tb = bounds[p] + (t - starts[p])          # base time of the window's right edge
        hi = np.minimum(tb, bounds[p + 1])
        lo = np.maximum(tb - W, bounds[p])
        s_lo = np.interp(bounds[p], sched.t, sched.s)
        s_hi = np.interp(bounds[p + 1], sched.t, sched.s)
        inside = (S_of(hi) - S_of(lo)) + c * (hi ** 2 - lo ** 2) / 2
        before = s_lo * np.maximum(bounds[p] - (tb - W), 0.0)
        after = s_hi * np.maximum(tb - bounds[p + 1], 0.0)
        return np.clip((inside + before + after) / W, s_lo, s_hi)

    def to_filtered(tb):    # base time → filtered time of the window's right edge
        return tb + W * np.clip(np.searchsorted(bounds, tb, side="right") - 1, 0,
                                len(bounds) - 2)

    return at, float(bounds[-1] + W * (len(bounds) - 1)), to_filtered


def _jerk_cap(path, s, limits: AxisLimits, gamma: float, window: int):
    """(3, n) extra ṡ² caps from |q''' ṡ³| ≤ γ·j_max, min-filtered over ``window`` intervals."""
    mids = 0.5 * (s[1:] + s[:-1])
    d3 = np.abs(path(mids, 3))
    j = np.asarray(limits.j_max, float)
    fin = np.isfinite(j)
    with np.errstate(divide="ignore"):
        cap = np.min((gamma * j[fin] / d3[:, fin]) ** (2.0 / 3.0), axis=1)
    if window > 1:
        cap = minimum_filter1d(cap, size=window, mode="nearest")
    prev = np.r_[cap[:1], cap[:-1]]
    nxt = np.r_[cap[1:], cap[-1:]]
    return np.stack([np.minimum(cap, prev), cap, np.minimum(cap, nxt)])


def make_jerk_profile(path, limits: AxisLimits, cycle_s: float, *, feed_mm_s=None,
                      feed_axes=(0, 1, 2), max_duration_s: float = 3600.0,
                      intervals_per_segment: int | None = None,
                      acc_scales=DEFAULT_ACC_SCALES, jerk_scales=DEFAULT_JERK_SCALES,
                      window_factors=DEFAULT_WINDOW_FACTORS, cap_window_segments: int = 12,
                      refine_iters: int = 0, refine_margin: float = 0.01) -> Profile:
    """Jerk-limited :class:`Profile` (same fields as ``make_profile``; ``jerk`` holds the chosen
    acc_scale α, jerk_scale γ, window_s W, the base TOPP duration and the candidates tried).

    acc_scales, jerk_scales, window_factors : candidate values searched (see module doc)
    cap_window_segments : running-min width of the ∛ speed cap, in path segments
    refine_iters : (experimental, off by default: it did not pay on the plum layer) local
        refinements: where the sampled filtered stream exceeds a limit by a
        factor f (time-scale units), the base speed cap over the FIR window that produced it
        is lowered to ṡ/f·(1 − refine_margin) and the base schedule re-solved
    """
    per = intervals_per_segment or auto_per_segment(path)
    fin = np.isfinite(limits.j_max)
    jtight = float(np.min(np.asarray(limits.j_max)[fin] / np.asarray(limits.a_max)[fin]))
    rests = np.asarray(path.rest_points, float)
    best, tried = None, []
    grid = make_grid(path, per)
    for alpha in acc_scales:
        for gamma in jerk_scales:
            cap0 = _jerk_cap(path, grid, limits, gamma, max(1, cap_window_segments * per))
            for wf in window_factors:
                W = max(wf * alpha / jtight, 2 * cycle_s)
                cap = cap0
                for it in range(refine_iters + 1):
                    sched, info, L = solve_schedule(path, limits, per_segment=per,
                                                    feed_mm_s=feed_mm_s, feed_axes=feed_axes,
                                                    acc_scale=alpha, x_cap_extra=cap)
                    T0 = sched.duration_s
                    if not math.isfinite(T0) or T0 > max_duration_s:
                        if it == 0:
                            raise InfeasiblePlan(
                                f"needs {T0:.6g} s > max_duration_s {max_duration_s:g}; a limit "
                                "is too low for the path to move", field="limits")
                        break
                    at, Tf, to_f = _filtered(sched, W, rests)
                    s, q, K, lam, peaks = sample_schedule(path, at, Tf, cycle_s, limits,
                                                          feed_mm_s, feed_axes)
                    tried.append((alpha, gamma, W, K * cycle_s, it))
                    if best is None or K < best[0]:
                        best = (K, s, q, lam, peaks, Tf, sched, info, L, alpha, gamma, W)
                    elif it > 0:
                        break      # refinement stopped paying off
                    if it == refine_iters:
                        break
                    factor = _local_slowdown(path, at, Tf, to_f, sched, W, cycle_s, limits)
                    if factor is None:
                        break
                    xg = np.where(factor > 1.0, sched.x / factor ** 2 * (1.0 - refine_margin),
                                  np.inf)
                    cap = np.minimum(cap, np.stack([xg[:-1], np.minimum(xg[:-1], xg[1:]),
                                                    xg[1:]]))
    K, s, q, lam, peaks, Tf, sched, info, L, alpha, gamma, W = best
    shares = binding_shares(sched, L, limits, feed_mm_s, feed_axes)
    ratios = {}
    for name, attr in (("v", "v_max"), ("a", "a_max"), ("j", "j_max")):
        lim = np.asarray(getattr(limits, attr), float)
        for k in range(len(lim)):
            if math.isfinite(lim[k]):
                ratios[f"{AXES[k]}.{name}"] = float(peaks[name][k] / lim[k])
    top = max(ratios, key=ratios.get)
    jerk = dict(acc_scale=alpha, jerk_scale=gamma, window_s=W, base_s=sched.duration_s,
                filtered_s=Tf, peak_ratios=ratios, candidates=tried)
    return Profile(s, q, float(cycle_s), K * float(cycle_s), Tf, lam, shares, top, peaks,
                   info, jerk)


def _local_slowdown(path, at, Tf, to_f, sched, W, cycle_s, limits):
    """Per base gridpoint, the time-scale factor f ≥ 1 its speed must shrink by so the filtered
    stream stays in limits (max over the filtered samples its FIR window feeds); None if the
    stream already passes."""
    K = max(1, int(math.ceil(Tf / cycle_s)))
    tk = np.arange(K + 1) * (Tf / K)
    q = path(at(tk), 0)
    f = np.ones(K + 1)
    d = q
    for order, attr in ((1, "v_max"), (2, "a_max"), (3, "j_max")):
        d = np.diff(d, axis=0)
        lim = np.asarray(getattr(limits, attr), float)
        fin = np.isfinite(lim)
        if not fin.any() or len(d) == 0:
            continue
        r = (np.abs(d[:, fin]) / (Tf / K) ** order / lim[fin]).max(axis=1) ** (1.0 / order)
        for off in range(order + 1):
            f[off:off + len(r)] = np.maximum(f[off:off + len(r)], r)
    if f.max() <= 1.0:
        return None
    m = int(math.ceil(W / (Tf / K))) + 1
    # base time tb feeds filtered samples in [tb, tb + W]: forward-looking running max
    fwd = maximum_filter1d(f, size=m, origin=-(m // 2), mode="nearest")
    idx = np.clip(np.rint(to_f(sched.t) / (Tf / K)).astype(int), 0, K)
    return fwd[idx]


__all__ = ["make_jerk_profile", "GridInfo"]
