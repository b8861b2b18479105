"""The discrete TOPP on one fixed grid (the method is described in :mod:`app.planning.topp`):
the constraint lines of every interval, their pruning, and the two passes over them that give
ṡ² at every gridpoint.

- :func:`constraint_lines`: per interval, the velocity and acceleration limits of every axis at
  its start, middle and end (and the optional feed, the jerk stage's extra caps and s̈ lines)
  as forward lines x_{i+1} ≤ fa + fb·x_i, backward lines x_i ≤ bc·x_{i+1} + bd and the cap X
  per gridpoint, with the raw path derivatives (:data:`LineData`).
- :func:`prune_lines`: drops, vectorized, the lines that can never be the binding one, so the
  scalar passes touch only the 1–3 lines that can bind.
- :func:`grid_passes`: the backward pass (largest controllable x per gridpoint) and the greedy
  forward pass (largest reachable one); two gridpoints before a stop the backward cap keeps the
  speed next to the stop > 0, so every interval takes finite time.
"""
from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TypeAlias

import numpy as np

from .machine import AxisLimits
from .path import FloatArray, IntArray, Path

#: limits are planned at (1 − MARGIN) of their value so float rounding never trips a check
MARGIN = 1e-7

#: the raw constraint data of a grid (:func:`constraint_lines`): lines, caps and path
#: derivatives by name
LineData: TypeAlias = dict[str, FloatArray]
#: extra bounds |s̈| ≤ p + r·ṡ² per interval, (p, r) each (n, m)
ULines: TypeAlias = tuple[FloatArray, FloatArray]


def constraint_lines(path: Path, s: FloatArray, limits: AxisLimits, feed: float | None,
                     feed_axes: Sequence[int], x_cap_extra: FloatArray | None, acc_scale: float,
                     u_lines: ULines | None = None) -> LineData:
    """Per-interval constraint lines. Returns dict with forward lines (α, β): x_{i+1} ≤ α + β x_i,
    backward lines (c, d): x_i ≤ c x_{i+1} + d, the caps X (n+1,) and the raw derivatives."""
    n = len(s) - 1
    ds = np.diff(s)
    eps = 1e-9 * ds
    pts = np.concatenate([s[:-1] + eps, s[:-1] + 0.5 * ds, s[1:] - eps])
    d1 = path(pts, 1).reshape(3, n, -1)
    d2 = path(pts, 2).reshape(3, n, -1)
    amax = np.asarray(limits.a_max, float) * (acc_scale * (1.0 - MARGIN))
    vmax = np.asarray(limits.v_max, float) * (1.0 - MARGIN)
    h = np.array([0.0, 1.0, 2.0])[:, None, None] * ds[None, :, None]   # Δs offset of x at point
    A = d1 + h * d2          # coefficient of u;   B = d2: coefficient of x_i
    absA = np.abs(A)
    thr = 1e-12 * np.maximum(absA.max(axis=(0, 1), keepdims=True), 1e-300)
    ok = (absA > thr) & np.isfinite(amax)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        pU = np.where(ok, amax / absA, np.inf)                    # (3, n, dof)
        r = np.where(ok, -d2 / np.where(ok, A, 1.0), 0.0)
        # axes whose u-coefficient vanishes: |q'' x| ≤ a  → x bound
        xb = np.where(~ok & (np.abs(d2) > 0), amax / np.abs(d2), np.inf).min(axis=(0, 2))
        # velocity caps x ≤ cap at the three points
        cap = np.min((vmax / np.abs(d1)) ** 2, axis=2)              # (3, n)
        if feed is not None:
            sp2 = np.sum(d1[:, :, list(feed_axes)] ** 2, axis=2)
            cap = np.minimum(cap, feed * feed / sp2)
    if x_cap_extra is not None:
        cap = np.minimum(cap, x_cap_extra)
    # upper lines u ≤ p + r x: accelerations (3·dof) + mid/end velocity caps (2)
    pu = np.concatenate([pU.transpose(1, 0, 2).reshape(n, -1),
                         (cap[1] / ds)[:, None], (cap[2] / (2 * ds))[:, None]], axis=1)
    ru = np.concatenate([r.transpose(1, 0, 2).reshape(n, -1),
                         (-1.0 / ds)[:, None], (-0.5 / ds)[:, None]], axis=1)
    pl = -pU.transpose(1, 0, 2).reshape(n, -1)       # lower lines u ≥ pl + rl x
    rl = ru[:, :-2]
    if u_lines is not None:
        pu, ru, pl, rl = _add_u_lines(pu, ru, pl, rl, u_lines, ds)
    # maximum-velocity curve: largest x with max lower ≤ min upper
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        den = rl[:, :, None] - ru[:, None, :]
        num = pu[:, None, :] - pl[:, :, None]
        mvc = np.where(den > 0, num / den, np.inf).min(axis=(1, 2))
    two = 2.0 * ds[:, None]
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        fa, fb = two * pu, 1.0 + two * ru                      # x_{i+1} ≤ fa + fb x_i
        # x_{i+1} ≥ 0 must stay reachable: fa + fb x ≥ 0 on every line
        xr = np.where(fb < 0, fa / -fb, np.inf).min(axis=1)
    X = np.empty(n + 1)
    X[:-1] = np.minimum(np.minimum(np.minimum(cap[0], xb), mvc), xr)
    X[-1] = 0.0
    X = np.where(np.isnan(X), 0.0, X)
    with np.errstate(invalid="ignore", over="ignore"):
        den_b = 1.0 + two * rl
        good = (den_b > 0) & np.isfinite(pl)
        bc = np.where(good, 1.0 / np.where(good, den_b, 1.0), 0.0)   # x_i ≤ bc x_{i+1} + bd
        bd = np.where(good, -two * pl * bc, np.inf)
    return dict(fa=fa, fb=fb, bc=bc, bd=bd, X=X, d1=d1, d2=d2, A=A, cap=cap, xb=xb, mvc=mvc)


def _add_u_lines(pu: FloatArray, ru: FloatArray, pl: FloatArray, rl: FloatArray, u_lines: ULines,
                 ds: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Append |u| ≤ p + r·x (p, r : (n, m), r ≤ 0, x the local ṡ²) imposed at the start and
    the end of every interval (x_end = x_i + 2u·Δs), as lines in (x_i, u)."""
    p, r = u_lines
    d = ds[:, None]
    ge = 1.0 - 2.0 * r * d                       # ≥ 1: upper line at the end
    gl = np.maximum(1.0 + 2.0 * r * d, 0.05)     # lower line at the end (clamped: looser)
    pu = np.concatenate([pu, p, p / ge], axis=1)
    ru = np.concatenate([ru, r, r / ge], axis=1)
    pl = np.concatenate([pl, -p, -p / gl], axis=1)
    rl = np.concatenate([rl, -r, -r / gl], axis=1)
    return pu, ru, pl, rl


def prune_lines(a: FloatArray, b: FloatArray, lo: FloatArray, hi: FloatArray,
                cap: FloatArray) -> tuple[FloatArray, FloatArray, int]:
    """Keep lines y = a + b·x (n, m) that can be the minimum on [lo, hi] (n,); pad with +inf.
    A line is dropped when over the whole domain it lies above another line's maximum or above
    ``cap`` (n,), the bound the result is clipped to anyway."""
    with np.errstate(invalid="ignore", over="ignore"):
        v0, v1 = a + b * lo[:, None], a + b * hi[:, None]
        v0 = np.where(np.isnan(v0), np.inf, v0)
        v1 = np.where(np.isnan(v1), np.inf, v1)
    best = np.minimum(np.maximum(v0, v1).min(axis=1), cap)[:, None]
    keep = np.minimum(v0, v1) <= best
    order = np.argsort(~keep, axis=1, kind="stable")
    m = max(int(keep.sum(axis=1).max()), 1)
    order = order[:, :m]
    ka = np.take_along_axis(np.where(keep, a, np.inf), order, axis=1)
    kb = np.take_along_axis(np.where(keep, b, 0.0), order, axis=1)
    return ka, kb, m


def grid_passes(X: FloatArray, fa: FloatArray, fb: FloatArray, bc: FloatArray, bd: FloatArray,
                rest_idx: IntArray, ds: FloatArray) -> FloatArray:
    """Backward controllable-set pass then greedy forward pass; returns x (n+1,); ds (n,).

    The gridpoint next to a stop (s_end, a rest point) needs x > 0, else its interval takes
    infinite time. Lines with fb < 0 (mid-interval cap x_i + x_{i+1} ≤ 2·cap_mid) lower the
    reachable x_{i+1} as x_i grows, so the largest controllable x two gridpoints before a stop
    can leave only x = 0 next to it (the finite-time set is open there): :func:`_pre_stop_cap`
    caps that gridpoint instead (a no-op wherever no fb < 0 line binds)."""
    n = len(X) - 1
    X = X.copy()
    X[0] = 0.0
    X[rest_idx] = 0.0
    Xl = X.tolist()
    BC, BD = bc.tolist(), bd.tolist()
    FA, FB = fa.tolist(), fb.tolist()
    dsl = ds.tolist()
    beta = [0.0] * (n + 1)
    y = 0.0
    for i in range(n - 1, -1, -1):
        lim = Xl[i]
        for c, d in zip(BC[i], BD[i]):
            v = c * y + d
            if v < lim:
                lim = v
        if i + 2 <= n and beta[i + 2] == 0.0 and y > 0.0 and lim > 0.0 and i > 0:
            neg = [(a, -b) for a, b in zip(FA[i], FB[i]) if b < 0.0]
            if neg and min((a - y) / nb for a, nb in neg) < lim:
                lim = min(lim, _pre_stop_cap(Xl[i], y, neg, bc[i], bd[i], dsl[i], dsl[i + 1]))
        y = lim if lim > 0.0 else 0.0
        beta[i] = y
    xs = [0.0] * (n + 1)
    x = 0.0
    for i in range(n):
        lim = beta[i + 1]
        for a, b in zip(FA[i], FB[i]):
            v = a + b * x
            if v < lim:
                lim = v
        x = lim if lim > 0.0 else 0.0
        xs[i + 1] = x
    return np.array(xs)


STOP_SEARCH, STOP_ROUNDS = 128, 3      # candidates per round, rounds of _pre_stop_cap's search


def _pre_stop_cap(x_cap: float, y_max: float, neg: list[tuple[float, float]], bc0: FloatArray,
                  bd0: FloatArray, d0: float, d1: float) -> float:
    """Cap on x_i two gridpoints before a stop (x_{i+2} = 0), given x_{i+1} ≤ y_max.

    x_i = g(y) = min(x_cap, bc0·y + bd0 (braking), (a − y)/nb for the fb < 0 lines ``neg``
    (a, nb = −fb)) is the largest x_i from which x_{i+1} = y stays reachable; the cap is g(y*)
    for the y* ∈ (0, y_max] minimising the time 2·d0/(√g + √y) + 2·d1/√y of the two intervals
    (y → 0 costs infinite time, so y* > 0 and the forward pass reaches x_{i+1} ≥ y* > 0)."""
    na, nb = np.array([a for a, _ in neg]), np.array([b for _, b in neg])
    best_g, best_t, best_y = 0.0, math.inf, y_max
    lo, hi = 0.0, y_max
    for _ in range(STOP_ROUNDS):
        yy = np.linspace(lo, hi, STOP_SEARCH + 1)
        yy = yy[yy > 0.0]
        with np.errstate(invalid="ignore", over="ignore"):
            g = np.minimum((bc0[None, :] * yy[:, None] + bd0[None, :]).min(axis=1), x_cap)
            g = np.minimum(g, ((na[None, :] - yy[:, None]) / nb[None, :]).min(axis=1))
        g = np.maximum(np.where(np.isnan(g), 0.0, g), 0.0)
        t = 2.0 * d0 / (np.sqrt(g) + np.sqrt(yy)) + 2.0 * d1 / np.sqrt(yy)
        k = int(np.argmin(t))
        if t[k] < best_t:
            best_g, best_t = float(g[k]), float(t[k])
            best_y = float(yy[k])
        step = (hi - lo) / STOP_SEARCH
        lo, hi = max(best_y - step, 0.0), min(best_y + step, y_max)
    return best_g
