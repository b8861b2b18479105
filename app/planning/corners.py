"""Concave corners a brush is too large for: the reach check, and the contour that goes round them.

Where the wall wraps around the brush with a radius 1/κ no larger than the brush-centre offset o,
the offset contour folds back (:mod:`.offset`): the brush cannot touch the wall there. By default
:func:`check_reach` refuses such a plan. With ``cleaning.allow_uncleaned`` each such corner is
cut off instead (:class:`TrimmedContour`):

* the wall offset by ``R = o + f`` (``f`` the fillet, :func:`fillet_mm`) crosses itself at a
  point K beside the corner (its swallowtail); K is the centre of the circle of radius R that
  touches the wall on both sides of the corner, at ``p(u_from)`` and ``p(u_to)``;
* between those wall parameters the brush centre runs on the arc of radius f about K, from
  ``p(u_from) − o·n(u_from)`` to ``p(u_to) − o·n(u_to)``, at the angle ``φ`` turning linearly
  in u from the wall normal at ``u_from`` to the one at ``u_to``. Elsewhere it is the ordinary
  offset.

On the arc the brush touches no wall, so it has no normal to face: it turns from the one side's
normal to the other's along the quintic smooth step ``x ↦ 10x³ − 15x⁴ + 6x⁵`` of the arc's share
x (:meth:`TrimmedContour.facing`), whose first two derivatives vanish at both ends, so C meets
each side with the side's own rate and curvature of turn (the arc's linear turn would start and
stop C at once, and C's interpolant would ring by degrees across the junction). The facing error
is measured only where the brush touches the wall (``facing.facing_report``).

So the contour is G1 at the arc's ends (``q − K = f·n`` there), its radius as seen from inside
is never below f, and the brush (radius o) on the arc stays ≥ R − f = o from the wall: it touches
the wall only at the arc's ends, and the wall from ``u_from`` to ``u_to`` stays uncleaned
(:attr:`Trim.wall_mm` of wall length per section). :func:`check_clearance` then proves on a
dense sampling that no brush-centre point is nearer the wall than o (a mold too narrow for the
brush anywhere is refused whatever the corners).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from .errors import InfeasiblePlan
from .mold import Mold, Section
from .offset import OffsetContour, Trim, make_offset_contour
from .path import BoolArray, FloatArray

#: the brush centre turns round a corner it cannot reach on an arc of this share of its
#: offset, at least FILLET_MIN_MM (a smaller arc is a sharper turn for the axes) [1, mm]
FILLET_SHARE = 0.1
FILLET_MIN_MM = 1.0
#: samples per loop of the wall's curvature (where the offset folds) and per crossing search
_SAMPLES = 8192
_BRANCH = 128
#: samples per section where the reach check looks for the depth that bends most
_COARSE = 2048
#: a brush centre this much nearer the wall than its offset is a collision [mm]
CLEARANCE_TOL_MM = 1e-3
ALLOW_HINT = ("; or set cleaning.allow_uncleaned = true to plan anyway, leaving the corners the "
              "brush cannot reach uncleaned (the summary and the coverage map give their area)")


def fillet_mm(offset_mm: float) -> float:
    """Radius of the brush centre's arc round a corner it cannot reach [mm]."""
    return max(FILLET_MIN_MM, FILLET_SHARE * float(offset_mm))


@dataclass(frozen=True)
class ReachReport:
    """Smallest concave wall radius over the checked depths and what it allows.

    min_radius_mm : smallest 1/κ where κ > 0 [mm] (inf for a wall with no concave part)
    depth_mm : depth where it is smallest; largest_brush_mm : 2·(min_radius + press), an upper
    bound — the brush diameter must be strictly less.
    """

    min_radius_mm: float
    depth_mm: float
    largest_brush_mm: float


def check_reach(mold: Mold, depths_mm: ArrayLike, brush_diameter_mm: float,
                press_mm: float = 0.0, allow_uncleaned: bool = False) -> ReachReport:
    """Raise ``InfeasiblePlan(field="cleaning.brush_diameter_mm")`` if at any depth the brush
    centre offset ``o`` is ≥ the smallest concave radius of the wall (unless
    ``allow_uncleaned``), or if the brush does not fit the mold at the first or last depth
    (:func:`check_clearance`); else return the report."""
    o = brush_diameter_mm / 2.0 - press_mm
    depths = np.atleast_1d(np.asarray(depths_mm, dtype=float))
    # the depth whose section bends most, on samples; then its radius exactly
    coarse = [float(np.max(s.curvature(np.arange(_COARSE) * (s.period / _COARSE))))
              for s in (mold.section(float(d)) for d in depths)]
    worst = float(depths[int(np.argmax(coarse))])
    r_min = mold.section(worst).min_concave_radius()
    rep = ReachReport(r_min, worst, 2.0 * (r_min + press_mm))
    if o >= rep.min_radius_mm and not allow_uncleaned:
        where = f" at depth {rep.depth_mm:g} mm" if mold.taper_mm else ""
        raise InfeasiblePlan(
            f"brush cannot reach the wall: brush-centre offset {o:g} mm (diameter "
            f"{brush_diameter_mm:g} mm − 2×press {press_mm:g} mm, halved) must be less than the "
            f"smallest concave wall radius {rep.min_radius_mm:.4f} mm{where}; the brush diameter "
            f"must be strictly less than {rep.largest_brush_mm:.4f} mm{ALLOW_HINT}",
            field="cleaning.brush_diameter_mm")
    for d in {float(depths[0]), float(depths[-1])}:
        check_clearance(make_brush_contour(mold, d, o, allow_uncleaned))
    return rep


@dataclass(frozen=True)
class TrimmedContour(OffsetContour):
    """An :class:`OffsetContour` that goes round the corners in ``trims`` on arcs of radius
    ``fillet_mm`` (module doc). Same parameter u and period as the wall."""

    trims: tuple[Trim, ...] = ()
    fillet_mm: float = 0.0

    @property
    def closed_form(self) -> bool:
        return False

    @property
    def uncleaned_wall_mm(self) -> float:
        """Wall length of this section the brush does not touch [mm]."""
        return float(sum(t.wall_mm for t in self.trims))

    def corners(self) -> tuple[Trim, ...]:
        return self.trims

    def _locate(self, u: ArrayLike) -> tuple[FloatArray, list[tuple[Trim, BoolArray, FloatArray]]]:
        """(u as a 1-d array, per trim (the trim, which u are on its arc, their arc angle))."""
        u = np.atleast_1d(np.asarray(u, dtype=float))
        out = []
        for t in self.trims:
            span = t.u_to - t.u_from
            x = np.mod(u - t.u_from, self.period) / span
            on = x < 1.0
            out.append((t, on, t.phi_from_rad + x[on] * t.turn_rad))
        return u, out

    def point(self, u: ArrayLike) -> FloatArray:
        u, arcs = self._locate(u)
        q = super().point(u)
        for t, on, phi in arcs:
            q[on] = t.center_mm + self.fillet_mm * np.column_stack([np.cos(phi), np.sin(phi)])
        return q

    def jet2(self, u: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        u, arcs = self._locate(u)
        q, d1, d2 = super().jet2(u)
        f = self.fillet_mm
        for t, on, phi in arcs:
            w = t.turn_rad / (t.u_to - t.u_from)
            e = np.column_stack([np.cos(phi), np.sin(phi)])
            q[on] = t.center_mm + f * e
            d1[on] = f * w * np.column_stack([-e[:, 1], e[:, 0]])
            d2[on] = -f * w * w * e
        return q, d1, d2

    def derivative1(self, u: ArrayLike) -> FloatArray:
        return self.jet2(u)[1]

    def normal(self, u: ArrayLike) -> FloatArray:
        u, arcs = self._locate(u)
        n = super().normal(u)
        for _, on, phi in arcs:
            n[on] = np.column_stack([np.cos(phi), np.sin(phi)])
        return n

    def tangent(self, u: ArrayLike) -> FloatArray:
        n = self.normal(u)
        return np.column_stack([-n[:, 1], n[:, 0]])

    def facing(self, u: ArrayLike) -> FloatArray:
        """The normal off the arcs; on an arc the smooth step from one end's normal to the
        other's (module doc)."""
        u, arcs = self._locate(u)
        n = super().normal(u)
        for t, on, phi in arcs:
            x = (phi - t.phi_from_rad) / t.turn_rad
            step = t.phi_from_rad + t.turn_rad * x ** 3 * (10.0 - 15.0 * x + 6.0 * x * x)
            n[on] = np.column_stack([np.cos(step), np.sin(step)])
        return n

    def curvature(self, u: ArrayLike) -> FloatArray:
        u, arcs = self._locate(u)
        k = super().curvature(u)
        for _, on, _ in arcs:
            k[on] = 1.0 / self.fillet_mm
        return k

    def kinks(self) -> FloatArray:
        """The wall's kinks off the arcs, and the arcs' ends."""
        wall = super().kinks()
        keep = self.cleaned(wall) if wall.size else np.zeros(0, dtype=bool)
        ends = [x for t in self.trims for x in (t.u_from, np.mod(t.u_to, self.period))]
        return np.sort(np.r_[wall[keep], ends])

    def support_parameter(self, angle_rad: float) -> float:
        for t in self.trims:
            x = float(np.mod(angle_rad - t.phi_from_rad, 2 * np.pi))
            if x <= t.turn_rad:
                return float(np.mod(t.u_from + x / t.turn_rad * (t.u_to - t.u_from), self.period))
        return super().support_parameter(angle_rad)

    def cleaned(self, u: ArrayLike) -> BoolArray:
        u, arcs = self._locate(u)
        out = np.ones(u.shape, dtype=bool)
        for _, on, _ in arcs:
            out &= ~on
        return out


def make_brush_contour(mold: Mold, depth_mm: float, offset_mm: float,
                       allow_uncleaned: bool = False) -> OffsetContour:
    """The brush-centre contour of a layer: the offset contour, trimmed round the corners the
    brush cannot reach when ``allow_uncleaned`` (a plain one where it reaches everywhere).
    Raises InfeasiblePlan when the brush cannot go round a corner (module doc)."""
    plain = make_offset_contour(mold, depth_mm, offset_mm)
    if not allow_uncleaned:
        return plain
    f = fillet_mm(offset_mm)
    # a corner the brush reaches (its radius between the offset and the offset + fillet) folds
    # the wider offset too, but is cleaned: only the corners the brush itself cannot reach
    trims = tuple(t for t in find_trims(plain.section, offset_mm + f)
                  if _unreachable(plain.section, t, offset_mm))
    if not trims:
        return plain
    return TrimmedContour(plain.section, plain.offset_mm, plain.depth_mm, plain.z_mm,
                          trims, f)


def _unreachable(section: Section, trim: Trim, offset_mm: float) -> bool:
    """Whether the wall between the trim's ends bends tighter than the brush offset anywhere."""
    u = np.linspace(trim.u_from, trim.u_to, 2049)
    return bool(np.max(section.curvature(u)) * offset_mm >= 1.0)


def _folds(section: Section, radius: float) -> list[tuple[float, float]]:
    """Parameter runs (a, b), a < b (unwrapped), where the offset by ``radius`` folds
    (radius·κ ≥ 1), each widened to the nearest samples outside it."""
    period = section.period
    du = period / _SAMPLES
    bad = radius * section.curvature(np.arange(_SAMPLES) * du) >= 1.0
    if not bad.any():
        return []
    if bad.all():
        raise InfeasiblePlan(f"the brush does not fit the mold: its centre offset "
                             f"{radius:g} mm with the corner arc is beyond the wall's every "
                             "radius", field="cleaning.brush_diameter_mm")
    i0 = int(np.argmin(bad))                          # a sample where the offset is regular
    edges = np.diff(np.r_[0, np.roll(bad, -i0).astype(np.int8), 0])
    starts, ends = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    return [((i0 + s - 1) * du, (i0 + e) * du) for s, e in zip(starts, ends)]


def _crossing(contour: OffsetContour, a: float, b: float) -> tuple[float, float] | None:
    """(u1 ≤ a, u2 ≥ b) where the folded offset ``contour`` crosses itself round the fold
    (a, b): the innermost crossing of the branches before a and after b, refined by Newton."""
    period = contour.period
    room = (period - (b - a)) / 2.0
    width = min(room, max(b - a, period / 64.0))
    while True:
        ul, ur = np.linspace(a - width, a, _BRANCH + 1), np.linspace(b, b + width, _BRANCH + 1)
        p, q = contour.point(ul), contour.point(ur)
        dp, dq = np.diff(p, axis=0)[:, None, :], np.diff(q, axis=0)[None, :, :]
        w = q[None, :-1, :] - p[:-1, None, :]
        den = dp[..., 0] * dq[..., 1] - dp[..., 1] * dq[..., 0]
        with np.errstate(divide="ignore", invalid="ignore"):
            tl = (w[..., 0] * dq[..., 1] - w[..., 1] * dq[..., 0]) / den
            tr = (w[..., 0] * dp[..., 1] - w[..., 1] * dp[..., 0]) / den
        i, j = np.nonzero((tl >= 0) & (tl < 1) & (tr >= 0) & (tr < 1))
        if i.size:
            u1 = ul[i] + tl[i, j] * (ul[1] - ul[0])
            u2 = ur[j] + tr[i, j] * (ur[1] - ur[0])
            k = int(np.argmin(u2 - u1))
            return _refine(contour, float(u1[k]), float(u2[k]))
        if width >= room:
            return None
        width = min(room, 2.0 * width)


def _refine(contour: OffsetContour, u1: float, u2: float) -> tuple[float, float]:
    """Newton on r(u1) − r(u2) = 0 (the offset's derivatives are exact)."""
    for _ in range(30):
        r = contour.point([u1, u2])
        f = r[0] - r[1]
        if float(np.hypot(*f)) < 1e-12:
            break
        d = contour.derivative1([u1, u2])
        jac = np.column_stack([d[0], -d[1]])
        if abs(np.linalg.det(jac)) < 1e-300:
            break
        step = np.linalg.solve(jac, -f)
        u1, u2 = u1 + float(step[0]), u2 + float(step[1])
    return u1, u2


def find_trims(section: Section, radius_mm: float) -> tuple[Trim, ...]:
    """The corners where the wall offset by ``radius_mm`` (brush-centre offset + fillet) folds,
    as :class:`Trim`s sorted by ``u_from``; overlapping corners are cut as one. Raises
    InfeasiblePlan where no crossing cuts a fold off (the brush does not fit the mold)."""
    period = section.period
    contour = OffsetContour(section, float(radius_mm), 0.0, 0.0)
    runs = _folds(section, radius_mm)
    while True:
        cuts = []
        for a, b in runs:
            hit = _crossing(contour, a, b)
            if hit is None:
                raise InfeasiblePlan(
                    f"the brush does not fit the mold: with its offset and corner arc "
                    f"({radius_mm:g} mm) it cannot go round the corner near the wall parameter "
                    f"{np.mod((a + b) / 2, period):.4g}", field="cleaning.brush_diameter_mm")
            cuts.append(hit)
        merged = _merge_overlaps(runs, cuts, period)
        if merged is None:
            break
        runs = merged
    return tuple(sorted((_trim(section, contour, u1, u2, radius_mm) for u1, u2 in cuts),
                        key=lambda t: t.u_from))


def _merge_overlaps(runs: list[tuple[float, float]], cuts: list[tuple[float, float]],
                    period: float) -> list[tuple[float, float]] | None:
    """The runs with the first pair whose cuts overlap joined into one, or None if none do."""
    n = len(runs)
    if n < 2:
        return None
    for i in range(n):
        j = (i + 1) % n
        shift = period if j == 0 else 0.0
        if cuts[i][1] > cuts[j][0] + shift:
            joined = (runs[i][0], runs[j][1] + shift)
            if joined[1] - joined[0] >= period:
                raise InfeasiblePlan("the brush does not fit the mold: the corners it cannot "
                                     "reach join all the way round",
                                     field="cleaning.brush_diameter_mm")
            rest = [r for k, r in enumerate(runs) if k not in (i, j)]
            return sorted(rest + [joined])
    return None


def _trim(section: Section, contour: OffsetContour, u1: float, u2: float,
          radius_mm: float) -> Trim:
    u = np.linspace(u1, u2, 1025)
    n = section.normal(u)
    phi = np.unwrap(np.arctan2(n[:, 1], n[:, 0]))
    speed = section.speed(u)
    wall = float(np.sum((speed[1:] + speed[:-1]) / 2.0) * (u[1] - u[0]))
    center = contour.point([u1])[0]
    start = float(np.mod(u1, section.period))
    return Trim(start, start + (u2 - u1), center, float(phi[0]), float(phi[-1] - phi[0]), wall)


def check_clearance(contour: OffsetContour) -> None:
    """Raise InfeasiblePlan (field ``cleaning.brush_diameter_mm``) if a brush-centre point of
    ``contour`` is nearer its wall than its offset (beyond CLEARANCE_TOL_MM): the brush would
    press into the wall elsewhere than where it is meant to touch."""
    section, o = contour.section, contour.offset_mm
    period = section.period
    length = float(np.mean(section.speed(np.linspace(0, period, 512, endpoint=False)))) * period
    m = int(min(max(8192, length / 0.25), 100_000))
    wall = section.point(np.arange(m) * (period / m))
    q = contour.point(np.arange(4096) * (period / 4096))
    dist, idx = cKDTree(wall).query(q)
    k = int(np.argmin(dist))
    if dist[k] < o - CLEARANCE_TOL_MM:
        raise InfeasiblePlan(
            f"the brush does not fit the mold at depth {contour.depth_mm:g} mm: its centre "
            f"comes {dist[k]:.3f} mm from the wall at (x, y) = ({wall[idx[k]][0]:.1f}, "
            f"{wall[idx[k]][1]:.1f}) mm, less than its offset {o:g} mm (the mold is narrower "
            "than the brush there); a smaller brush_diameter_mm would fit",
            field="cleaning.brush_diameter_mm")
