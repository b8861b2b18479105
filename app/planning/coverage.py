"""What the brush touched: the wall unrolled, and per cell the passes and how deep they pressed.

The map is the wall unrolled: columns along the wall (a share of each section's perimeter,
measured from the wall's own parameter origin, labelled in millimetres of the rim's perimeter),
rows by depth below the rim. A layer at depth d cleans the band ``[d − b/2, d + b/2]`` of a
brush of diameter b (the same band the layer rule of ``layers.make_layers`` spaces by the pitch),
all the way round; a cell no band reaches is a **gap**. Where the layers' bands overlap (a 60 mm
pitch with an 80 mm brush: 20 mm) a cell gets two passes.

The contact depth of a pass is how far the brush reaches into the wall where it passes: the
press, plus how much nearer the wall the brush centre runs than its ideal contour (the path
deviation, signed: positive towards the wall), at every cycle of the layer; a cell keeps the
deepest of its passes' shallowest contacts. A negative value is a brush short of the wall by
that much (a path that deviates inward by more than the press).

With ``cleaning.allow_uncleaned`` a layer goes round the corners its brush cannot reach
(:mod:`.corners`): the brush touches no wall there, so those cells of the layer's band get no
pass from it, and :attr:`Coverage.corners` lists each such corner with its wall area (in the
layer's own band, ``layers.own_bands_mm``, so the areas add up without overlap).
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from .corners import make_brush_contour
from .kinematics import Kinematics
from .layers import own_bands_mm
from .mold import Mold, Section
from .offset import project
from .path import BoolArray, FloatArray, IntArray

#: columns of the map (one per 2° of a round wall)
COLUMNS = 180
#: at most this many rows; never finer than ROW_MIN_MM
MAX_ROWS = 240
ROW_MIN_MM = 1.0
_ARC_SAMPLES = 4096


@dataclass(frozen=True)
class Coverage:
    """The unrolled wall.

    along_mm : shape (m + 1,), column edges, position along the rim's perimeter [mm]
    depth_mm : shape (k + 1,), row edges, depth below the rim [mm]
    passes : shape (k, m), int, brush passes over each cell
    contact_mm : shape (k, m), deepest contact of the cell's passes [mm]; NaN where none
    cell_area_mm2 : shape (k, m), each cell's wall area [mm²]
    layer_depths_mm : shape (L,), the layers' depths [mm]; band_mm : brush diameter [mm]
    corners : per corner a layer goes round without touching: (layer index, from and to along
    the rim's perimeter [mm], its wall area in the layer's own band [mm²])
    banded : shape (k,), rows some layer's brush band reaches
    """

    along_mm: FloatArray
    depth_mm: FloatArray
    passes: IntArray
    contact_mm: FloatArray
    cell_area_mm2: FloatArray
    layer_depths_mm: FloatArray
    band_mm: float
    corners: tuple[tuple[int, float, float, float], ...] = ()
    banded: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    @property
    def uncleaned_mm2(self) -> float:
        """Wall area in the corners the brush cannot reach [mm²]."""
        return float(sum(c[3] for c in self.corners))

    @property
    def gap_mm2(self) -> float:
        """The wall area no pass touched [mm²]: the untouched cells of rows no layer's band
        reaches, and the corners' exact areas (a corner's ends fall inside cells, which the
        map counts as touched)."""
        if not self.corners:
            return float(self.cell_area_mm2[self.passes == 0].sum())
        between = ~self.banded[:, None] & (self.passes == 0)
        return float(self.cell_area_mm2[between].sum()) + self.uncleaned_mm2

    def gaps(self) -> list[tuple[float, float, float]]:
        """Bands of rows with an untouched cell: (from depth, to depth [mm], share of the
        perimeter untouched), merged over neighbouring rows."""
        share = (self.passes == 0).mean(axis=1)
        out: list[tuple[float, float, float]] = []
        for r in np.flatnonzero(share > 0):
            lo, hi = float(self.depth_mm[r]), float(self.depth_mm[r + 1])
            if out and abs(out[-1][1] - lo) < 1e-9:
                a, _, s = out[-1]
                out[-1] = (a, hi, max(s, float(share[r])))
            else:
                out.append((lo, hi, float(share[r])))
        return out


def _arc_share(contour_section: Section, u: FloatArray) -> tuple[FloatArray, float]:
    """(share of the perimeter from u = 0 to each u, in [0, 1); the perimeter [mm])."""
    period = contour_section.period
    grid = np.arange(_ARC_SAMPLES + 1) * (period / _ARC_SAMPLES)
    speed = contour_section.speed(grid)
    cum = np.r_[0.0, np.cumsum((speed[1:] + speed[:-1]) / 2.0 * (period / _ARC_SAMPLES))]
    total = float(cum[-1])
    return np.interp(np.mod(u, period), grid, cum) / total, total


def make_coverage(mold: Mold, brush_diameter_mm: float, press_mm: float, kin: Kinematics,
                  layers: Sequence[tuple[float, FloatArray]],
                  columns: int = COLUMNS, allow_uncleaned: bool = False) -> Coverage:
    """The coverage map of a plan's layers.

    layers : per layer (depth [mm], its contour cycles q, shape (n, 4) [mm, mm, mm, deg]);
    brush_diameter_mm, press_mm : the request's brush [mm]; allow_uncleaned : the request's
    ``cleaning.allow_uncleaned`` (the layers' contours go round the corners, module doc)
    """
    b, o = float(brush_diameter_mm), float(brush_diameter_mm) / 2.0 - float(press_mm)
    height = float(mold.height_mm)
    rows = int(min(MAX_ROWS, max(1, np.ceil(height / ROW_MIN_MM))))
    depth = np.linspace(0.0, height, rows + 1)
    mid = (depth[:-1] + depth[1:]) / 2.0
    passes = np.zeros((rows, columns), dtype=np.int64)
    contact = np.full((rows, columns), np.nan)
    rim_perimeter = _arc_share(mold.section(0.0), np.zeros(1))[1]
    own = own_bands_mm(height, b, [d for d, _ in layers])
    corners: list[tuple[int, float, float, float]] = []
    banded = np.zeros(rows, dtype=bool)
    for i, (d, q) in enumerate(layers):
        contour = make_brush_contour(mold, float(d), o, allow_uncleaned)
        p, _ = kin.fk(q)
        u, _ = project(contour, p[:, :2])
        toward_wall = np.einsum("ij,ij->i", p[:, :2] - contour.point(u), contour.normal(u))
        share, _ = _arc_share(contour.section, u)
        col = np.minimum((share * columns).astype(np.int64), columns - 1)
        shallowest = np.full(columns, np.inf)
        on = contour.cleaned(u)
        np.minimum.at(shallowest, col[on], float(press_mm) + toward_wall[on])
        for t in contour.corners():
            ends, _ = _arc_share(contour.section, np.array([t.u_from, t.u_to]))
            corners.append((i, float(ends[0] * rim_perimeter), float(ends[1] * rim_perimeter),
                            float(t.wall_mm * own[i])))
        touched = np.isfinite(shallowest)
        band = (mid >= d - b / 2.0) & (mid <= d + b / 2.0)
        banded |= band
        passes[np.ix_(band, touched)] += 1
        here = contact[np.ix_(band, touched)]
        contact[np.ix_(band, touched)] = np.fmax(here, shallowest[touched][None, :])
    perimeters = (np.full(rows, rim_perimeter) if mold.taper_mm == 0 else
                  np.array([_arc_share(mold.section(float(m)), np.zeros(1))[1] for m in mid]))
    area = (perimeters / columns * np.diff(depth))[:, None] * np.ones((1, columns))
    along = np.linspace(0.0, rim_perimeter, columns + 1)
    return Coverage(along, depth, passes, contact, area,
                    np.array([float(d) for d, _ in layers]), b, tuple(corners), banded)
