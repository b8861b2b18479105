"""Mold wall geometry in the machine frame (mm).

A ``Mold`` is a vertical prism-like cavity: its horizontal cross-section at depth ``d`` below the
rim (``0 ≤ d ≤ height_mm``) is a closed curve in the machine X-Y plane, centred on ``center_mm``.
Z points DOWN into the mold, so that section lies at ``z = rim_z_mm + d``.

Shapes (nominal half-size ``h`` at the rim):

* ``plum_blossom`` — polar ``r(θ) = r0 + A·cos(n(θ − phase))``; nominal half-size ``r0``.
* ``round`` — ``r(θ) = r0``.
* ``rounded_rectangle`` — ``width_mm`` along X, ``depth_mm`` along Y, corner radius ``rc``;
  nominal half-sizes ``width/2`` and ``depth/2``; ``rotation_deg`` (default 0) turns it ccw
  about the mold axis (the width then lies along that angle).

Taper: every nominal half-size shrinks linearly, ``h(d) = h − taper_mm·d/height_mm`` (positive
taper = narrower at the bottom; ``taper_mm`` is the change of the half-size, i.e. of the radius,
from rim to bottom). The plum amplitude ``A`` and the corner radius ``rc`` are kept constant.

Contour parameter ``u`` (periodic, ``period``), always running counter-clockwise in the machine
X-Y axes (increasing polar angle ``atan2(y − cy, x − cx)``):

* polar shapes: ``u = θ`` [rad], period 2π, ``u = 0`` on the +X side of the centre;
* rounded rectangle: ``u`` = wall arc length [mm] from the middle of the +X side.

Curvature sign: κ > 0 where the wall wraps around the inside like a circle's wall (the brush sees
a concave wall there); κ = 1/r0 for a round mold. Outward normal = tangent rotated by −90°.
"""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TypeAlias, cast

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import minimize_scalar

from .errors import InvalidRequest
from .path import FloatArray

SHAPES = ("plum_blossom", "round", "rounded_rectangle")

#: one piece of a rounded rectangle: (kind, length, a, b); a line ("l") has a = start point,
#: b = direction, an arc ("a") a = centre, b = start angle [rad]
_Piece: TypeAlias = tuple[str, float, tuple[float, float], tuple[float, float] | float]


class Section:
    """One horizontal cross-section of the wall (a closed ccw curve in machine X-Y).

    Subclasses implement ``_local(u, k)``: d^k p/du^k relative to the centre, shape (n, 2).
    """

    center: FloatArray   # shape (2,), [mm]
    period: float        # u period ([rad] or [mm])

    def _local(self, u: FloatArray, k: int) -> FloatArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def derivative(self, u: ArrayLike, k: int) -> FloatArray:
        """d^k p / du^k, k = 0..3 ; u shape (n,) -> (n, 2) [mm / unit(u)^k]."""
        u = np.atleast_1d(np.asarray(u, dtype=float))
        out = self._local(u, k)
        return out + self.center if k == 0 else out

    def jet(self, u: ArrayLike, k: int = 3) -> list[FloatArray]:
        """[p, p', …, p^(k)] at u, each shape (n, 2) (shares the work where it can)."""
        return [self.derivative(u, j) for j in range(k + 1)]

    def point(self, u: ArrayLike) -> FloatArray:
        """Wall point p(u), shape (n, 2), machine [mm]."""
        return self.derivative(u, 0)

    def tangent(self, u: ArrayLike) -> FloatArray:
        """Unit tangent (direction of increasing u = ccw), shape (n, 2)."""
        d1 = self.derivative(u, 1)
        t: FloatArray = d1 / np.linalg.norm(d1, axis=1, keepdims=True)
        return t

    def normal(self, u: ArrayLike) -> FloatArray:
        """Unit OUTWARD normal (into the steel), shape (n, 2)."""
        t = self.tangent(u)
        return np.stack([t[:, 1], -t[:, 0]], axis=1)

    def speed(self, u: ArrayLike) -> FloatArray:
        """|dp/du|, shape (n,) [mm / unit(u)]."""
        speed: FloatArray = np.linalg.norm(self.derivative(u, 1), axis=1)
        return speed

    def curvature(self, u: ArrayLike) -> FloatArray:
        """Signed curvature κ(u), shape (n,) [1/mm]; > 0 where concave as seen from inside."""
        d1, d2 = self.derivative(u, 1), self.derivative(u, 2)
        cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
        kappa: FloatArray = cross / np.linalg.norm(d1, axis=1) ** 3
        return kappa

    def max_curvature(self) -> tuple[float, float]:
        """(κ_max [1/mm], u where it is reached): largest positive curvature of the section."""
        m = 4096
        u = np.arange(m) * (self.period / m)
        k = self.curvature(u)
        i = int(np.argmax(k))
        du = self.period / m
        res = minimize_scalar(lambda x: -self.curvature([x])[0], bounds=(u[i] - du, u[i] + du),
                              method="bounded", options={"xatol": 1e-12 * self.period})
        if -res.fun > k[i]:
            return float(-res.fun), float(res.x % self.period)
        return float(k[i]), float(u[i])

    def kinks(self) -> FloatArray:
        """Parameters in [0, period) where the curvature jumps (the normal turns with a kink),
        shape (k,); none for a smooth wall."""
        return np.empty(0)

    def min_concave_radius(self) -> float:
        """Smallest radius of curvature where κ > 0 [mm] (inf if nowhere concave)."""
        k = self.max_curvature()[0]
        return 1.0 / k if k > 0 else float("inf")

    def support_parameter(self, angle_rad: float) -> float:
        """u of the support point in direction ``angle_rad`` (the wall point furthest along it;
        its outward normal points along ``angle_rad``). Flat supports give their middle."""
        d = np.array([np.cos(angle_rad), np.sin(angle_rad)])
        m = 8192
        du = self.period / m
        u = np.arange(m) * du
        h = self.point(u) @ d
        i = int(np.argmax(h))
        res = minimize_scalar(lambda x: -(self.point([x]) @ d)[0],
                              bounds=(u[i] - du, u[i] + du), method="bounded",
                              options={"xatol": 1e-13 * self.period})
        x = float(res.x)
        for _ in range(8):            # Newton on the normal angle: dφ/du = κ·|p'|
            nrm = self.normal([x])[0]
            err = np.arctan2(d[0] * nrm[1] - d[1] * nrm[0], nrm @ d)   # φ(n) − ψ
            rate = self.curvature([x])[0] * self.speed([x])[0]
            if rate <= 0 or abs(err) < 1e-15:
                break
            x -= float(np.clip(err / rate, -du, du))
        return float(x % self.period)


@dataclass(frozen=True)
class PolarSection(Section):
    """r(θ) = r0 + A·cos(n(θ − phase)); round mold: A = 0. u = θ [rad]."""

    center: FloatArray
    r0: float
    amplitude: float = 0.0
    petals: int = 0
    phase: float = 0.0   # [rad]
    period: float = 2 * np.pi

    def radius(self, theta: FloatArray, k: int = 0) -> FloatArray:
        """d^k r/dθ^k, shape like theta [mm]."""
        n, a = self.petals, self.amplitude
        ph = n * (theta - self.phase)
        fns: list[Callable[[FloatArray], FloatArray]] = [np.cos, lambda x: -np.sin(x),
                                                         lambda x: -np.cos(x), np.sin]
        r: FloatArray = a * n ** k * fns[k](ph)
        return r + self.r0 if k == 0 else r

    def _local(self, u: FloatArray, k: int) -> FloatArray:
        return self._jet_local(u, k)[k]

    def _jet_local(self, u: FloatArray, k: int) -> list[FloatArray]:
        c, s = np.cos(u), np.sin(u)
        n, a = self.petals, self.amplitude
        ph = n * (u - self.phase)
        cp, sp = np.cos(ph), np.sin(ph)
        r0 = self.r0 + a * cp
        r1 = -a * n * sp
        r2 = -a * n * n * cp
        r3 = a * n ** 3 * sp
        # coefficient pairs (along e_r, along e_t) of p^(j)
        coef = [(r0, 0.0), (r1, r0), (r2 - r0, 2 * r1), (r3 - 3 * r1, 3 * r2 - r0)]
        out = []
        for j in range(k + 1):
            cr, ct = coef[j]
            v = np.empty((u.size, 2))
            v[:, 0] = cr * c - ct * s
            v[:, 1] = cr * s + ct * c
            out.append(v)
        return out

    def jet(self, u: ArrayLike, k: int = 3) -> list[FloatArray]:
        u = np.atleast_1d(np.asarray(u, dtype=float))
        out = self._jet_local(u, k)
        out[0] = out[0] + self.center
        return out

    def max_curvature(self) -> tuple[float, float]:
        if self.amplitude == 0 or self.petals == 0:
            return 1.0 / self.r0, 0.0
        return super().max_curvature()

    def min_concave_radius(self) -> float:
        if self.amplitude == 0 or self.petals == 0:
            return float(self.r0)
        return super().min_concave_radius()


@dataclass(frozen=True)
class RoundedRectSection(Section):
    """Rounded rectangle, half sizes hx (along the width), hy, corner radius rc > 0, turned by
    ``rotation`` [rad] ccw about its centre; u = arc length [mm] from the middle of the +width
    side, ccw. Pieces: ½ right side, 4 × (corner, side), ½ right side."""

    center: FloatArray
    hx: float
    hy: float
    rc: float
    rotation: float = 0.0
    period: float = field(init=False)
    _starts: FloatArray = field(init=False, repr=False)
    _pieces: tuple[_Piece, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        hx, hy, rc = self.hx, self.hy, self.rc
        lx, ly, la = 2 * (hx - rc), 2 * (hy - rc), 0.5 * np.pi * rc
        # (kind, length, a, b): line a = start point, b = direction; arc a = centre, b = start angle
        pieces: list[_Piece] = [
            ("l", ly / 2, (hx, 0.0), (0.0, 1.0)),
            ("a", la, (hx - rc, hy - rc), 0.0),
            ("l", lx, (hx - rc, hy), (-1.0, 0.0)),
            ("a", la, (-hx + rc, hy - rc), 0.5 * np.pi),
            ("l", ly, (-hx, hy - rc), (0.0, -1.0)),
            ("a", la, (-hx + rc, -hy + rc), np.pi),
            ("l", lx, (-hx + rc, -hy), (1.0, 0.0)),
            ("a", la, (hx - rc, -hy + rc), 1.5 * np.pi),
            ("l", ly / 2, (hx, -hy + rc), (0.0, 1.0)),
        ]
        lengths = np.array([p[1] for p in pieces])
        object.__setattr__(self, "_pieces", tuple(pieces))
        object.__setattr__(self, "_starts", np.concatenate([[0.0], np.cumsum(lengths)[:-1]]))
        object.__setattr__(self, "period", float(lengths.sum()))

    def _local(self, u: FloatArray, k: int) -> FloatArray:
        um = np.mod(u, self.period)
        idx = np.clip(np.searchsorted(self._starts, um, side="right") - 1, 0, 8)
        out = np.zeros((u.size, 2))
        for j, (kind, _, a, b) in enumerate(self._pieces):
            sel = idx == j
            if not np.any(sel):
                continue
            s = um[sel] - self._starts[j]
            if kind == "l":
                if k == 0:
                    out[sel] = np.asarray(a) + s[:, None] * np.asarray(b)
                elif k == 1:
                    out[sel] = np.asarray(b)
            else:
                phi = b + s / self.rc
                c, sn = np.cos(phi), np.sin(phi)
                rk = self.rc ** (1 - k)
                vec = [np.stack([c, sn], 1), np.stack([-sn, c], 1),
                       -np.stack([c, sn], 1), np.stack([sn, -c], 1)][k]
                out[sel] = (np.asarray(a) if k == 0 else 0.0) + rk * vec
        if self.rotation:
            c, sn = np.cos(self.rotation), np.sin(self.rotation)
            out = out @ np.array([[c, sn], [-sn, c]])       # rows turned ccw by the rotation
        return out

    def to_local(self, xy: ArrayLike) -> FloatArray:
        """Machine points (n, 2) [mm] in the rectangle's own axes, relative to its centre."""
        rel: FloatArray = np.asarray(xy, dtype=float).reshape(-1, 2) - self.center
        if not self.rotation:
            return rel
        c, sn = np.cos(self.rotation), np.sin(self.rotation)
        local: FloatArray = rel @ np.array([[c, -sn], [sn, c]])
        return local

    def max_curvature(self) -> tuple[float, float]:
        return 1.0 / self.rc, float(self._starts[1] + 0.25 * np.pi * self.rc)

    def kinks(self) -> FloatArray:
        """Where a side meets a corner arc: the starts of the pieces but the first (the middle of
        the +X side), shape (8,) [mm]."""
        out: FloatArray = self._starts[1:]
        return out

    def min_concave_radius(self) -> float:
        return float(self.rc)

    def support_parameter(self, angle_rad: float) -> float:
        """Exact: mid-side for the rectangle's own axis directions, else the corner point with
        that normal."""
        a = float(np.mod(angle_rad - self.rotation, 2 * np.pi))
        quarter = a / (0.5 * np.pi)
        qi = int(np.round(quarter))
        if abs(quarter - qi) < 1e-12:      # +X, +Y, -X, -Y: middle of a side
            return float([0.0, self._starts[2] + (self.hx - self.rc),
                          self._starts[4] + (self.hy - self.rc),
                          self._starts[6] + (self.hx - self.rc)][qi % 4])
        corner = int(a // (0.5 * np.pi))           # 0..3 -> pieces 1,3,5,7
        j = 2 * corner + 1
        return float(self._starts[j] + (a - cast(float, self._pieces[j][3])) * self.rc)


@dataclass(frozen=True)
class Mold:
    """A mold: shape name, shape parameters, placement and taper.

    center_mm : shape (2,), machine (x, y) [mm]; rim_z_mm : machine z of the rim [mm]
    height_mm, taper_mm : [mm]; params : shape parameters (mm, deg, petals)
    """

    shape: str
    params: dict[str, float]
    height_mm: float
    center_mm: FloatArray
    rim_z_mm: float = 0.0
    taper_mm: float = 0.0

    def shrink(self, depth_mm: float) -> float:
        """Reduction of every nominal half-size at ``depth_mm`` [mm]."""
        return self.taper_mm * depth_mm / self.height_mm

    def z_at(self, depth_mm: ArrayLike) -> FloatArray:
        """Machine z of a depth below the rim [mm] (Z points down)."""
        z: FloatArray = self.rim_z_mm + np.asarray(depth_mm, dtype=float)
        return z

    def section(self, depth_mm: float) -> Section:
        """Cross-section of the wall at ``depth_mm`` below the rim."""
        t, p, c = self.shrink(depth_mm), self.params, self.center_mm
        if self.shape == "round":
            return PolarSection(c, p["r0_mm"] - t)
        if self.shape == "plum_blossom":
            return PolarSection(c, p["r0_mm"] - t, p["amplitude_mm"], int(p["petals"]),
                                np.deg2rad(p.get("phase_deg", 0.0)))
        return RoundedRectSection(c, p["width_mm"] / 2 - t, p["depth_mm"] / 2 - t,
                                  p["corner_radius_mm"], np.deg2rad(p.get("rotation_deg", 0.0)))


#: the parameter that turns a shape about the mold axis [deg]; a round mold has none
ROTATION_KEY = {"plum_blossom": "phase_deg", "rounded_rectangle": "rotation_deg"}

_PARAMS = {"plum_blossom": ({"petals", "r0_mm", "amplitude_mm"}, {"phase_deg"}),
           "round": ({"r0_mm"}, set()),
           "rounded_rectangle": ({"width_mm", "depth_mm", "corner_radius_mm"}, {"rotation_deg"})}


def make_mold(shape: str, *, height_mm: float, center_mm: ArrayLike = (0.0, 0.0),
              rim_z_mm: float = 0.0, taper_mm: float = 0.0, **params: float) -> Mold:
    """Build a ``Mold``. ``params`` per shape (see module doc): plum_blossom(petals, r0_mm,
    amplitude_mm, phase_deg=0), round(r0_mm), rounded_rectangle(width_mm, depth_mm,
    corner_radius_mm, rotation_deg=0). Values are trusted (validated at the door) except that the shape must
    stay a simple closed curve at every depth."""
    if shape not in _PARAMS:
        raise InvalidRequest(f"unknown shape {shape!r}; expected one of {SHAPES}", field="mold.shape")
    need, opt = _PARAMS[shape]
    missing, extra = need - params.keys(), params.keys() - need - opt
    if missing or extra:
        raise InvalidRequest(f"shape {shape!r} needs {sorted(need)} (optional {sorted(opt)}); "
                             f"missing {sorted(missing)}, unexpected {sorted(extra)}", field="mold")
    mold = Mold(shape, dict(params), float(height_mm), np.asarray(center_mm, dtype=float),
                float(rim_z_mm), float(taper_mm))
    t = max(0.0, mold.shrink(height_mm))  # largest shrink (rim or bottom)
    if shape in ("round", "plum_blossom"):
        amp = params.get("amplitude_mm", 0.0)
        for d in (0.0, height_mm):
            if params["r0_mm"] - mold.shrink(d) - abs(amp) <= 0:
                raise InvalidRequest(f"r0_mm − |amplitude_mm| − taper must stay > 0 at depth {d} mm",
                                     field="mold.taper_mm" if d else "mold.amplitude_mm")
    else:
        if params["corner_radius_mm"] <= 0:
            raise InvalidRequest("corner_radius_mm must be > 0 (a sharp corner cannot be brushed)",
                                 field="mold.corner_radius_mm")
        half = min(params["width_mm"], params["depth_mm"]) / 2 - t
        if params["corner_radius_mm"] > half + 1e-12:
            raise InvalidRequest(f"corner_radius_mm {params['corner_radius_mm']} exceeds the "
                                 f"smallest half-size {half:g} mm (with taper)",
                                 field="mold.corner_radius_mm")
    return mold
