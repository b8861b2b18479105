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

Shape-preserving channels (``shape_preserving`` axes, the C axis of a layer): a joint whose
waypoint values already span its whole range (C turns exactly one loop of the wall normal, on a
±180° joint) must not overshoot them between waypoints. For the three smooth methods such a
channel is the improved B-spline's construction with *limited* handles (``limited_handles``):
``P_ia = P_i − m_i``, ``P_ib = P_i + m_i`` with the paper's ``m_i = h(P_{i+1} − P_{i−1})``
clipped to ``[0, ½|Δ_{i−1}|]`` and ``[0, ½|Δ_i|]`` in the direction of the data, and ``m_i = 0``
where the data turn or stay flat (Δ_{i−1}·Δ_i ≤ 0). The curve still passes through every P_i
with q'' = 0 there and is C2 (any uniform cubic B-spline is), and on every waypoint interval
the six control points P_ia, P_i, P_ib, P_{i+1,a}, P_{i+1}, P_{i+1,b} are monotone, so (the
derivative of a B-spline is the B-spline of the control-point differences) the curve is
monotone there and stays within [P_i, P_{i+1}]: no overshoot, anywhere, by construction. Where
the data are smooth (neighbouring steps within a factor 2) the handles are the paper's. The
channel has three segments per waypoint interval, i.e. breakpoints every 1/3 for the N-segment
methods. ``linear`` channels are polylines and already shape-preserving.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import BSpline, CubicSpline, PPoly

from .errors import InvalidRequest

H_AUX = 1.0 / 6.0
METHODS = ("improved_bspline", "bspline", "linear", "c2_spline")


class _Channels:
    """q(s) of ``base`` (a scipy curve, (n, dof)) with the columns in ``over`` replaced by 1-D
    curves of their own; ``derivative(k)`` differentiates every piece (scipy curve protocol)."""

    def __init__(self, base, over: dict):
        self.base, self.over = base, over

    def __call__(self, s):
        out = np.array(self.base(s), dtype=float).reshape(np.size(s), -1)
        for k, curve in self.over.items():
            out[:, k] = np.asarray(curve(s)).reshape(-1)
        return out

    def derivative(self, order: int) -> "_Channels":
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
    breakpoints: np.ndarray
    rest_points: np.ndarray
    waypoint_s: np.ndarray
    drift: np.ndarray
    _curve: object = field(repr=False)
    _derivs: dict = field(default_factory=dict, repr=False)

    @property
    def dof(self) -> int:
        return int(self.drift.size)

    def _deriv(self, order: int):
        if order not in self._derivs:
            self._derivs[order] = self._curve if order == 0 else self._curve.derivative(order)
        return self._derivs[order]

    def __call__(self, s: ArrayLike, order: int = 0) -> np.ndarray:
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


def _unrolled(q: np.ndarray, drift: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """q_{idx} for any integer idx using q_{i+kN} = q_i + k·drift; shape (len(idx), dof)."""
    n = q.shape[0]
    k, i = np.divmod(idx, n)
    return q[i] + k[:, None] * drift


def _uniform_bspline(ctrl_fn, m: int, dof: int) -> BSpline:
    """Uniform cubic B-spline on [0, m] whose segment j ∈ [j, j+1] uses control points
    c_j … c_{j+3} (ctrl_fn(indices) -> (len, dof)); knots t_k = k − 3."""
    idx = np.arange(m + 3)
    knots = np.arange(m + 7, dtype=float) - 3.0
    return BSpline(knots, ctrl_fn(idx), 3, extrapolate=True)


def improved_control_points(q: np.ndarray, drift: np.ndarray, idx: np.ndarray) -> np.ndarray:
    """Control point c_j of the improved B-spline for integer j: c_{3i} = P_ia,
    c_{3i+1} = P_i, c_{3i+2} = P_ib (eq. 3, h = 1/6), unrolled with the drift."""
    i, r = np.divmod(idx, 3)
    p = _unrolled(q, drift, i)
    chord = _unrolled(q, drift, i + 1) - _unrolled(q, drift, i - 1)
    return p + ((r - 1) * H_AUX)[:, None] * chord


def limited_handles(p: np.ndarray, drift: float) -> np.ndarray:
    """Handle lengths m_i (N,) of a shape-preserving channel (module doc) for waypoint values
    p (N,) continuing as p_{i+N} = p_i + drift."""
    ext = np.r_[p[-1] - drift, p, p[0] + drift]
    back, fwd = np.diff(ext)[:-1], np.diff(ext)[1:]           # Δ_{i−1}, Δ_i
    m = H_AUX * (back + fwd)
    lim = 0.5 * np.minimum(np.abs(back), np.abs(fwd))
    m = np.sign(m) * np.minimum(np.abs(m), lim)
    return np.where(back * fwd > 0, m, 0.0)


def shape_preserving_channel(p: ArrayLike, drift: float, step: float) -> BSpline:
    """1-D C2 curve through p_i at s = i·step (N,) (p_{i+N} = p_i + drift) that never leaves
    [p_i, p_{i+1}] between two waypoints: the improved B-spline with ``limited_handles``, three
    uniform segments (knot spacing step/3) per waypoint interval."""
    p = np.asarray(p, float).ravel()
    n = p.size
    m = limited_handles(p, float(drift))
    idx = np.arange(3 * n + 3)
    i, r = np.divmod(idx, 3)
    k, w = np.divmod(i, n)
    ctrl = p[w] + k * drift + (r - 1) * m[w]
    knots = (np.arange(3 * n + 7, dtype=float) - 3.0) * (step / 3.0)
    return BSpline(knots, ctrl, 3, extrapolate=True)


def _with_channels(path: SplinePath, q: np.ndarray, d: np.ndarray, axes) -> SplinePath:
    """``path`` with the columns ``axes`` rebuilt as shape-preserving channels (module doc)."""
    axes = tuple(int(a) for a in axes)
    if not axes or path.method == "linear":
        return path
    step = path.s_end / q.shape[0]                  # path parameter per waypoint interval
    over = {a: shape_preserving_channel(q[:, a], d[a], step) for a in axes}
    brk = np.union1d(path.breakpoints, np.arange(3 * q.shape[0] + 1) * (step / 3.0))
    return SplinePath(path.method, path.s_end, brk, path.rest_points, path.waypoint_s, path.drift,
                      _Channels(path._curve, over))


def _check(q_waypoints: ArrayLike, drift: ArrayLike | None) -> tuple[np.ndarray, np.ndarray]:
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
                      3.0 * np.arange(n), d, curve)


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
              shape_preserving=()) -> SplinePath:
    """Dispatch on ``method`` (one of ``METHODS``). q_waypoints shape (N, dof), drift (dof,).
    shape_preserving : axis indices whose channel must not overshoot its waypoints (module doc;
    a layer passes its C axis)."""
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
    if shape_preserving:
        q, d = _check(q_waypoints, drift)
        path = _with_channels(path, q, d, shape_preserving)
    return path


# ---------------------------------------------------------------- closed forms (eq. 4–9)

#: Uniform cubic B-spline basis matrix of eq. 2/4 (rows t³, t², t, 1), times 1/6.
BASIS = np.array([[-1, 3, -3, 1], [3, -6, 3, 0], [-3, 0, 3, 0], [1, 4, 1, 0]], dtype=float) / 6.0


def closed_form_matrices(h: float = H_AUX) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Matrices M_k (k = 1, 2, 3) with r_{3i+k}(t) = [t³ t² t 1]·M_k·[P_{i−1}, P_i, P_{i+1}, P_{i+2}]ᵀ,
    derived from the construction (eq. 3 substituted into eq. 4–6). Includes the factor 1/6."""
    aux = {"a": lambda j: np.eye(4)[j] - h * (np.eye(4)[j + 1] - np.eye(4)[j - 1]),
           "p": lambda j: np.eye(4)[j],
           "b": lambda j: np.eye(4)[j] + h * (np.eye(4)[j + 1] - np.eye(4)[j - 1])}
    # waypoint P_i is column 1 of [P_{i−1}, P_i, P_{i+1}, P_{i+2}]; P_{i+1} is column 2
    seqs = ([("a", 1), ("p", 1), ("b", 1), ("a", 2)],      # eq. 4: P_ia, P_i, P_ib, P_{i+1,a}
            [("p", 1), ("b", 1), ("a", 2), ("p", 2)],      # eq. 5
            [("b", 1), ("a", 2), ("p", 2), ("b", 2)])      # eq. 6
    return tuple(BASIS @ np.stack([aux[k](j) for k, j in seq]) for seq in seqs)
