"""The answers of the plan routes as pydantic models: a plan's summary with its layers, limits
and travel, the plan list and record, a new plan, and the trajectory, waypoint and brush-path
views, on the vocabulary of :mod:`app.api.responses` (:data:`~app.api.responses.Number`,
extra keys allowed, optional keys absent rather than ``null``).

The large answers (a plan's trajectory, path, waypoints, a new plan) are built as JSON bytes by
their routes and returned as a ``Response``: there the model documents the body and is not run.
"""
from __future__ import annotations

from typing import Any, Literal

from pydantic import Field

from .responses import Answer, AxisValues, Coded, Number, Omittable, RecipeRef


class FacingSummary(Answer):
    max_deg: Number = Field(description="the worst angle between the brush's facing and the "
                                        "wall normal where the brush is, over the layer's cycles")
    rms_deg: Number
    at_path_mm: Number = Field(description="where the worst is: brush-centre path length from "
                                           "the layer's start")
    at_xy_mm: list[Number] = Field(description="where the worst is: brush centre (x, y)")


class LayerSummary(Answer):
    index: int
    depth_mm: Number
    z_mm: Number
    direction: Literal["ccw", "cw"]
    waypoints: int
    first_cycle: int
    end_cycle: int
    duration_s: Number
    path_length_mm: Number
    max_v: AxisValues
    max_a: AxisValues
    max_j: AxisValues
    max_deviation_mm: Number
    rms_deviation_mm: Number
    waypoint_error_mm: Number | None
    binding: str = Field(description="the axis whose limit sets the pace")
    binding_shares: dict[str, Any]
    facing: Omittable[FacingSummary] = None
    uncleaned_wall_mm: Omittable[Number] = Field(
        None, description="wall length of this layer's section the brush goes round without "
                          "touching (cleaning.allow_uncleaned; 0: it touches all of it)")
    uncleaned_mm2: Omittable[Number] = Field(
        None, description="that length times the height of wall this layer alone answers for")


class Limits(Answer):
    v_max: AxisValues
    a_max: AxisValues
    j_max: dict[str, Number | None] = Field(description="null: no jerk limit")


class Travel(Answer):
    center_mm: list[Number]
    safe_z_mm: Number


class PlanSummary(Answer):
    """What the planner reports about a plan. The planner writes every key; a plan registered
    from an older plan directory may lack some (``= None``: optional, not nullable)."""
    n_layers: Omittable[int] = None
    n_cycles: Omittable[int] = None
    cycle_s: Omittable[Number] = None
    duration_s: Omittable[Number] = None
    phase_durations_s: Omittable[dict[str, Number]] = None
    phases: Omittable[list[str]] = None
    axes: Omittable[list[str]] = None
    interpolation: Omittable[str] = None
    direction: Omittable[str] = None
    brush_offset_mm: Omittable[Number] = None
    layer_pitch_mm: Number | None = None
    path_length_mm: Omittable[Number] = None
    contour_length_mm: Omittable[Number] = None
    max_v: Omittable[AxisValues] = None
    max_a: Omittable[AxisValues] = None
    max_j: Omittable[AxisValues] = None
    limits: Omittable[Limits] = None
    q_min: Omittable[AxisValues] = None
    q_max: Omittable[AxisValues] = None
    max_deviation_mm: Omittable[Number] = None
    max_facing_error_deg: Omittable[Number] = Field(
        None, description="the worst facing error of any layer's cycle")
    facing_bound_deg: Omittable[Number] = Field(
        None, description="the facing error allowed on any cycle: cleaning.max_facing_error_deg,"
                          " at least 1° between waypoints")
    uncleaned_mm2: Omittable[Number] = Field(
        None, description="wall area in corners the brush cannot reach, over all layers "
                          "(cleaning.allow_uncleaned; 0: none)")
    travel: Omittable[Travel] = None
    pulses_per_unit: Omittable[AxisValues] = None
    layers: Omittable[list[LayerSummary]] = None
    warnings: Omittable[list[str]] = None
    warning_codes: Omittable[list[Coded]] = Field(
        None, description="each warning as a code of the reason table and its values")


class PlanBrief(Answer):
    id: str
    created_at: Number
    shape: str | None = Field(description="the mold's shape; null when the request is unknown")
    machine_hash: str
    summary: PlanSummary = Field(description="n_layers, n_cycles, duration_s, cycle_s and "
                                             "interpolation of the summary")
    recipe: Omittable[RecipeRef] = Field(None, description="the recipe version it was planned "
                                                           "from; absent: planned from a request")


class PlanList(Answer):
    items: list[PlanBrief]


class PlanCreated(Answer):
    id: str
    summary: PlanSummary
    recipe: Omittable[RecipeRef] = None


class PlanRecord(Answer):
    id: str
    created_at: Number
    recipe: Omittable[RecipeRef] = None
    machine_hash: str = Field(description="hash of the machine config it was planned for")
    request: dict[str, Any] = Field(description="the plan request as given")
    summary: PlanSummary
    matches_machine: bool = Field(description="planned for this service's machine config")


class Trajectory(Answer):
    columns: list[str]
    rows: list[list[Number | str]] = Field(description="one row per servo cycle, in the "
                                                       "order of columns")


class WaypointLayer(Answer):
    layer: int
    points: list[list[Number]] = Field(description="[x_mm, y_mm, z_mm] per waypoint")


class Waypoints(Answer):
    columns: list[str]
    layers: list[WaypointLayer]


class BrushPath(Answer):
    cycle_s: Number
    n_cycles: int
    every: int = Field(description="every N-th cycle is a row (the last cycle always is)")
    layer_cycles: list[list[int]] = Field(description="[first, end) cycle per layer")
    columns: list[str]
    rows: list[list[Number]] = Field(description="[cycle, layer, x_mm, y_mm, z_mm]")


class CoverageGap(Answer):
    from_depth_mm: Number
    to_depth_mm: Number
    share: Number = Field(description="the largest share of the perimeter untouched in the band")


class CoverageCorner(Answer):
    layer: int
    from_mm: Number = Field(description="where the brush leaves the wall, along the rim's "
                                        "perimeter [mm]")
    to_mm: Number = Field(description="where it meets the wall again (below from_mm where the "
                                      "corner spans the perimeter's origin) [mm]")
    area_mm2: Number = Field(description="the corner's wall area in the layer's own band")


class CoverageMap(Answer):
    """The wall unrolled (columns along the wall, rows by depth below the rim)."""
    along_mm: list[Number] = Field(description="column edges along the rim's perimeter [mm]")
    depth_mm: list[Number] = Field(description="row edges, depth below the rim [mm]")
    passes: list[list[int]] = Field(description="brush passes per cell, [row][column]")
    contact_mm: list[list[Number | None]] = Field(
        description="per cell the deepest contact of its passes: press plus how much nearer "
                    "the wall the brush centre ran than its ideal path [mm]; null: no pass")
    gap_mm2: Number = Field(description="wall area no pass touched")
    gaps: list[CoverageGap]
    uncleaned_mm2: Omittable[Number] = Field(
        None, description="wall area in the corners the brush cannot reach "
                          "(cleaning.allow_uncleaned); part of gap_mm2")
    corners: Omittable[list[CoverageCorner]] = Field(
        None, description="each corner a layer goes round without touching the wall")
    layer_depths_mm: list[Number]
    brush_diameter_mm: Number
