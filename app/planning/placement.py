"""Where the mold really stands: its centre (and its rotation) fitted to touch points.

A mold arrives on its car a few millimetres and degrees off where the recipe has it. The
operator touches the wall with the brush at a few places (and may rest it on the rim); each
touch records the brush centre. A **wall** touch of a brush of radius ``r`` pressed ``press``
into the wall puts the centre on the wall offset inward by ``r − press`` at the touch's depth
(``z − rim_z``); a **rim** touch gives the rim's height.

:func:`fit_placement` moves the recipe's mold by (dx, dy) and turns it by dφ about its axis
(the shape's own rotation, ``mold.ROTATION_KEY``: a plum's ``phase_deg``, a rounded rectangle's
``rotation_deg``) so that the signed distances of the wall touches to that offset contour are
least in the least-squares sense (``scipy.optimize.least_squares``, started from the recipe's
placement). A round mold has no rotation to find: it fits the centre only. The rim's height is
the mean of the rim touches. Each touch's residual says how well the nominal shape explains
it.
"""
from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import least_squares

from .corners import make_brush_contour
from .errors import InvalidRequest
from .mold import ROTATION_KEY, Mold
from .offset import project
from .path import FloatArray

#: wall touches a fit needs beyond its unknowns (centre x, y and a rotation): with exactly as
#: many touches as unknowns every residual is 0 and a bad touch could not show
SPARE_WALL_POINTS = 1


@dataclass(frozen=True)
class Placement:
    """A fitted placement.

    center_mm : shape (2,), the mold axis (x, y) [mm]; rotation_deg : the shape's rotation
    (``mold.ROTATION_KEY``) [deg] (None: a round mold); rim_z_mm : the rim's machine z [mm] (None: no rim touch)
    residuals_mm : shape (n,), each wall touch's signed distance to the fitted contour
    (positive: beyond it, into the steel) [mm]; rim_residuals_mm : shape (k,) [mm]
    """

    center_mm: FloatArray
    rotation_deg: float | None
    rim_z_mm: float | None
    residuals_mm: FloatArray
    rim_residuals_mm: FloatArray

    @property
    def worst(self) -> tuple[str, int, float]:
        """("wall" | "rim", index among those touches, |residual| [mm]) of the worst touch."""
        cands = [("wall", i, abs(float(v))) for i, v in enumerate(self.residuals_mm)]
        cands += [("rim", i, abs(float(v))) for i, v in enumerate(self.rim_residuals_mm)]
        return max(cands, key=lambda c: c[2])


def _moved(mold: Mold, x: FloatArray, key: str | None) -> Mold:
    params = dict(mold.params)
    if key is not None:
        params[key] = float(params.get(key, 0.0)) + float(x[2])
    return replace(mold, center_mm=mold.center_mm + x[:2], params=params)


def wall_distances(mold: Mold, offset_mm: float, wall: FloatArray, rim_z_mm: float,
                   allow_uncleaned: bool = False) -> FloatArray:
    """Signed distance of each touch (shape (n, 3), brush centres [mm]) to the brush-centre
    contour at its depth (the wall offset by ``offset_mm`` = brush radius − press, round the
    corners it cannot reach when ``allow_uncleaned``), shape (n,) [mm] (positive: beyond it,
    into the steel)."""
    out = np.empty(len(wall))
    for i, p in enumerate(wall):
        depth = float(np.clip(p[2] - rim_z_mm, 0.0, mold.height_mm))
        contour = make_brush_contour(mold, depth, float(offset_mm), allow_uncleaned)
        u, _ = project(contour, p[None, :2])
        q, n = contour.point(u)[0], contour.normal(u)[0]
        out[i] = float((p[:2] - q) @ n)
    return out


def wall_points_needed(mold: Mold) -> int:
    """Wall touches a fit of ``mold`` needs: its unknowns and :data:`SPARE_WALL_POINTS`."""
    return (2 if _rotation_key(mold) is None else 3) + SPARE_WALL_POINTS


def _rotation_key(mold: Mold) -> str | None:
    if mold.shape == "plum_blossom" and not (mold.params.get("amplitude_mm", 0) > 0 and
                                             mold.params.get("petals", 0) > 0):
        return None                                    # a plum without petals is round
    return ROTATION_KEY.get(mold.shape)


def _wrapped(mold: Mold, key: str | None) -> float | None:
    """The fitted rotation as the smallest turn that gives the same wall: a plum repeats every
    360°/petals, a rectangle every 180°."""
    if key is None:
        return None
    period = 360.0 / int(mold.params["petals"]) if mold.shape == "plum_blossom" else 180.0
    value = float(mold.params.get(key, 0.0))
    return float(value - period * np.round(value / period))


def fit_placement(mold: Mold, offset_mm: float, wall_mm: ArrayLike, rim_mm: ArrayLike = (),
                  allow_uncleaned: bool = False) -> Placement:
    """The placement of ``mold`` that best explains the touches (module doc).

    offset_mm : the brush centre's distance from the wall it touches (radius − press) [mm];
    wall_mm : shape (n, 3), brush centres touching the wall [mm], n ≥ ``wall_points_needed``;
    rim_mm : shape (k, 3), brush centres resting on the rim [mm]; allow_uncleaned : the
    recipe's corners cut (``corners``)
    Raises InvalidRequest (field ``points``) with fewer wall touches.
    """
    wall = np.asarray(wall_mm, dtype=float).reshape(-1, 3)
    rim = np.asarray(rim_mm, dtype=float).reshape(-1, 3)
    need = wall_points_needed(mold)
    if len(wall) < need:
        raise InvalidRequest(f"a fit needs at least {need} wall touches, got {len(wall)}: "
                             f"touch the wall at {need - len(wall)} more places, spread round "
                             "it (one more than the fit's unknowns, so a bad touch shows)",
                             field="points")
    rim_z = float(rim[:, 2].mean()) if len(rim) else float(mold.rim_z_mm)
    key = _rotation_key(mold)
    x0 = np.zeros(2 if key is None else 3)
    size = float(np.ptp(wall[:, :2], axis=0).max()) or 1.0

    def residuals(x: FloatArray) -> FloatArray:
        return wall_distances(_moved(mold, x, key), offset_mm, wall, rim_z, allow_uncleaned)

    scale = np.r_[1.0, 1.0, 1.0][: x0.size] * np.r_[size, size, 90.0][: x0.size] / 100.0
    fit = least_squares(residuals, x0, x_scale=scale, xtol=1e-10, ftol=1e-12, gtol=1e-12,
                        diff_step=1e-7, max_nfev=200)
    moved = _moved(mold, fit.x, key)
    return Placement(moved.center_mm.copy(), _wrapped(moved, key),
                     rim_z if len(rim) else None, residuals(fit.x),
                     rim[:, 2] - rim_z if len(rim) else np.zeros(0))
