"""``/production`` (the shift report) and ``/brush`` (its life, and recording a change):
:mod:`app.jobs.production` makes both from the service database."""
from __future__ import annotations

import time
from typing import Any

from fastapi import APIRouter, Depends, Query
from pydantic import BaseModel, ConfigDict, Field

from ..auth.tokens import Principal
from ..jobs.production import MAX_DAYS, brush_life, make_report
from ..jobs.states import ACTIVE
from .deps import Context, audited, get_ctx, operator, viewer
from .errors import error_responses
from .responses import Answer, Number, RecipeRef

router = APIRouter(tags=["production"])


class RecipeShare(Answer):
    recipe: RecipeRef | None = Field(description="null: planned from a request, not a recipe")
    molds: int
    mean_cycle_s: Number = Field(description="first running → completed, holds included")
    worst_cycle_s: Number
    cycle_s: list[Number]


class ShiftReport(Answer):
    day: str = Field(description="the local day the shift begins on, YYYY-MM-DD")
    shift: int = Field(description="1 = the day's first shift ([production] shift_starts)")
    start: Number
    end: Number
    molds: int = Field(description="jobs completed in the shift")
    recipes: list[RecipeShare]
    faults: int
    state_s: dict[str, Number] = Field(description="seconds jobs spent in each state")


class DayReport(Answer):
    day: str
    molds: int
    recipes: list[RecipeShare]
    faults: int
    state_s: dict[str, Number]


class BrushLife(Answer):
    since: Number | None = Field(description="the last recorded change; null: none recorded")
    diameter_mm: Number | None = Field(description="measured on the brush at its change")
    changed_by: str | None
    hours: Number = Field(description="contour time of the layers finished since [h]")
    contact_m: Number = Field(description="contour length of those layers [m]")
    layers: int
    replace_after_h: Number = Field(description="[brush] replace_after_h")
    replace_due: bool
    changes: list[dict[str, Any]] = Field(description="the latest changes: at, by, diameter_mm")


class Production(Answer):
    shift_starts: list[str]
    shifts: list[ShiftReport]
    days: list[DayReport]
    brush: BrushLife


class BrushChange(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={
        "examples": [{"diameter_mm": 79.4}]})

    diameter_mm: float = Field(gt=0, le=2000, allow_inf_nan=False, description="measured on the new brush [mm]; "
                                                          "plans from recipes use it")


def current_brush(ctx: Context) -> dict[str, Any]:
    """The brush's life now (:func:`app.jobs.production.brush_life`) and its latest changes."""
    changes = ctx.storage.brush_changes()
    last = changes[0] if changes else None
    layers = ctx.storage.finished_layers(last["at"] if last else 0.0)
    return {**brush_life(layers, last, ctx.settings.brush.replace_after_h), "changes": changes}


@router.get("/production", response_model=Production, responses=error_responses(401, 403, 422),
            summary="molds cleaned per recipe per shift and per day, cycle times, faults, "
                    "time in each job state; the brush's life")
def get_production(days: int = Query(7, ge=1, le=MAX_DAYS),
                   ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict:
    now = time.time()
    starts = ctx.settings.production.shift_starts
    rows = ctx.storage.production_rows(now - (days + 1) * 86_400.0, [s.value for s in ACTIVE])
    return {"shift_starts": starts, **make_report(rows, now=now, days=days, shift_starts=starts),
            "brush": current_brush(ctx)}


@router.get("/brush", response_model=BrushLife, responses=error_responses(401, 403),
            summary="the brush's hours and contact distance since its last change")
def get_brush(ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict:
    return current_brush(ctx)


@router.post("/brush/change", response_model=BrushLife,
             responses=error_responses(400, 401, 403, 413, 422, 507),
             summary="record a new brush and its measured diameter")
def change_brush(body: BrushChange, ctx: Context = Depends(get_ctx),
                 who: Principal = Depends(operator)) -> dict:
    def change() -> dict:
        ctx.storage.add_brush_change(body.diameter_mm, who.name)
        return current_brush(ctx)
    return audited(ctx, who, "brush.change", f"{body.diameter_mm:g}", body.model_dump(), change)
