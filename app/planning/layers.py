"""Cleaning layers: depths below the rim and the traversal direction of each layer.

Placement from ``layer_pitch_mm`` (brush diameter ``b``, mold height ``H``):

* ``H > b``: the first layer at depth ``b/2`` (the brush band touches the rim), the last at
  ``H − b/2`` (the band touches the bottom), evenly spaced at the LARGEST pitch ≤ the requested
  one: ``m = ceil((H − b)/pitch)`` intervals, actual pitch ``(H − b)/m``.
* ``H ≤ b``: a single layer at ``H/2``.

An explicit ``depths_mm`` list (strictly increasing, 0 ≤ d ≤ H) takes precedence over the pitch.
A pitch, or a gap between consecutive explicit depths, larger than the brush diameter (the band
one pass covers) would leave an uncleaned band and is refused.

Direction (machine X-Y axes, seen as the polar angle ``atan2(y − cy, x − cx)`` about the mold
centre): ``+1`` = "ccw" = increasing polar angle, ``−1`` = "cw". NOTE: X, Y, Z (Z pointing down
into the mold) is right-handed with the paper's Table 1, so "ccw" here looks clockwise to someone
standing above the mold looking down. "alternate" (default) = ccw, cw, ccw, … so the C axis
winds +360° and −360° alternately and never has to unwind.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Literal, TypeAlias, get_args

import numpy as np
from numpy.typing import ArrayLike

from .errors import InvalidRequest
from .path import FloatArray, IntArray

#: the traversal directions (module doc): the type of a direction's name, and its values in order
Direction: TypeAlias = Literal["alternate", "ccw", "cw"]
DIRECTIONS: tuple[Direction, ...] = get_args(Direction)
_TOL = 1e-9


@dataclass(frozen=True)
class Layers:
    """depths_mm : shape (m,), below the rim [mm], increasing; directions : shape (m,), int,
    +1 ccw / −1 cw; pitch_mm : spacing actually used (None for an explicit list or one layer)."""

    depths_mm: FloatArray
    directions: IntArray
    pitch_mm: float | None

    def __len__(self) -> int:
        return int(self.depths_mm.size)


#: more layers than this is not a cleaning job but a typo (explicit lists are capped the same)
MAX_LAYERS = 10_000


def _pitch_depths(height: float, brush: float, pitch: float) -> tuple[FloatArray, float | None]:
    if pitch <= 0:
        raise InvalidRequest(f"layer_pitch_mm must be > 0, got {pitch}", field="cleaning.layer_pitch_mm")
    if pitch > brush + _TOL:
        raise InvalidRequest(f"layer_pitch_mm {pitch:g} exceeds the brush diameter {brush:g} mm "
                             f"(the band one pass covers): bands would be left uncleaned",
                             field="cleaning.layer_pitch_mm")
    span = height - brush
    if span <= 0:
        return np.array([height / 2.0]), None
    ratio = span / pitch
    if not ratio < MAX_LAYERS:
        raise InvalidRequest(f"layer_pitch_mm {pitch:g} gives more than {MAX_LAYERS} layers for "
                             f"a {height:g} mm mold", field="cleaning.layer_pitch_mm")
    m = max(int(np.ceil(ratio - _TOL)), 1)
    return brush / 2.0 + span * np.arange(m + 1) / m, span / m


def _explicit_depths(height: float, brush: float, depths: ArrayLike) -> FloatArray:
    d = np.asarray(depths, dtype=float).ravel()
    if d.size == 0:
        raise InvalidRequest("depths_mm must not be empty", field="cleaning.depths_mm")
    if np.any(d < 0) or np.any(d > height):
        raise InvalidRequest(f"every depth must lie in [0, height_mm = {height:g}]", field="cleaning.depths_mm")
    gaps = np.diff(d)
    if np.any(gaps <= 0):
        raise InvalidRequest("depths_mm must be strictly increasing", field="cleaning.depths_mm")
    if gaps.size and gaps.max() > brush + _TOL:
        i = int(np.argmax(gaps))
        raise InvalidRequest(f"gap {gaps[i]:g} mm between depths {d[i]:g} and {d[i + 1]:g} exceeds "
                             f"the brush diameter {brush:g} mm", field="cleaning.depths_mm")
    return d


def make_layers(height_mm: float, brush_diameter_mm: float, *, layer_pitch_mm: float | None = None,
                depths_mm: ArrayLike | None = None, direction: str = "alternate") -> Layers:
    """Layer depths [mm below the rim] and directions (see module doc for the rules)."""
    if direction not in DIRECTIONS:
        raise InvalidRequest(f"direction must be one of {DIRECTIONS}, got {direction!r}",
                             field="cleaning.direction")
    if depths_mm is not None:
        d, pitch = _explicit_depths(height_mm, brush_diameter_mm, depths_mm), None
    elif layer_pitch_mm is not None:
        d, pitch = _pitch_depths(height_mm, brush_diameter_mm, float(layer_pitch_mm))
    else:
        raise InvalidRequest("give layer_pitch_mm or depths_mm", field="cleaning.layer_pitch_mm")
    if direction == "alternate":
        dirs = np.where(np.arange(d.size) % 2 == 0, 1, -1)
    else:
        dirs = np.full(d.size, 1 if direction == "ccw" else -1)
    return Layers(d, dirs.astype(int), pitch)


def own_bands_mm(height_mm: float, brush_diameter_mm: float, depths_mm: ArrayLike) -> FloatArray:
    """The height of wall each layer alone answers for, shape (m,) [mm]: its brush band
    ``[d − b/2, d + b/2]`` inside the mold, cut where it meets a neighbour's half-way. The bands
    add up to the wall the layers cover, each part counted once."""
    d = np.asarray(depths_mm, dtype=float)
    half = brush_diameter_mm / 2.0
    mids = (d[1:] + d[:-1]) / 2.0
    top = np.maximum.reduce([d - half, np.r_[0.0, mids], np.zeros(d.size)])
    bottom = np.minimum.reduce([d + half, np.r_[mids, height_mm], np.full(d.size, height_mm)])
    out: FloatArray = np.maximum(bottom - top, 0.0)
    return out
