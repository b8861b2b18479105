"""``/placement``: touch points taught with the brush, and the mold's real placement fitted to
them (:mod:`app.planning.placement`), planned from in one step.

A touch records where the brush centre is — the drives' actual position turned into machine
millimetres, or a ``position_mm`` given by an integrator's own probe — as a ``wall`` touch (the
brush against the wall, pressed as the recipe presses it: its ``press_mm``, 0 = just touching)
or a ``rim`` touch (resting on the rim). A fit needs one wall touch more than its unknowns
(centre and rotation: 4; a round mold's centre: 3), so that a bad touch shows in the
residuals. The fit takes a
recipe (its mold, and the brush last recorded by ``POST /brush/change`` or else the recipe's)
or a mold with a brush diameter, and fits its centre and rotation (a round mold: the centre).
A fit whose worst touch is farther from the fitted wall than ``[placement] max_residual_mm``
is refused naming that touch.
"""
from __future__ import annotations

from typing import Annotated, Any, Literal

import numpy as np
from fastapi import APIRouter, Depends, Request, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field, TypeAdapter, ValidationError

from ..auth.tokens import Principal
from ..jobs.errors import NotReady
from ..planning.errors import InvalidRequest
from ..planning.mold import make_mold
from ..planning.placement import fit_placement
from ..schemas import COORD_MM
from ..schemas import Mold as MoldModel
from .deps import Context, audited, get_ctx, operator, viewer
from .errors import error_responses
from .recipes import Placement as RecipePlacement
from .recipes import RecipePlan, plan_recipe
from .responses import Answer, Number

router = APIRouter(tags=["placement"])


#: a coordinate in machine mm: finite, within the request's bound (``schemas.COORD_MM``)
Coord = Annotated[float, Field(ge=-COORD_MM, le=COORD_MM, allow_inf_nan=False)]


class TouchRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"kind": "wall"}, {"kind": "rim"}, {"kind": "wall", "position_mm": [1460.0, 900.0, 620.0]}]})

    kind: Literal["wall", "rim"] = "wall"
    position_mm: list[Coord] | None = Field(
        None, min_length=3, max_length=3,
        description="the brush centre [x, y, z] in machine mm; default: where the drives are")


class Touch(Answer):
    id: int
    at: Number
    by: str
    kind: str
    x_mm: Number
    y_mm: Number
    z_mm: Number


class TouchList(Answer):
    items: list[Touch]


class FitRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False, json_schema_extra={"examples": [
        {"recipe_id": "r-3f9c0a1b2d4e"}, {"recipe_id": "r-3f9c0a1b2d4e", "plan": True}]})

    recipe_id: str | None = Field(None, description="fit this recipe's mold (latest version)")
    mold: dict[str, Any] | None = Field(None, description="or this mold (the `mold` of a plan "
                                                          "request)")
    brush_diameter_mm: float | None = Field(None, gt=0, le=2000, allow_inf_nan=False,
                                            description="with `mold`: the brush that touched")
    plan: bool = Field(False, description="also plan the recipe at the fitted placement")


class FittedTouch(Touch):
    residual_mm: Number = Field(description="signed distance to the fitted wall (positive: "
                                            "into the steel) or, on the rim, to its height")


class Fit(Answer):
    center_mm: list[Number]
    rotation_deg: Number | None = Field(description="the fitted rotation (a plum's phase_deg, a "
                                                    "rectangle's rotation_deg); null: round")
    rim_z_mm: Number | None = Field(description="from the rim touches; null: none")
    worst_mm: Number
    max_residual_mm: Number = Field(description="[placement] max_residual_mm")
    points: list[FittedTouch]
    placement: dict[str, Any] = Field(description="the body's `placement` for "
                                                  "POST /recipes/{id}/plan")
    plan: dict[str, Any] | None = Field(None, description="with `plan`: the new plan "
                                                          "(id, summary, recipe)")


def _actual_mm(ctx: Context) -> list[float]:
    unref = ctx.hardware.unreferenced()
    if unref:
        raise NotReady(f"axes {' '.join(a.upper() for a in unref)} not referenced: home them "
                       "before teaching where the brush is", field="position_mm")
    q = ctx.hardware.actual_positions() / np.asarray(ctx.machine.pulses_per_unit, float)
    p, _ = ctx.machine.kinematics.fk(q[None, :])
    return [float(v) for v in p[0]]


@router.post("/placement/points", status_code=201, response_model=Touch,
             responses=error_responses(400, 401, 403, 409, 413, 422, 503, 507),
             summary="record a touch point: where the brush centre is (or the given position)")
def add_point(body: TouchRequest | None = None, ctx: Context = Depends(get_ctx),
              who: Principal = Depends(operator)) -> dict:
    body = body or TouchRequest()

    def add() -> dict:
        xyz = body.position_mm if body.position_mm is not None else _actual_mm(ctx)
        return ctx.storage.add_touch(body.kind, (xyz[0], xyz[1], xyz[2]), who.name)
    return audited(ctx, who, "placement.point", body.kind, body.model_dump(), add)


@router.get("/placement/points", response_model=TouchList, responses=error_responses(401, 403),
            summary="the touch points taught, in order")
def list_points(ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict:
    return {"items": ctx.storage.touches()}


@router.delete("/placement/points", status_code=204, responses=error_responses(401, 403),
               summary="clear the touch points")
def clear_points(ctx: Context = Depends(get_ctx), who: Principal = Depends(operator)) -> Response:
    audited(ctx, who, "placement.clear", "", None, ctx.storage.clear_touches)
    return Response(status_code=204)


def _mold_and_brush(ctx: Context, body: FitRequest) -> tuple[Any, float, bool]:
    """(the mold, the brush centre's distance from the wall it touches: radius − press, whether
    the recipe goes round the corners its brush cannot reach)."""
    if (body.recipe_id is None) == (body.mold is None):
        raise InvalidRequest("give exactly one of recipe_id and mold", field="recipe_id")
    if body.recipe_id is not None:
        from .recipes import _recipe

        request = _recipe(ctx, body.recipe_id)["request"]
        clean = request["cleaning"]
        mold, brush = request["mold"], float(clean["brush_diameter_mm"])
        changes = ctx.storage.brush_changes(1)
        if changes:
            brush = float(changes[0]["diameter_mm"])
        press, allow = float(clean.get("press_mm") or 0.0), bool(clean.get("allow_uncleaned"))
    else:
        if body.brush_diameter_mm is None:
            raise InvalidRequest("with a mold, give the brush_diameter_mm that touched",
                                 field="brush_diameter_mm")
        mold, brush, press, allow = body.mold, body.brush_diameter_mm, 0.0, False
        if body.plan:
            raise InvalidRequest("plan needs a recipe_id", field="plan")
    try:
        m = TypeAdapter(MoldModel).validate_python(mold).model_dump()
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(x) for x in first["loc"])
        raise InvalidRequest(f"not a mold: {where}: {first['msg']}",
                             field=f"mold.{where}" if where else "mold") from None
    common = {k: m.pop(k) for k in ("height_mm", "taper_mm", "center_mm", "rim_z_mm")}
    return make_mold(m.pop("shape"), **common, **m), brush / 2.0 - press, allow


@router.post("/placement/fit", response_model=Fit,
             responses=error_responses(400, 401, 403, 404, 413, 422, 503, 507),
             summary="fit the mold's centre (and a plum's rotation) to the touch points")
async def fit(http: Request, body: FitRequest, ctx: Context = Depends(get_ctx),
              who: Principal = Depends(operator)) -> dict:
    mold, offset, allow = _mold_and_brush(ctx, body)
    points = ctx.storage.touches()
    wall = [p for p in points if p["kind"] == "wall"]
    rim = [p for p in points if p["kind"] == "rim"]
    xyz = lambda rows: np.array([[p["x_mm"], p["y_mm"], p["z_mm"]] for p in rows])  # noqa: E731
    found = await run_in_threadpool(fit_placement, mold, offset, xyz(wall).reshape(-1, 3),
                                    xyz(rim).reshape(-1, 3), allow)
    limit = ctx.settings.placement.max_residual_mm
    fitted = ([{**p, "residual_mm": round(float(r), 4)} for p, r in zip(wall, found.residuals_mm)]
              + [{**p, "residual_mm": round(float(r), 4)}
                 for p, r in zip(rim, found.rim_residuals_mm)])
    kind, i, worst = found.worst
    if worst > limit:
        bad = (wall if kind == "wall" else rim)[i]
        at = points.index(bad)
        raise InvalidRequest(
            f"touch {at + 1} ({kind}, at ({bad['x_mm']:.1f}, {bad['y_mm']:.1f}, "
            f"{bad['z_mm']:.1f}) mm) is {worst:.2f} mm from the fitted "
            f"{'wall' if kind == 'wall' else 'rim'}, more than [placement] max_residual_mm "
            f"{limit:g}: touch that place again (DELETE /placement/points clears them), or "
            "check that the recipe is this mold", field=f"points[{at}]")
    place: dict[str, Any] = {"center_mm": [round(float(v), 4) for v in found.center_mm]}
    if found.rotation_deg is not None:
        place["rotation_deg"] = round(found.rotation_deg, 4)
    if found.rim_z_mm is not None:
        place["rim_z_mm"] = round(found.rim_z_mm, 4)
    out: dict[str, Any] = {
        "center_mm": place["center_mm"], "rotation_deg": place.get("rotation_deg"),
        "rim_z_mm": place.get("rim_z_mm"), "worst_mm": round(worst, 4), "max_residual_mm": limit,
        "points": fitted, "placement": place}
    if body.plan and body.recipe_id is not None:
        import json

        made = await plan_recipe(http, body.recipe_id,
                                 RecipePlan(placement=RecipePlacement(**place)), ctx, who)
        out["plan"] = json.loads(bytes(made.body)) if made.status_code == 201 else None
    return out
