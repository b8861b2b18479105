"""The plan request (the body of ``POST /api/v1/plans`` and the file of ``moldclean plan``).

One pydantic model validates the whole request at the door, naming the field and the rule;
:meth:`PlanRequest.to_job` hands the planning core plain value objects it can trust.
Unknown fields are rejected (``extra="forbid"``): a misspelt key must not be silently ignored.
"""
from __future__ import annotations

from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field, Strict, model_validator

from .config.validation import DISCRIMINATOR_TAGS
from .planning.facing import MAX_FACING_ERROR_DEG
from .planning.layers import Direction
from .planning.mold import SHAPES
from .planning.spline import InterpolationMethod

#: waypoints per layer when neither waypoints_per_layer nor tolerance_mm is given
DEFAULT_WAYPOINTS = 120


#: numbers at the door: a JSON number only (a string "6" or true is refused, not coerced);
#: NaN and ±Infinity are refused by ``allow_inf_nan=False`` on every model
Num = Annotated[float, Strict()]
Int = Annotated[int, Strict()]
#: machine-frame coordinates and sizes are bounded by any real gantry: ±10 m
COORD_MM = 10_000.0


class _Strict(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True, allow_inf_nan=False)


class _MoldCommon(_Strict):
    height_mm: Num = Field(gt=0, le=10_000, description="rim to bottom [mm]")
    taper_mm: Num = Field(0.0, ge=-1000, le=1000,
                          description="shrink of the half-size from rim to bottom [mm]")
    center_mm: tuple[Annotated[Num, Field(ge=-COORD_MM, le=COORD_MM)],
                     Annotated[Num, Field(ge=-COORD_MM, le=COORD_MM)]] = Field(
        description="mold axis in the machine frame [mm]")
    rim_z_mm: Num = Field(ge=-COORD_MM, le=COORD_MM,
                          description="machine Z of the rim (Z points down) [mm]")


class PlumBlossomMold(_MoldCommon):
    shape: Literal["plum_blossom"]
    petals: Int = Field(ge=2, le=64)
    r0_mm: Num = Field(gt=0, le=5000)
    amplitude_mm: Num = Field(ge=0, le=5000)
    phase_deg: Num = Field(0.0, ge=-360, le=360)

    @model_validator(mode="after")
    def _check(self) -> PlumBlossomMold:
        if self.amplitude_mm >= self.r0_mm:
            raise ValueError(f"amplitude_mm: {self.amplitude_mm} must be < r0_mm {self.r0_mm}")
        if self.r0_mm - self.taper_mm <= self.amplitude_mm:
            raise ValueError(f"taper_mm: {self.taper_mm} leaves r0 − taper ≤ amplitude_mm at "
                             "the bottom: the section would vanish")
        return self


class RoundMold(_MoldCommon):
    shape: Literal["round"]
    r0_mm: Num = Field(gt=0, le=5000)

    @model_validator(mode="after")
    def _check(self) -> RoundMold:
        if self.taper_mm >= self.r0_mm:
            raise ValueError(f"taper_mm: {self.taper_mm} must be < r0_mm {self.r0_mm}")
        return self


class RoundedRectangleMold(_MoldCommon):
    shape: Literal["rounded_rectangle"]
    width_mm: Num = Field(gt=0, le=10_000, description="size along machine X [mm]")
    depth_mm: Num = Field(gt=0, le=10_000, description="size along machine Y [mm]")
    corner_radius_mm: Num = Field(ge=0, le=5000)
    rotation_deg: Num = Field(0.0, ge=-180, le=180,
                              description="turned ccw about the mold axis: the width lies along "
                                          "this angle from machine X [deg]")

    @model_validator(mode="after")
    def _check(self) -> RoundedRectangleMold:
        half = min(self.width_mm, self.depth_mm) / 2
        if self.corner_radius_mm > half:
            raise ValueError(f"corner_radius_mm: {self.corner_radius_mm} must be ≤ half the "
                             f"smaller side {half}")
        if half - self.taper_mm < self.corner_radius_mm:
            raise ValueError(f"taper_mm: {self.taper_mm} makes the bottom section smaller than "
                             "its corner radius")
        return self


DISCRIMINATOR_TAGS.update(SHAPES)

Mold = Annotated[PlumBlossomMold | RoundMold | RoundedRectangleMold,
                 Field(discriminator="shape")]


class Cleaning(_Strict):
    brush_diameter_mm: Num = Field(gt=0, le=2000)
    press_mm: Num = Field(0.0, ge=0, le=1000,
                          description="how far the brush is pressed into the wall")
    layer_pitch_mm: Num | None = Field(None, ge=0.1, le=10_000)
    depths_mm: list[Annotated[Num, Field(ge=0, le=10_000)]] | None = Field(
        None, min_length=1, max_length=10_000)
    interpolation: InterpolationMethod = "improved_bspline"
    waypoints_per_layer: Int | None = Field(None, ge=6, le=5000)
    tolerance_mm: Num | None = Field(None, ge=0.001, le=100)
    feed_mm_s: Num | None = Field(None, gt=0, le=100_000,
                                  description="tangential feed cap; null = none")
    direction: Direction = "alternate"
    max_facing_error_deg: Num = Field(
        0.0, ge=0, le=MAX_FACING_ERROR_DEG, description="how far the brush may turn away from the wall normal "
        "where the normal would leave the C axis's range (0: exact facing at every waypoint, "
        "within 1° between them)")
    allow_uncleaned: bool = Field(
        False, description="plan a brush too large for a concave corner anyway: it goes round "
        "the corner and leaves it uncleaned (the summary's uncleaned_mm2 and the coverage map "
        "give the area); false: such a plan is refused")

    @model_validator(mode="after")
    def _check(self) -> Cleaning:
        if self.press_mm >= self.brush_diameter_mm / 2:
            raise ValueError(f"press_mm: {self.press_mm} must be < half the brush diameter "
                             f"{self.brush_diameter_mm / 2}")
        if (self.layer_pitch_mm is None) == (self.depths_mm is None):
            raise ValueError("layer_pitch_mm: give exactly one of layer_pitch_mm and depths_mm")
        if self.waypoints_per_layer is not None and self.tolerance_mm is not None:
            raise ValueError("tolerance_mm: give at most one of waypoints_per_layer and tolerance_mm")
        return self


class PlanRequest(_Strict):
    """The planner's request JSON."""

    model_config = ConfigDict(extra="forbid", frozen=True, json_schema_extra={"examples": [{
        "mold": {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
                 "height_mm": 1800, "taper_mm": 0, "center_mm": [1000, 900], "rim_z_mm": 500},
        "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                     "depths_mm": None, "interpolation": "improved_bspline",
                     "waypoints_per_layer": 120, "tolerance_mm": None, "feed_mm_s": 200,
                     "direction": "alternate"}}]})

    mold: Mold
    cleaning: Cleaning

    def to_job(self):
        """The planning core's :class:`~app.planning.plan.CleaningJob` (trusted from here on)."""
        from .planning.mold import make_mold
        from .planning.plan import CleaningJob

        m = self.mold.model_dump()
        common = {k: m.pop(k) for k in ("height_mm", "taper_mm", "center_mm", "rim_z_mm")}
        mold = make_mold(m.pop("shape"), **common, **m)
        c = self.cleaning
        n = c.waypoints_per_layer
        if n is None and c.tolerance_mm is None:
            n = DEFAULT_WAYPOINTS
        return CleaningJob(mold=mold, brush_diameter_mm=c.brush_diameter_mm,
                           press_mm=c.press_mm, layer_pitch_mm=c.layer_pitch_mm,
                           depths_mm=None if c.depths_mm is None else tuple(c.depths_mm),
                           interpolation=c.interpolation, waypoints_per_layer=n,
                           tolerance_mm=c.tolerance_mm, feed_mm_s=c.feed_mm_s,
                           direction=c.direction,
                           max_facing_error_deg=c.max_facing_error_deg,
                           allow_uncleaned=c.allow_uncleaned)
