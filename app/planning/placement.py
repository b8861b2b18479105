"""Where the mold really stands: its centre (and a plum's rotation) fitted to touch points.

A mold arrives on its car a few millimetres and degrees off where the recipe has it. The
operator touches the wall with the brush at a few places (and may rest it on the rim); each
touch records the brush centre. A **wall** touch of a brush of radius ``r`` puts the centre on
the wall offset inward by ``r`` at the touch's depth (``z − rim_z``); a **rim** touch gives the
rim's height.

:func:`fit_placement` moves the recipe's mold by (dx, dy) and, for a plum, turns it by dφ
(``phase_deg``) so that the signed distances of the wall touches to that offset contour are
least in the least-squares sense (``scipy.optimize.least_squares``, started from the recipe's
placement). A round mold has no rotation to find; a rounded rectangle's is not modelled by the
planner, so both fit the centre only. The rim's height is the mean of the rim touches. Each
touch's residual says how well the nominal shape explains it.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import least_squares

from .errors import InvalidRequest
from .mold import Mold
from .offset import OffsetContour, project
from .path import FloatArray

#: wall touches a fit needs at least
MIN_WALL_POINTS = 3


@dataclass(frozen=True)
class Placement:
    """A fitted placement.

    center_mm : shape (2,), the mold axis (x, y) [mm]; phase_deg : a plum's rotation [deg]
    (None: not fitted); rim_z_mm : the rim's machine z [mm] (None: no rim touch)
    residuals_mm : shape (n,), each wall touch's signed distance to the fitted contour
    (positive: beyond it, into the steel) [mm]; rim_residuals_mm : shape (k,) [mm]
    """

    center_mm: FloatArray
    phase_deg: float | None
    rim_z_mm: float | None
    residuals_mm: FloatArray
    rim_residuals_mm: FloatArray

    @property
    def worst(self) -> tuple[str, int, float]:
        """("wall" | "rim", index among those touches, |residual| [mm]) of the worst touch."""
        cands = [("wall", i, abs(float(v))) for i, v in enumerate(self.residuals_mm)]
        cands += [("rim", i, abs(float(v))) for i, v in enumerate(self.rim_residuals_mm)]
        return max(cands, key=lambda c: c[2])


def _moved(mold: Mold, x: FloatArray, rotate: bool) -> Mold:
    params = dict(mold.params)
    if rotate:
        params["phase_deg"] = float(params.get("phase_deg", 0.0)) + float(x[2])
    return replace(mold, center_mm=mold.center_mm + x[:2], params=params)


def wall_distances(mold: Mold, brush_radius_mm: float, wall: FloatArray,
                   rim_z_mm: float) -> FloatArray:
    """Signed distance of each touch (shape (n, 3), brush centres [mm]) to the wall offset by
    the brush radius at its depth, shape (n,) [mm] (positive: beyond it, into the steel)."""
    out = np.empty(len(wall))
    for i, p in enumerate(wall):
        depth = float(np.clip(p[2] - rim_z_mm, 0.0, mold.height_mm))
        contour = OffsetContour(mold.section(depth), float(brush_radius_mm), depth, float(p[2]))
        u, _ = project(contour, p[None, :2])
        q, n = contour.point(u)[0], contour.normal(u)[0]
        out[i] = float((p[:2] - q) @ n)
    return out


def fit_placement(mold: Mold, brush_radius_mm: float, wall_mm: ArrayLike,
                  rim_mm: ArrayLike = ()) -> Placement:
    """The placement of ``mold`` that best explains the touches (module doc).

    wall_mm : shape (n, 3), brush centres touching the wall [mm], n ≥ MIN_WALL_POINTS;
    rim_mm : shape (k, 3), brush centres resting on the rim [mm]
    Raises InvalidRequest (field ``points``) with fewer wall touches.
    """
    wall = np.asarray(wall_mm, dtype=float).reshape(-1, 3)
    rim = np.asarray(rim_mm, dtype=float).reshape(-1, 3)
    if len(wall) < MIN_WALL_POINTS:
        raise InvalidRequest(f"a fit needs at least {MIN_WALL_POINTS} wall touches, got "
                             f"{len(wall)}: touch the wall at {MIN_WALL_POINTS - len(wall)} "
                             "more places, spread round it", field="points")
    rim_z = float(rim[:, 2].mean()) if len(rim) else float(mold.rim_z_mm)
    p = mold.params
    rotate = mold.shape == "plum_blossom" and p.get("amplitude_mm", 0) > 0 and p.get("petals", 0) > 0
    x0 = np.zeros(3 if rotate else 2)
    size = float(np.ptp(wall[:, :2], axis=0).max()) or 1.0

    def residuals(x: FloatArray) -> FloatArray:
        return wall_distances(_moved(mold, x, rotate), brush_radius_mm, wall, rim_z)

    scale = np.r_[1.0, 1.0, 1.0][: x0.size] * np.r_[size, size, 90.0][: x0.size] / 100.0
    fit = least_squares(residuals, x0, x_scale=scale, xtol=1e-10, ftol=1e-12, gtol=1e-12,
                        diff_step=1e-7, max_nfev=200)
    moved = _moved(mold, fit.x, rotate)
    return Placement(moved.center_mm.copy(),
                     float(moved.params.get("phase_deg", 0.0)) if rotate else None,
                     rim_z if len(rim) else None, residuals(fit.x),
                     rim[:, 2] - rim_z if len(rim) else np.zeros(0))
