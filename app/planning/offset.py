"""Brush-centre contour (the wall offset inward) and the brush-reach check.

The brush (diameter ``b``) pressed ``press_mm`` into the wall has its centre on
``q(u) = p(u) − o·n_out(u)`` with ``o = b/2 − press``. Since ``dn_out/du = κ·p'(u)``,
``q'(u) = (1 − o·κ)·p'(u)``: where κ > 0 (wall concave as seen from the brush) and ``1/κ ≤ o``
the offset curve folds back (a swallowtail), i.e. the brush cannot reach the wall there.
``corners.check_reach`` refuses such a plan (or ``corners.TrimmedContour`` goes round those
corners); a plain ``OffsetContour`` used afterwards is regular, shares the wall's parameter
``u``, tangent and outward normal, and has curvature ``κ/(1 − oκ)``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from .errors import InvalidRequest
from .mold import Mold, PolarSection, RoundedRectSection, Section
from .path import BoolArray, FloatArray, IntArray


def brush_offset_mm(brush_diameter_mm: float, press_mm: float = 0.0) -> float:
    """Offset of the brush centre from the wall, ``b/2 − press`` [mm] (must be ≥ 0)."""
    o = brush_diameter_mm / 2.0 - press_mm
    if o < 0:
        raise InvalidRequest(f"press_mm {press_mm} exceeds the brush radius {brush_diameter_mm / 2}",
                             field="cleaning.press_mm")
    return float(o)


@dataclass(frozen=True)
class Trim:
    """One corner the brush goes round without touching (``corners.TrimmedContour``).

    u_from, u_to : wall parameters where the brush leaves and meets the wall again
    (``0 ≤ u_from < period``, ``u_from < u_to < u_from + period``)
    center_mm : shape (2,), K, the arc's centre [mm]; phi_from_rad : the normal's angle at
    u_from [rad]; turn_rad : how far the normal turns to u_to (> 0) [rad]
    wall_mm : length of the wall between u_from and u_to, not cleaned [mm]
    """

    u_from: float
    u_to: float
    center_mm: FloatArray
    phi_from_rad: float
    turn_rad: float
    wall_mm: float


@dataclass(frozen=True)
class OffsetContour:
    """Brush-centre contour of one layer: ``q(u) = p(u) − offset·n_out(u)``.

    section : the wall ``Section``; offset_mm : [mm]; depth_mm, z_mm : the layer [mm]
    Same parameter ``u`` and ``period`` as the wall.
    """

    section: Section
    offset_mm: float
    depth_mm: float
    z_mm: float

    @property
    def period(self) -> float:
        return self.section.period

    def point(self, u: ArrayLike) -> FloatArray:
        """q(u), shape (n, 2) machine [mm]."""
        p, d1 = self.section.jet(u, 1)
        t = d1 / np.linalg.norm(d1, axis=1, keepdims=True)
        q: FloatArray = p - self.offset_mm * np.stack([t[:, 1], -t[:, 0]], axis=1)
        return q

    def jet2(self, u: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """(q, q', q''), each shape (n, 2): q' = (1 − oκ)p', q'' = (1 − oκ)p'' − oκ'p'."""
        p, d1, d2, d3 = self.section.jet(u, 3)
        o = self.offset_mm
        sp2 = np.einsum("ij,ij->i", d1, d1)
        sp = np.sqrt(sp2)
        c12 = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        c13 = d1[:, 0] * d3[:, 1] - d1[:, 1] * d3[:, 0]
        kap = c12 / sp ** 3
        dkap = c13 / sp ** 3 - 3.0 * c12 * np.einsum("ij,ij->i", d1, d2) / sp ** 5
        q = p - o * np.stack([d1[:, 1], -d1[:, 0]], axis=1) / sp[:, None]
        f = (1.0 - o * kap)[:, None]
        return q, f * d1, f * d2 - (o * dkap)[:, None] * d1

    def derivative1(self, u: ArrayLike) -> FloatArray:
        """dq/du = (1 − oκ)·p'(u), shape (n, 2)."""
        s = self.section
        return (1.0 - self.offset_mm * s.curvature(u))[:, None] * s.derivative(u, 1)

    @property
    def closed_form(self) -> bool:
        """Whether :func:`contour_deviation` has a closed form for this contour (round and
        rounded rectangle)."""
        s = self.section
        return (isinstance(s, PolarSection) and (s.amplitude == 0 or s.petals == 0)) or \
            isinstance(s, RoundedRectSection)

    def normal(self, u: ArrayLike) -> FloatArray:
        """Outward normal (same as the wall's), shape (n, 2)."""
        return self.section.normal(u)

    def tangent(self, u: ArrayLike) -> FloatArray:
        return self.section.tangent(u)

    def facing(self, u: ArrayLike) -> FloatArray:
        """The unit direction the brush is to face at u, shape (n, 2): the outward normal
        (round a corner the brush cannot reach, a smooth turn instead, ``corners``)."""
        return self.normal(u)

    def curvature(self, u: ArrayLike) -> FloatArray:
        """κ_q = κ/(1 − oκ), shape (n,) [1/mm]."""
        k = self.section.curvature(u)
        return k / (1.0 - self.offset_mm * k)

    def kinks(self) -> FloatArray:
        """Parameters where the contour's curvature jumps, shape (k,) (the wall's kinks)."""
        return self.section.kinks()

    def support_parameter(self, angle_rad: float) -> float:
        """u where the contour's outward normal points along ``angle_rad`` (the wall's support
        point: an offset shares the wall's normal)."""
        return self.section.support_parameter(angle_rad)

    @property
    def uncleaned_wall_mm(self) -> float:
        """Wall length of this section the brush does not touch [mm] (none)."""
        return 0.0

    def corners(self) -> tuple[Trim, ...]:
        """The corners this contour goes round without touching the wall (none)."""
        return ()

    def cleaned(self, u: ArrayLike) -> BoolArray:
        """Whether the brush touches the wall at each contour parameter, shape (n,): all of it
        (a trimmed contour, :mod:`.trim`, leaves its corners out)."""
        return np.ones(np.atleast_1d(np.asarray(u)).shape, dtype=bool)


def make_offset_contour(mold: Mold, depth_mm: float, offset_mm: float) -> OffsetContour:
    """Brush-centre contour at ``depth_mm`` (trusts that ``check_reach`` passed)."""
    return OffsetContour(mold.section(float(depth_mm)), float(offset_mm), float(depth_mm),
                         float(mold.z_at(depth_mm)))


# --------------------------------------------------------------------------- deviation

def contour_deviation(contour: OffsetContour, xy: ArrayLike, *, exact: bool = True) -> FloatArray:
    """Distance of each point to the true offset contour.

    xy : array_like, shape (n, 2), machine [mm] -> ndarray shape (n,) [mm], accurate to ≤ 1e-9 mm.
    Round and rounded-rectangle contours use the closed form (``exact=True``); otherwise (and
    for the plum) a cKDTree on a dense sampling seeds a safeguarded Newton projection on u.
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    s, o = contour.section, contour.offset_mm
    if exact and isinstance(s, PolarSection) and (s.amplitude == 0 or s.petals == 0):
        dist: FloatArray = np.abs(np.linalg.norm(xy - s.center, axis=1) - (s.r0 - o))
        return dist
    if exact and isinstance(s, RoundedRectSection):
        rel = np.abs(s.to_local(xy))
        rc = s.rc - o
        qv = rel - np.array([s.hx - o - rc, s.hy - o - rc])
        outside = np.linalg.norm(np.maximum(qv, 0.0), axis=1)
        inside = np.minimum(np.max(qv, axis=1), 0.0)
        rect: FloatArray = np.abs(outside + inside - rc)
        return rect
    return project(contour, xy)[1]


def project(contour: OffsetContour, xy: ArrayLike, iters: int = 8,
            seed: tuple[FloatArray, float] | None = None) -> tuple[FloatArray, FloatArray]:
    """The nearest contour point of each point: (u, distance), each shape (n,) [contour
    parameter, mm]. xy : shape (n, 2), machine [mm].

    Newton on g(u) = ½|q(u) − x|² from a first guess, each step clipped to the guess's
    accuracy, the best value kept. The guess is the nearest of ≥ 4096 samples (spacing
    ≤ ~0.25 mm), or ``seed`` = (u0 shape (n,), its accuracy [contour parameter]) when the caller
    knows roughly where each point is (a path's own parameter between its waypoints: no
    samples, no tree, and more iterations for the longer way).
    """
    xy = np.asarray(xy, dtype=float).reshape(-1, 2)
    period = contour.period
    if seed is None:
        length = float(np.mean(np.linalg.norm(contour.derivative1(
            np.linspace(0, period, 512, endpoint=False)), axis=1))) * period
        m = int(min(max(4096, length / 0.25), 200_000))
        du = period / m
        us = np.arange(m) * du
        tree = cKDTree(contour.point(us))
        dist, idx = tree.query(xy)  # one thread: a query of a layer's cycles takes milliseconds
        u = us[idx]
    else:
        u, du = np.array(seed[0], dtype=float), float(seed[1])
        iters *= 2
        dist = np.linalg.norm(contour.point(u) - xy, axis=1)
    best, best_u = dist.copy(), u.copy()
    act = np.arange(xy.shape[0])          # points still iterating
    for it in range(iters + 1):
        q, d1, d2 = contour.jet2(u[act])
        r = q - xy[act]
        _keep_best(best, best_u, act, np.sqrt(np.einsum("ij,ij->i", r, r)), u[act])
        if it == iters or act.size == 0:
            break
        g1 = np.einsum("ij,ij->i", r, d1)
        g2 = np.einsum("ij,ij->i", d1, d1) + np.einsum("ij,ij->i", r, d2)
        ok = g2 > 0
        step = np.where(ok, -g1 / np.where(ok, g2, 1.0), -np.sign(g1) * du)
        step = np.clip(step, -du, du)
        u[act] += step
        moving = np.abs(step) > 1e-13 * period
        done = act[~moving]
        if done.size:   # converged: take the value at the final u
            qd = contour.point(u[done]) - xy[done]
            _keep_best(best, best_u, done, np.sqrt(np.einsum("ij,ij->i", qd, qd)), u[done])
        act = act[moving]
    if seed is not None:
        far = np.flatnonzero(best > SEED_TRUST_MM)   # a path far off may have led Newton astray
        if far.size:
            u_far, d_far = project(contour, xy[far], iters // 2)
            _keep_best(best, best_u, far, d_far, u_far)
    return np.mod(best_u, period), best


#: a seeded projection farther than this from the contour is checked against the sampled one
#: (a path that far off is refused anyway; its message must still name the true distance) [mm]
SEED_TRUST_MM = 2.0


def _keep_best(best: FloatArray, best_u: FloatArray, at: IntArray, dist: FloatArray,
               u: FloatArray) -> None:
    """Where ``dist`` beats ``best[at]``, take it and its parameter (in place)."""
    better = dist < best[at]
    best[at[better]], best_u[at[better]] = dist[better], u[better]
