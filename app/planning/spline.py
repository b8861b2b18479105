"""Interpolation methods for one closed layer loop, all behind the ``Path`` protocol.

Input: waypoints ``q_waypoints`` shape (N, dof) (q_0 … q_{N−1}, in traversal order) and the
``drift`` shape (dof,) the loop adds per turn, so that the waypoint sequence continues as
``q_{i+kN} = q_i + k·drift`` (for a layer: (0, 0, 0, ±360) — C winds once, x, y, z return).
Every path satisfies ``q(s + s_end) = q(s) + drift``, so ``q(s_end) = q(0) + drift``.

Methods (``s`` = path parameter, one unit per polynomial segment):

* ``improved_bspline`` (paper eq. 2 + 3): control sequence … P_ia, P_i, P_ib, P_{i+1,a} …
  with ``P_ia = P_i − h(P_{i+1} − P_{i−1})``, ``P_ib = P_i + h(P_{i+1} − P_{i−1})``, h = 1/6;
  a uniform cubic B-spline on 3N control points, 3N segments, q(3i) = P_i, q''(3i) = 0. C2.
* ``bspline`` (paper's "traditional"): the waypoints are the control points; N segments;
  q(i) = (P_{i−1} + 4P_i + P_{i+1})/6 ≠ P_i (does not pass through the waypoints). C2.
* ``linear``: closed polyline, N segments, q(i) = P_i; q' jumps at every waypoint, so
  ``rest_points`` = 1 … N−1.
* ``c2_spline``: the periodic interpolating cubic spline, uniform parameter, q(i) = P_i. C2.
  Drift: a periodic spline through ``P_i − drift·i/N`` plus the line ``drift·s/N``.

Uniform cubic B-splines reproduce linear functions, which is why unrolling the control points
with ``P_{j+kM} = P_j + k·drift`` gives the exact drift.

Bounded channels (``bounds``, the C axis of a layer): a joint whose waypoint values already span
its whole range (C turns exactly one loop of the wall normal, on a ±180° joint) must not leave
that range between waypoints. ``make_path(..., bounds={axis: (lo, hi)})`` keeps the method's own
curve for that axis when its exact extremes (every cubic piece: ends and roots of q') lie within
[lo, hi] (to ``BOUND_TOL``); otherwise the channel becomes the improved B-spline construction
with its handles clipped to the bounds (``bounded_handles``): ``P_ia = P_i − m_i``,
``P_ib = P_i + m_i`` with the paper's ``m_i = h(P_{i+1} − P_{i−1})`` clipped to
``|m_i| ≤ min(P_i − lo, hi − P_i)``. Every control point is then inside [lo, hi], so by the
convex-hull property of B-splines the curve is too; it still passes through every P_i with
q'' = 0 there and is C2 (every uniform cubic B-spline is). Where the data stay away from the
bounds the handles are the paper's. The channel has three segments per waypoint interval, i.e.
breakpoints every 1/3 for the N-segment methods. ``linear`` channels never leave the hull of the
data.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, TypeAlias, get_args

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import BSpline, CubicSpline, PPoly

from .errors import InvalidRequest
from .path import FloatArray, IntArray

#: a scipy piecewise polynomial (BSpline, PPoly): scipy ships no type information, so its
#: curves are untyped here; each is called as curve(s) and differentiated by .derivative(k)
ScipyCurve: TypeAlias = Any

H_AUX = 1.0 / 6.0
#: the interpolation methods (module doc): the type of a method's name, and its values in order
InterpolationMethod: TypeAlias = Literal["improved_bspline", "bspline", "linear", "c2_spline"]
METHODS: tuple[InterpolationMethod, ...] = get_args(InterpolationMethod)


class _Channels:
    """q(s) of ``base`` (a scipy curve, (n, dof)) with the columns in ``over`` replaced by 1-D
    curves of their own; ``derivative(k)`` differentiates every piece (scipy curve protocol)."""

    def __init__(self, base: ScipyCurve, over: dict[int, ScipyCurve]) -> None:
        self.base, self.over = base, over

    def __call__(self, s: ArrayLike) -> FloatArray:
        out = np.array(self.base(s), dtype=float).reshape(np.size(s), -1)
        for k, curve in self.over.items():
            out[:, k] = np.asarray(curve(s)).reshape(-1)
        return out

    def derivative(self, order: int) -> _Channels:
        return _Channels(self.base.derivative(order),
                         {k: c.derivative(order) for k, c in self.over.items()})


@dataclass(frozen=True)
class SplinePath:
    """A ``Path`` backed by a scipy piecewise polynomial (``BSpline`` or ``PPoly``).

    method : name; s_end : float; breakpoints : shape (m,); rest_points : shape (r,);
    waypoint_s : shape (N,), parameter of each waypoint (for ``bspline`` the parameter of the
    curve point closest in index, which the curve does not pass through); drift : shape (dof,).
    """

    method: str
    s_end: float
    breakpoints: FloatArray
    rest_points: FloatArray
    waypoint_s: FloatArray
    drift: FloatArray
    _curve: ScipyCurve | _Channels = field(repr=False)
    _derivs: dict[int, ScipyCurve | _Channels] = field(default_factory=dict, repr=False)

    @property
    def dof(self) -> int:
        return int(self.drift.size)

    def _deriv(self, order: int) -> ScipyCurve | _Channels:
        if order not in self._derivs:
            self._derivs[order] = self._curve if order == 0 else self._curve.derivative(order)
        return self._derivs[order]

    def __call__(self, s: ArrayLike, order: int = 0) -> FloatArray:
        """d^order q / ds^order at s, shape (n,) -> (n, dof). s in [0, s_end]; outside it the
        loop continues periodically, q(s + s_end) = q(s) + drift."""
        s = np.atleast_1d(np.asarray(s, dtype=float)).ravel()
        if order > 3:
            return np.zeros((s.size, self.dof))
        out_range = (s < 0.0) | (s > self.s_end)
        turns = None
        if np.any(out_range):
            turns = np.where(out_range, np.floor(s / self.s_end), 0.0)
            s = s - turns * self.s_end
        out = np.asarray(self._deriv(order)(s)).reshape(s.size, self.dof)
        if turns is not None and order == 0:
            out = out + turns[:, None] * self.drift
        return out


def _unrolled(q: FloatArray, drift: FloatArray, idx: IntArray) -> FloatArray:
    """q_{idx} for any integer idx using q_{i+kN} = q_i + k·drift; shape (len(idx), dof)."""
    n = q.shape[0]
    k, i = np.divmod(idx, n)
    return q[i] + k[:, None] * drift


def _uniform_bspline(ctrl_fn: Callable[[IntArray], FloatArray], m: int, dof: int) -> ScipyCurve:
    """Uniform cubic B-spline on [0, m] whose segment j ∈ [j, j+1] uses control points
    c_j … c_{j+3} (ctrl_fn(indices) -> (len, dof)); knots t_k = k − 3."""
    idx = np.arange(m + 3)
    knots = np.arange(m + 7, dtype=float) - 3.0
    return BSpline(knots, ctrl_fn(idx), 3, extrapolate=True)


def improved_control_points(q: FloatArray, drift: FloatArray, idx: IntArray) -> FloatArray:
    """Control point c_j of the improved B-spline for integer j: c_{3i} = P_ia,
    c_{3i+1} = P_i, c_{3i+2} = P_ib (eq. 3, h = 1/6), unrolled with the drift."""
    i, r = np.divmod(idx, 3)
    p = _unrolled(q, drift, i)
    chord = _unrolled(q, drift, i + 1) - _unrolled(q, drift, i - 1)
    c: FloatArray = p + ((r - 1) * H_AUX)[:, None] * chord
    return c


#: a channel whose extremes are this close outside its bounds counts as inside (float noise)
BOUND_TOL = 1e-9


def bounded_handles(p: FloatArray, drift: float, lo: float, hi: float) -> FloatArray:
    """Handle lengths m_i (N,) of a bounded channel (module doc) for waypoint values p (N,)
    in [lo, hi] continuing as p_{i+N} = p_i + drift (P_N = P_0 + drift shares m_0)."""
    ext = np.r_[p[-1] - drift, p, p[0] + drift]
    m = H_AUX * (ext[2:] - ext[:-2])
    room = np.maximum(np.minimum(p - lo, hi - p), 0.0)
    end = p[0] + drift
    room[0] = min(room[0], max(min(end - lo, hi - end), 0.0))
    handles: FloatArray = np.clip(m, -room, room)
    return handles


def bounded_channel(p: ArrayLike, drift: float, step: float, lo: float, hi: float) -> ScipyCurve:
    """1-D C2 curve through p_i at s = i·step (N,) (p_{i+N} = p_i + drift) that never leaves
    [lo, hi] on [0, N·step]: the improved B-spline with ``bounded_handles``, three uniform
    segments (knot spacing step/3) per waypoint interval."""
    p = np.asarray(p, float).ravel()
    n = p.size
    m = bounded_handles(p, float(drift), float(lo), float(hi))
    idx = np.arange(3 * n + 3)
    i, r = np.divmod(idx, 3)
    k, w = np.divmod(i, n)
    ctrl = p[w] + k * drift + (r - 1) * m[w]
    knots = (np.arange(3 * n + 7, dtype=float) - 3.0) * (step / 3.0)
    return BSpline(knots, ctrl, 3, extrapolate=True)


def channel_extremes(path: SplinePath, axis: int) -> tuple[float, float]:
    """Exact (min, max) of one channel of ``path`` over [0, s_end] (piecewise cubic: the ends of
    every piece and the roots of q' inside it)."""
    curve = path._curve
    if isinstance(curve, _Channels) and axis in curve.over:
        curve = curve.over[axis]
    elif isinstance(curve, _Channels):
        curve = curve.base
    if isinstance(curve, BSpline):
        c = np.asarray(curve.c)
        pp = PPoly.from_spline(BSpline(curve.t, c if c.ndim == 1 else c[:, axis], curve.k))
        coef, x = pp.c, pp.x
    else:
        coef, x = curve.c[..., axis], curve.x
    coef = np.vstack([np.zeros((4 - coef.shape[0], coef.shape[1])), coef])   # (4, m): t³..1
    keep = (x[1:] > 0.0) & (x[:-1] < path.s_end)
    a, b, c, d = coef[:, keep]
    x0 = np.maximum(x[:-1][keep], 0.0) - x[:-1][keep]
    x1 = np.minimum(x[1:][keep], path.s_end) - x[:-1][keep]
    cand = [x0, x1]
    disc = (2 * b) ** 2 - 12 * a * c                    # roots of 3a t² + 2b t + c
    with np.errstate(divide="ignore", invalid="ignore"):
        sq = np.sqrt(np.where(disc >= 0, disc, np.nan))
        for t in ((-2 * b + sq) / (6 * a), (-2 * b - sq) / (6 * a), -c / (2 * b)):
            cand.append(np.where(np.isfinite(t) & (t > x0) & (t < x1), t, x0))
    t = np.stack(cand)
    v = ((a * t + b) * t + c) * t + d
    return float(v.min()), float(v.max())


def _bounded(path: SplinePath, q: FloatArray, d: FloatArray,
             bounds: dict[int, tuple[float, float]]) -> SplinePath:
    """``path`` with each channel of ``bounds`` ({axis: (lo, hi)}) kept if it stays inside its
    bounds, else rebuilt as a bounded channel (module doc)."""
    if path.method == "linear":
        return path
    step = path.s_end / q.shape[0]                  # path parameter per waypoint interval
    over = {}
    for axis, (lo, hi) in bounds.items():
        a, b = channel_extremes(path, int(axis))
        if a < lo - BOUND_TOL or b > hi + BOUND_TOL:
            over[int(axis)] = bounded_channel(q[:, axis], d[axis], step, lo, hi)
    if not over:
        return path
    brk = np.union1d(path.breakpoints, np.arange(3 * q.shape[0] + 1) * (step / 3.0))
    return SplinePath(path.method, path.s_end, brk, path.rest_points, path.waypoint_s, path.drift,
                      _Channels(path._curve, over))


def with_channel(path: SplinePath, axis: int, curve: ScipyCurve,
                 breakpoints: ArrayLike) -> SplinePath:
    """``path`` with channel ``axis`` replaced by the 1-D ``curve`` (a scipy curve on
    [0, s_end] with the same ends as the channel it replaces, so the drift still holds) whose
    pieces meet at ``breakpoints``."""
    curve0 = path._curve
    over = dict(curve0.over) if isinstance(curve0, _Channels) else {}
    base = curve0.base if isinstance(curve0, _Channels) else curve0
    over[int(axis)] = curve
    brk = np.union1d(path.breakpoints, np.asarray(breakpoints, float))
    return SplinePath(path.method, path.s_end, brk, path.rest_points, path.waypoint_s,
                      path.drift, _Channels(base, over))


def _check(q_waypoints: ArrayLike, drift: ArrayLike | None) -> tuple[FloatArray, FloatArray]:
    q = np.asarray(q_waypoints, dtype=float)
    if q.ndim == 1:
        q = q[:, None]
    d = np.zeros(q.shape[1]) if drift is None else np.asarray(drift, dtype=float).reshape(q.shape[1])
    return q, d


def make_improved_bspline(q_waypoints: ArrayLike, drift: ArrayLike | None = None) -> SplinePath:
    """The paper's improved B-spline, built from eq. 2 + 3: 3N segments, s_end = 3N, q(3i) = q_i."""
    q, d = _check(q_waypoints, drift)
    n = q.shape[0]
    # segment 3i starts at (c_{3i} + 4c_{3i+1} + c_{3i+2})/6 = (P_ia + 4P_i + P_ib)/6 = P_i
    curve = _uniform_bspline(lambda j: improved_control_points(q, d, j), 3 * n, q.shape[1])
    return SplinePath("improved_bspline", float(3 * n), np.arange(3 * n + 1.0), np.empty(0),
                      3.0 * np.arange(n, dtype=float), d, curve)


def make_uniform_bspline(q_waypoints: ArrayLike, drift: ArrayLike | None = None) -> SplinePath:
    """Traditional closed uniform cubic B-spline, waypoints as control points; s_end = N and
    q(i) = (q_{i−1} + 4q_i + q_{i+1})/6."""
    q, d = _check(q_waypoints, drift)
    n = q.shape[0]
    curve = _uniform_bspline(lambda j: _unrolled(q, d, j - 1), n, q.shape[1])
    return SplinePath("bspline", float(n), np.arange(n + 1.0), np.empty(0),
                      np.arange(n, dtype=float), d, curve)


def make_linear_path(q_waypoints: ArrayLike, drift: ArrayLike | None = None) -> SplinePath:
    """Closed polyline through the waypoints; s_end = N, rest at every interior waypoint."""
    q, d = _check(q_waypoints, drift)
    n = q.shape[0]
    pts = _unrolled(q, d, np.arange(n + 1))
    c = np.stack([np.diff(pts, axis=0), pts[:-1]])        # (2, n, dof)
    curve = PPoly(c, np.arange(n + 1.0), extrapolate=True)
    return SplinePath("linear", float(n), np.arange(n + 1.0), np.arange(1.0, n),
                      np.arange(n, dtype=float), d, curve)


def make_c2_spline(q_waypoints: ArrayLike, drift: ArrayLike | None = None) -> SplinePath:
    """Periodic interpolating cubic spline (uniform parameter) with exact drift; s_end = N."""
    q, d = _check(q_waypoints, drift)
    n = q.shape[0]
    s = np.arange(n + 1.0)
    resid = _unrolled(q, d, np.arange(n + 1)) - np.outer(s, d) / n
    resid[-1] = resid[0]                                   # exact periodicity
    cs = CubicSpline(s, resid, bc_type="periodic")
    c = cs.c.copy()                                        # (4, n, dof): t³, t², t, 1
    c[2] += d / n
    c[3] += np.outer(s[:-1], d) / n
    curve = PPoly(c, s, extrapolate=True)
    return SplinePath("c2_spline", float(n), s, np.empty(0), np.arange(n, dtype=float), d, curve)


_FACTORIES = {"improved_bspline": make_improved_bspline, "bspline": make_uniform_bspline,
              "linear": make_linear_path, "c2_spline": make_c2_spline}


def make_path(method: str, q_waypoints: ArrayLike, drift: ArrayLike | None = None, *,
              bounds: dict[int, tuple[float, float]] | None = None) -> SplinePath:
    """Dispatch on ``method`` (one of ``METHODS``). q_waypoints shape (N, dof), drift (dof,).
    bounds : {axis: (lo, hi)} a channel must stay within on [0, s_end] (module doc; a layer
    passes its C sweep); the waypoints of that axis must lie within them."""
    try:
        factory = _FACTORIES[method]
    except KeyError:
        raise InvalidRequest(f"unknown interpolation {method!r}; expected one of {METHODS}",
                             field="cleaning.interpolation") from None
    q = np.asarray(q_waypoints)
    if q.shape[0] < 3:
        raise InvalidRequest(f"a closed loop needs at least 3 waypoints, got {q.shape[0]}",
                             field="cleaning.waypoints_per_layer")
    path = factory(q_waypoints, drift)
    if bounds:
        q, d = _check(q_waypoints, drift)
        path = _bounded(path, q, d, bounds)
    return path


# ---------------------------------------------------------------- closed forms (eq. 4–9)

#: Uniform cubic B-spline basis matrix of eq. 2/4 (rows t³, t², t, 1), times 1/6.
BASIS = np.array([[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 0, 3, 0], [1, 4, 1, 0]], dtype=float) / 6.0


def closed_form_matrices(h: float = H_AUX) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Matrices M_k (k = 1, 2, 3) with r_{3i+k}(t) = [t³ t² t 1]·M_k·[P_{i−1}, P_i, P_{i+1}, P_{i+2}]ᵀ,
    derived from the construction (eq. 3 substituted into eq. 4–6). Includes the factor 1/6."""
    aux: dict[str, Callable[[int], FloatArray]] = {
        "a": lambda j: np.eye(4)[j] - h * (np.eye(4)[j + 1] - np.eye(4)[j - 1]),
        "p": lambda j: np.eye(4)[j],
        "b": lambda j: np.eye(4)[j] + h * (np.eye(4)[j + 1] - np.eye(4)[j - 1])}
    # waypoint P_i is column 1 of [P_{i−1}, P_i, P_{i+1}, P_{i+2}]; P_{i+1} is column 2
    seqs = ([("a", 1), ("p", 1), ("b", 1), ("a", 2)],      # eq. 4: P_ia, P_i, P_ib, P_{i+1,a}
            [("p", 1), ("b", 1), ("a", 2), ("p", 2)],      # eq. 5
            [("b", 1), ("a", 2), ("p", 2), ("b", 2)])      # eq. 6
    m1, m2, m3 = (BASIS @ np.stack([aux[k](j) for k, j in seq]) for seq in seqs)
    return m1, m2, m3
