"""Test-only paths built directly from scipy, implementing the ``Path`` protocol.

They let the profile / jerk / verify tests run without ``app.planning.spline``: a closed
uniform cubic B-spline with the paper's auxiliary control points (improved-B-spline-like),
a periodic C2 interpolating spline, a circle, a polyline with rest points, and random smooth
open paths. Parameter ``s`` is the knot parameter (one unit per B-spline segment).
"""
from __future__ import annotations

import numpy as np
import pytest
from scipy.interpolate import BSpline, CubicSpline, PPoly


class ScipyPath:
    """Wrap a scipy piecewise polynomial q(s) (BSpline or PPoly), shape (n, dof) output."""

    def __init__(self, func, s_end, breakpoints, rest_points=()):
        self._f = func
        self.s_end = float(s_end)
        self.breakpoints = np.asarray(breakpoints, dtype=float)
        self.rest_points = np.asarray(rest_points, dtype=float)
        self._d = {0: func}

    def __call__(self, s, order=0):
        if order not in self._d:
            self._d[order] = self._f.derivative(order)
        s = np.clip(np.atleast_1d(np.asarray(s, dtype=float)), 0.0, self.s_end)
        return np.asarray(self._d[order](s))


def plum_waypoints(n=120, r0=500.0, amp=50.0, petals=6, center=(1000.0, 900.0), z=300.0):
    """Joint waypoints (n, 4) [mm, mm, mm, deg] of one plum layer r = r0 + amp cos(petals θ)."""
    th = np.arange(n) * 2 * np.pi / n
    r = r0 + amp * np.cos(petals * th)
    x = center[0] + r * np.cos(th)
    y = center[1] + r * np.sin(th)
    c = np.rad2deg(th)  # brush orientation, continuous through the layer (not binding)
    return np.column_stack([x, y, np.full(n, z), c])


def _unwrap_closed(qw):
    """Closing increment for a closed loop: the last waypoint returns to the first one, and
    the C axis continues by +360° (it never unwinds)."""
    q_close = qw[0].copy()
    q_close[3] = qw[0, 3] + 360.0 if qw.shape[1] > 3 and qw[-1, 3] > qw[0, 3] + 180 else qw[0, 3]
    return q_close


def make_improved_like(qw, h=1.0 / 6.0):
    """Closed uniform cubic B-spline through every waypoint: control points P_ia, P_i, P_ib with
    P_ia/b = P_i ∓ h (P_{i+1} − P_{i−1}) (paper eq. 3), 3n segments, s ∈ [0, 3n], one unit per
    segment, s = 3i at waypoint i. The C column is unwrapped (+360° per loop)."""
    qw = np.asarray(qw, float)
    n, dof = qw.shape
    shift = np.zeros(dof)
    if dof > 3:
        shift[3] = 360.0
    ext = np.vstack([qw[-1:] - shift, qw, qw[:2] + shift])        # waypoints -1 .. n+1
    d = h * (ext[2:] - ext[:-2])                                   # waypoints 0 .. n
    ctrl = np.stack([ext[1:-1] - d, ext[1:-1], ext[1:-1] + d], axis=1).reshape(-1, dof)
    c0, c1, c2, c3 = ctrl[0:3 * n], ctrl[1:3 * n + 1], ctrl[2:3 * n + 2], ctrl[3:3 * n + 3]
    coef = np.stack([(-c0 + 3 * c1 - 3 * c2 + c3) / 6, (3 * c0 - 6 * c1 + 3 * c2) / 6,
                     (-3 * c0 + 3 * c2) / 6, (c0 + 4 * c1 + c2) / 6])
    x = np.arange(3 * n + 1, dtype=float)
    return ScipyPath(PPoly(coef, x), 3 * n, x)


def make_c2(qw):
    """Periodic C2 interpolating cubic spline through the waypoints, s ∈ [0, n]."""
    qw = np.asarray(qw, float)
    n = len(qw)
    closed = np.vstack([qw, _unwrap_closed(qw)])
    y = closed.copy()
    if qw.shape[1] > 3:   # make C periodic by removing the linear trend
        trend = (closed[-1, 3] - closed[0, 3]) / n
        y[:, 3] -= trend * np.arange(n + 1)
    cs = CubicSpline(np.arange(n + 1, dtype=float), y, bc_type="periodic")
    c = cs.c.copy()
    if qw.shape[1] > 3:
        c[2, :, 3] += trend
        c[3, :, 3] += trend * np.arange(n)
    return ScipyPath(PPoly(c, cs.x), n, np.arange(n + 1, dtype=float))


def make_polyline(pts):
    """Straight segments between points; the motion must stop at every corner."""
    pts = np.asarray(pts, float)
    x = np.arange(len(pts), dtype=float)
    c = np.zeros((2, len(pts) - 1, pts.shape[1]))
    c[0] = np.diff(pts, axis=0)
    c[1] = pts[:-1]
    return ScipyPath(PPoly(c, x), x[-1], x, x[1:-1])


def make_random_smooth(rng, n_ctrl=8, dof=4, scale=200.0):
    """Open clamped cubic B-spline through random control points (s ∈ [0, n_ctrl − 3])."""
    c = np.cumsum(rng.normal(0.0, scale, (n_ctrl, dof)), axis=0)
    m = n_ctrl - 3
    t = np.r_[[0.0] * 3, np.arange(m + 1, dtype=float), [float(m)] * 3]
    spl = BSpline(t, c, 3)
    x = np.arange(m + 1, dtype=float)
    left = x[:-1] + 0.5                      # derivatives at segment centres → exact cubics
    coef = np.stack([spl(left, 3) / 6, spl(left, 2) / 2, spl(left, 1), spl(left)])
    shifted = PPoly(np.stack([coef[0], coef[1] - 1.5 * coef[0] * 1.0,
                              coef[2] - coef[1] + 0.75 * coef[0],
                              coef[3] - 0.5 * coef[2] + 0.25 * coef[1] - 0.125 * coef[0]]), x)
    return ScipyPath(shifted, m, x)


@pytest.fixture
def plum_improved():
    return make_improved_like(plum_waypoints())


@pytest.fixture
def plum_c2():
    return make_c2(plum_waypoints())


def make_circle(radius, n_seg=12, center=(500.0, 500.0), z=100.0):
    """Closed circle x,y (z const, c = angle in deg) as a periodic C2 spline of n_seg segments."""
    th = np.arange(n_seg) * 2 * np.pi / n_seg
    qw = np.column_stack([center[0] + radius * np.cos(th), center[1] + radius * np.sin(th),
                          np.full(n_seg, z), np.rad2deg(th)])
    return make_c2(qw)
