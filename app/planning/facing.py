"""How far the brush's facing is from the wall normal where the brush actually is.

The facing error of a sample ``q`` (shape (4,), [mm, mm, mm, deg]) of a layer is the angle
from the wall's outward normal at the contour point nearest the brush centre to the brush's
facing (``facing = offset + sign·C``, :mod:`app.planning.kinematics`), wrapped to (−180, 180]
degrees. It is measured on every sampled cycle of a layer, independently of how C was built:
the nearest point comes from projecting the brush centre onto the brush-centre contour
(:func:`app.planning.offset.project`), whose normal is the wall's at the same parameter.

At the default ``cleaning.max_facing_error_deg = 0`` C faces the normal exactly at every
waypoint, and between waypoints C is an interpolant of the normal while the normal itself may
turn with a kink (a rounded rectangle's side meeting its corner arc): there the error may reach
:data:`BETWEEN_WAYPOINTS_DEG`. A larger tolerance lets C stay inside its range where the normal
would leave it (:mod:`app.planning.waypoints`), and the bound checked on every cycle is then
the tolerance itself.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.interpolate import BSpline, make_interp_spline

from .kinematics import Kinematics
from .offset import OffsetContour, project
from .path import FloatArray
from .spline import SplinePath, with_channel

#: the facing error allowed between waypoints when the tolerance is 0 (exact at waypoints) [deg]
BETWEEN_WAYPOINTS_DEG = 1.0
#: the largest tolerance a request may set (``cleaning.max_facing_error_deg``) [deg]
MAX_FACING_ERROR_DEG = 45.0


def facing_bound_deg(max_facing_error_deg: float) -> float:
    """The facing error a plan may have on any cycle of a layer [deg]."""
    return max(float(max_facing_error_deg), BETWEEN_WAYPOINTS_DEG)


def normal_deg(contour: OffsetContour, u: FloatArray) -> FloatArray:
    """The outward wall normal's angle at contour parameters u, shape like u, in (−180, 180]
    [deg]."""
    n = contour.normal(u)
    return np.rad2deg(np.arctan2(n[:, 1], n[:, 0]))


def _facing_deg(contour: OffsetContour, u: FloatArray) -> FloatArray:
    """The angle the brush is to face at u (``OffsetContour.facing``), in (−180, 180] [deg]."""
    f = contour.facing(u)
    return np.rad2deg(np.arctan2(f[:, 1], f[:, 0]))


def wrap_deg(a: ArrayLike) -> FloatArray:
    """Angles wrapped to (−180, 180] [deg]."""
    out: FloatArray = 180.0 - np.mod(180.0 - np.asarray(a, float), 360.0)
    return out


def facing_errors(contour: OffsetContour, kin: Kinematics, q: FloatArray,
                  u: FloatArray | None = None) -> FloatArray:
    """Signed facing error of each sample, shape (n,) [deg] (module doc).

    q : shape (n, 4), samples of one layer's contour pass [mm, mm, mm, deg]; u : shape (n,),
    the nearest contour parameters of their brush centres if already known
    """
    p, facing = kin.fk(q)
    if u is None:
        u, _ = project(contour, p[:, :2])
    return wrap_deg(facing - normal_deg(contour, u))


@dataclass(frozen=True)
class FacingReport:
    """One layer's facing error over its sampled cycles.

    max_deg, rms_deg : worst absolute and RMS error [deg]; at_cycle : the worst sample's index
    within the layer; at_path_mm : the brush-centre path length from the layer's start to it
    [mm]; at_xy_mm : its brush-centre position, machine (x, y) [mm]
    """

    max_deg: float
    rms_deg: float
    at_cycle: int
    at_path_mm: float
    at_xy_mm: tuple[float, float]

    def to_json(self) -> dict[str, object]:
        return {"max_deg": round(self.max_deg, 4), "rms_deg": round(self.rms_deg, 4),
                "at_path_mm": round(self.at_path_mm, 2),
                "at_xy_mm": [round(v, 3) for v in self.at_xy_mm]}


def facing_report(contour: OffsetContour, kin: Kinematics, q: FloatArray,
                  u: FloatArray | None = None) -> FacingReport:
    """The :class:`FacingReport` of a layer's samples q, shape (n, 4); u : shape (n,), their
    brush centres' nearest contour parameters if already known (``offset.project``). Only
    samples where the brush touches the wall count: round a corner it cannot reach
    (``corners.TrimmedContour``) there is no wall to face."""
    if u is None:
        u, _ = project(contour, kin.fk(q)[0][:, :2])
    touching = contour.cleaned(u)
    err = np.where(touching, np.abs(facing_errors(contour, kin, q, u)), 0.0)
    k = int(np.argmax(err))
    p, _ = kin.fk(q[: k + 1])
    along = float(np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1).sum())
    rms = float(np.sqrt(np.mean(err[touching] ** 2))) if touching.any() else 0.0
    return FacingReport(float(err[k]), rms, k, along,
                        (float(p[k, 0]), float(p[k, 1])))


# ------------------------------------------------------------------ a C that follows the normal

#: C knots per waypoint interval of a layer's facing channel (at the improved B-spline's own
#: breakpoints, so its profile grid does not grow)
KNOTS_PER_INTERVAL = 3


def along_path(path: SplinePath, u_waypoints: FloatArray, s: FloatArray) -> tuple[FloatArray, float]:
    """A first guess of the contour parameter where the path is at parameters s, for
    ``offset.project``: waypoints evenly spaced in u at the path's ``waypoint_s`` make u linear
    in s, to within half a waypoint interval. Returns (u0 like s, that accuracy)."""
    n = u_waypoints.size
    du = float(u_waypoints[1] - u_waypoints[0]) if n > 1 else 0.0
    step = path.s_end / n
    return u_waypoints[0] + du * (np.asarray(s, float) / step), abs(du) / 2.0


def facing_channel(path: SplinePath, c_waypoints: FloatArray, contour: OffsetContour,
                   kin: Kinematics, sweep: tuple[float, float],
                   u_waypoints: FloatArray | None = None) -> SplinePath:
    """``path`` with a C channel that faces the wall normal where the brush centre actually is.

    C is a cubic spline through the normal's C at :data:`KNOTS_PER_INTERVAL` knots per waypoint
    interval: at each knot the path's own x, y are projected onto the contour and the normal
    there (``OffsetContour.facing``: round a corner the brush cannot reach, its smooth turn)
    is turned into C (unwrapped from the first waypoint's C, clipped to ``sweep``, the
    layer's C range). Between knots it is the normal's interpolant at a third of the waypoint
    spacing, which keeps C within :data:`BETWEEN_WAYPOINTS_DEG` where the normal turns with a
    kink. The spline's end knots are clamped, so it starts and ends exactly on the first
    waypoint's C and on that plus the layer's winding (the layer is at rest at both ends and no
    continuation across them is needed); its control points are clipped to ``sweep``, so by the
    convex-hull property C never leaves it (``_held_inside``). At an interpolating method's
    waypoints the knot is the waypoint and C is the waypoint's C — exactly, but next to where C
    rests on its range's end.

    c_waypoints : shape (N,), the waypoints' C [deg];  sweep : (lo, hi) [deg];
    u_waypoints : shape (N,), their contour parameters (evenly spaced), which seed the
    projections (``along_path``); None projects from samples of the whole contour
    """
    n = c_waypoints.size
    m = KNOTS_PER_INTERVAL * n
    step = path.s_end / n
    s: FloatArray = np.arange(m + 1, dtype=float) * (step / KNOTS_PER_INTERVAL)
    def where(s: FloatArray) -> FloatArray:
        seed = None if u_waypoints is None else along_path(path, u_waypoints, s)
        return project(contour, kin.fk(path(s))[0][:, :2], seed=seed)[0]

    u = where(s)
    at_kinks = _kink_knots(contour, s, u, step / KNOTS_PER_INTERVAL)
    if at_kinks.size:
        s = np.union1d(s, at_kinks)
        u = where(s)
    facing0 = kin.facing_offset_deg + kin.facing_sign * float(c_waypoints[0])
    to_face = _facing_deg(contour, u)
    turned = np.cumsum(np.r_[0.0, wrap_deg(np.diff(to_face))])
    start = facing0 + float(wrap_deg(to_face[:1] - facing0)[0])
    c = (start + turned - kin.facing_offset_deg) / kin.facing_sign
    c[0], c[-1] = c_waypoints[0], c_waypoints[0] + path.drift[3]
    if path.method != "bspline":                       # the path passes every waypoint
        # the knot at each waypoint (a knot is never within KINK_GAP spacings of another)
        at = np.searchsorted(s, path.waypoint_s - 1e-9 * step)
        c[at] = c_waypoints
    c = np.clip(c, *sweep)
    spline = make_interp_spline(s, c, k=3, bc_type="natural")
    spline.c[:] = _held_inside(spline, s, c, sweep)
    return with_channel(path, 3, spline, s)


#: rounds of :func:`_held_inside` (each fixes the control points that left the sweep)
HOLD_ROUNDS = 8


def _held_inside(spline: BSpline, s: FloatArray, c: FloatArray,
                 sweep: tuple[float, float]) -> FloatArray:
    """Control points of a clamped cubic spline through (s, c) that all lie inside ``sweep``
    (so, by the convex-hull property, the curve does), as close to interpolating as that
    allows. Where the natural interpolant's control points leave the sweep (C resting on its
    range's end, then turning at a kink: the interpolant dips past the end), those are set onto
    the end and the others are solved again, by least squares, to pass the knots and keep
    q'' = 0 at both ends; repeated while any leaves. The end control points are the curve's end
    values (clamped knots) and stay exactly the loop's ends."""
    lo, hi = sweep
    coef = np.array(spline.c, dtype=float)
    if coef.min() >= lo and coef.max() <= hi:
        return coef
    n = coef.size
    basis = BSpline(spline.t, np.eye(n), 3)
    rows = np.vstack([basis(s), basis.derivative(2)(s[[0, -1]])])     # knots, then q'' ends
    want = np.r_[c, 0.0, 0.0]
    fixed = np.zeros(n, dtype=bool)
    fixed[[0, -1]] = True
    for _ in range(HOLD_ROUNDS):
        out = ~fixed & ((coef < lo) | (coef > hi))
        if not out.any():
            break
        fixed |= out
        coef = np.where(fixed, np.clip(coef, lo, hi), coef)
        free = ~fixed
        rhs = want - rows[:, fixed] @ coef[fixed]
        coef[free] = np.linalg.lstsq(rows[:, free], rhs, rcond=None)[0]
    held: FloatArray = np.clip(coef, lo, hi)
    return held


#: a kink closer than this fraction of the knot spacing to a knot gets no knot of its own
KINK_GAP = 0.1


def _kink_knots(contour: OffsetContour, s: FloatArray, u: FloatArray, spacing: float) -> FloatArray:
    """Path parameters where the brush passes the wall's kinks (``Section.kinks``), from the
    knots ``s`` and their projected contour parameters ``u`` (``OffsetContour.kinks``); kinks within ``KINK_GAP`` knot
    spacings of a knot are left out (that knot already samples the kink)."""
    kinks = contour.kinks()
    if kinks.size == 0:
        return kinks
    period = contour.period
    uu = np.unwrap(u, period=period)
    order = np.argsort(uu)
    lo, hi = float(uu.min()), float(uu.max())
    found = []
    for k in kinks:
        for turn in range(int(np.floor((lo - k) / period)), int(np.ceil((hi - k) / period)) + 1):
            at = k + turn * period
            if lo < at < hi:
                found.append(float(np.interp(at, uu[order], s[order])))
    out = np.asarray(found)
    if out.size == 0:
        return out
    near = np.abs(out / spacing - np.round(out / spacing)) < KINK_GAP
    kept: FloatArray = out[~near]
    return kept
