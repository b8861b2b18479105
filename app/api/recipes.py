"""``/recipes``: named mold recipes with versions (:mod:`app.storage.recipes`), their export
and import as JSON files, and planning from one.

A recipe's ``request`` is the body ``POST /plans`` takes, validated the same way (a bad field
is named ``request.…``). Every change is audited (``recipe.create``, ``recipe.edit``,
``recipe.delete``, ``recipe.import``); an edit adds a version and never changes one, so a plan
keeps the recipe version it was made from (its record's ``recipe``: id, name, version).
"""
from __future__ import annotations

import json
import re
import sqlite3
import time
from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Query, Request, Response
from pydantic import BaseModel, ConfigDict, Field, field_validator

from ..auth.tokens import Principal
from ..jobs.errors import NotFound, quoted_id
from ..planning.errors import InvalidRequest
from ..planning.mold import ROTATION_KEY
from ..schemas import COORD_MM, PlanRequest
from ..storage.database import new_id
from ..storage.recipes import SEEDS
from .deps import Context, audited, get_ctx, operator, viewer
from .errors import error_responses
from .plan_responses import PlanCreated
from .plans import plan_request
from .responses import Answer, Number

router = APIRouter(tags=["recipes"])
#: the export file's format marker and version
EXPORT_FORMAT = "moldclean-recipe"
EXPORT_VERSION = 1
NAME_MAX = 80
NOTE_MAX = 2000


class _Named(BaseModel):
    model_config = ConfigDict(extra="forbid")

    @field_validator("name", check_fields=False)
    @classmethod
    def _name(cls, v: str | None) -> str | None:
        if v is not None and not v.strip():
            raise ValueError("a recipe's name must not be blank")
        return None if v is None else v.strip()


class NewRecipe(_Named):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [{
        "name": "Plum blossom 6 × 500", "note": "the paper's mold",
        "request": SEEDS[0][2]}]})

    name: str = Field(min_length=1, max_length=NAME_MAX)
    note: str = Field("", max_length=NOTE_MAX)
    request: PlanRequest


class RecipeEdit(_Named):
    name: str | None = Field(None, min_length=1, max_length=NAME_MAX)
    note: str | None = Field(None, max_length=NOTE_MAX)
    request: PlanRequest | None = None


class RecipeFile(_Named):
    """An exported recipe (``GET /recipes/{id}/export``), or just its name, note and request."""
    model_config = ConfigDict(extra="ignore")

    format: str = Field(EXPORT_FORMAT, description=f"{EXPORT_FORMAT!r}")
    format_version: int = Field(EXPORT_VERSION, ge=1,
                                description=f"at most {EXPORT_VERSION}, this service's")
    name: str = Field(min_length=1, max_length=NAME_MAX)
    note: str | None = Field(None, max_length=NOTE_MAX,
                             description="left out: a new version keeps the recipe's note")
    request: PlanRequest


class Placement(BaseModel):
    model_config = ConfigDict(extra="forbid", allow_inf_nan=False)

    center_mm: list[Annotated[float, Field(ge=-COORD_MM, le=COORD_MM)]] | None = Field(None, min_length=2, max_length=2,
                                          description="the mold axis [x, y] found in the cell")
    rotation_deg: float | None = Field(None, ge=-360, le=360,
                                       description="the mold's rotation found in the cell: a "
                                                   "plum's phase_deg, a rectangle's rotation_deg")
    rim_z_mm: float | None = Field(None, ge=-COORD_MM, le=COORD_MM,
                                   description="the rim's machine z found in the cell")


class RecipePlan(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {}, {"version": 2}, {"placement": {"center_mm": [1003.5, 897.2], "rotation_deg": 2.5}}]})

    version: int | None = Field(None, ge=1, description="default: the latest")
    placement: Placement | None = None


class RecipeVersion(Answer):
    version: int
    at: Number
    by: str
    name: str
    note: str


class RecipeBrief(Answer):
    id: str
    name: str
    note: str
    version: int = Field(description="the latest version")
    updated_at: Number
    by: str
    shape: str | None


class RecipeList(Answer):
    items: list[RecipeBrief]


class Recipe(Answer):
    id: str
    name: str
    note: str
    version: int = Field(description="the version shown")
    latest: int
    created_at: Number
    updated_at: Number
    by: str = Field(description="who saved this version")
    request: dict[str, Any] = Field(description="the body POST /plans takes")
    versions: list[RecipeVersion]


class RecipeExport(Answer):
    format: str = Field(description=f"{EXPORT_FORMAT!r}")
    format_version: int
    name: str
    note: str
    version: int
    exported_at: Number
    request: dict[str, Any]


class Imported(Answer):
    created: bool = Field(description="true: a new recipe; false: a new version of the recipe "
                                      "of that name (or none, if it was the same)")
    recipe: Recipe


def _first_line(exc: ValueError) -> str:
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return " ".join(lines[1:3]) if len(lines) > 1 else (lines[0] if lines else "")


def _stored(request: PlanRequest) -> dict[str, Any]:
    return request.model_dump(mode="json")


def _recipe(ctx: Context, recipe_id: str, version: int | None = None) -> dict[str, Any]:
    row = ctx.storage.get_recipe(recipe_id, version)
    if row is None:
        what = f"no recipe {quoted_id(recipe_id)}"
        if version is not None and ctx.storage.get_recipe(recipe_id) is not None:
            what = f"recipe {quoted_id(recipe_id)} has no version {version}"
        raise NotFound(what, field="recipe_id")
    return row


def _unique(ctx: Context, name: str, other_than: str | None = None) -> None:
    found = ctx.storage.recipe_named(name)
    if found is not None and found != other_than:
        raise _taken(name, found)


def _taken(name: str, found: str | None = None) -> InvalidRequest:
    which = f" ({found})" if found else ""
    return InvalidRequest(f"a recipe named {name!r} exists{which}; edit it to make a new "
                          "version", field="name")


def _named_write(name: str, write: Callable[[], dict]) -> dict:
    """``write()``, a name another request took meanwhile refused like a taken one (the
    database keeps names unique among the recipes not deleted)."""
    try:
        return write()
    except sqlite3.IntegrityError:
        raise _taken(name) from None


@router.get("/recipes", response_model=RecipeList, responses=error_responses(401, 403),
            summary="the recipes, by name, each at its latest version")
def list_recipes(ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict:
    return {"items": ctx.storage.list_recipes()}


@router.post("/recipes", status_code=201, response_model=Recipe,
             responses=error_responses(400, 401, 403, 413, 422, 507), summary="a new recipe")
def create_recipe(body: NewRecipe, ctx: Context = Depends(get_ctx),
                  who: Principal = Depends(operator)) -> dict:
    def make() -> dict:
        _unique(ctx, body.name)
        return _named_write(body.name, lambda: ctx.storage.add_recipe(
            new_id("r"), body.name, body.note, _stored(body.request), who.name))
    return audited(ctx, who, "recipe.create", body.name, {"name": body.name}, make)


@router.get("/recipes/{recipe_id}", response_model=Recipe,
            responses=error_responses(401, 403, 404, 422, s404="no such recipe or version"),
            summary="a recipe at a version (default: the latest), with its versions")
def get_recipe(recipe_id: str, version: int | None = Query(None, ge=1),
               ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict:
    return _recipe(ctx, recipe_id, version)


@router.put("/recipes/{recipe_id}", response_model=Recipe,
            responses=error_responses(400, 401, 403, 404, 413, 422, 507, s404="no such recipe"),
            summary="edit a recipe: its next version (what is left out stays as it was)")
def edit_recipe(recipe_id: str, body: RecipeEdit, ctx: Context = Depends(get_ctx),
                who: Principal = Depends(operator)) -> dict:
    def edit() -> dict:
        if body.name is None and body.note is None and body.request is None:
            raise InvalidRequest("nothing to change: give a name, a note or a request",
                                 field="request")
        now = _recipe(ctx, recipe_id)
        name = body.name if body.name is not None else now["name"]
        _unique(ctx, name, other_than=recipe_id)
        request = _stored(body.request) if body.request is not None else now["request"]
        note = body.note if body.note is not None else now["note"]
        return _named_write(name, lambda: ctx.storage.add_recipe_version(
            recipe_id, name, note, request, who.name))
    return audited(ctx, who, "recipe.edit", recipe_id[:64],
                   body.model_dump(exclude={"request"}, exclude_none=True), edit)


@router.delete("/recipes/{recipe_id}", status_code=204,
               responses=error_responses(401, 403, 404, 422, s404="no such recipe"),
               summary="delete a recipe (plans made from it keep naming its version)")
def delete_recipe(recipe_id: str, ctx: Context = Depends(get_ctx),
                  who: Principal = Depends(operator)) -> Response:
    def delete() -> None:
        _recipe(ctx, recipe_id)
        ctx.storage.delete_recipe(recipe_id)
    audited(ctx, who, "recipe.delete", recipe_id[:64], None, delete)
    return Response(status_code=204)


@router.get("/recipes/{recipe_id}/export", response_model=RecipeExport,
            responses={**error_responses(401, 403, 404, 422, s404="no such recipe or version"),
                       200: {"description": "the recipe as a JSON file (POST /recipes/import "
                                            "takes it)"}},
            summary="a recipe version as a JSON file")
def export_recipe(recipe_id: str, version: int | None = Query(None, ge=1),
                  ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> Response:
    row = _recipe(ctx, recipe_id, version)
    body = {"format": EXPORT_FORMAT, "format_version": EXPORT_VERSION, "name": row["name"],
            "note": row["note"], "version": row["version"], "exported_at": time.time(),
            "request": row["request"]}
    slug = re.sub(r"[^A-Za-z0-9]+", "-", row["name"]).strip("-").lower()[:40] or "recipe"
    return Response(json.dumps(body, indent=2, ensure_ascii=False), media_type="application/json",
                    headers={"Content-Disposition":
                             f'attachment; filename="{slug}-v{row["version"]}.json"'})


@router.post("/recipes/import", response_model=Imported,
             responses={**error_responses(400, 401, 403, 413, 422, 507),
                        201: {"model": Imported, "description": "a new recipe"}},
             summary="a recipe file: a new recipe, or the next version of the one of its name")
def import_recipe(body: RecipeFile, response: Response, ctx: Context = Depends(get_ctx),
                  who: Principal = Depends(operator)) -> dict:
    if body.format != EXPORT_FORMAT:
        raise InvalidRequest(f"not a recipe file: format {body.format!r}, expected "
                             f"{EXPORT_FORMAT!r}", field="format")
    if body.format_version > EXPORT_VERSION:
        raise InvalidRequest(f"recipe file format_version {body.format_version} is newer than "
                             f"this service reads ({EXPORT_VERSION})", field="format_version")
    request = _stored(body.request)

    def bring_in() -> dict:
        found = ctx.storage.recipe_named(body.name)
        if found is None:
            response.status_code = 201
            return {"created": True, "recipe": _named_write(body.name, lambda: ctx.storage.add_recipe(
                new_id("r"), body.name, body.note or "", request, who.name))}
        now = _recipe(ctx, found)
        note = now["note"] if body.note is None else body.note
        if now["request"] == request and now["note"] == note:
            return {"created": False, "recipe": now}
        return {"created": False, "recipe": ctx.storage.add_recipe_version(
            found, body.name, note, request, who.name)}
    return audited(ctx, who, "recipe.import", body.name, {"name": body.name}, bring_in)


@router.post("/recipes/{recipe_id}/plan", status_code=201, response_model=PlanCreated,
             responses=error_responses(400, 401, 403, 404, 413, 422, 503, 507,
                                       s404="no such recipe or version"),
             summary="plan a recipe version, placed where the mold really is")
async def plan_recipe(http: Request, recipe_id: str, body: RecipePlan | None = None,
                      ctx: Context = Depends(get_ctx),
                      who: Principal = Depends(operator)) -> Response:
    """The recipe's request with the placement's centre, rim height and rotation (a plum's
    ``phase_deg``, a rectangle's ``rotation_deg``)
    in place of its own, and the brush's measured diameter (``POST /brush/change``; the press
    kept) in place of the recipe's; the plan's record names the recipe and its version."""
    body = body or RecipePlan()
    row = _recipe(ctx, recipe_id, body.version)
    request = json.loads(json.dumps(row["request"]))
    changes = ctx.storage.brush_changes(1)
    if changes:
        request["cleaning"]["brush_diameter_mm"] = changes[0]["diameter_mm"]
    place = body.placement
    if place is not None:
        if place.center_mm is not None:
            request["mold"]["center_mm"] = place.center_mm
        if place.rim_z_mm is not None:
            request["mold"]["rim_z_mm"] = place.rim_z_mm
        if place.rotation_deg is not None:
            key = ROTATION_KEY.get(request["mold"].get("shape"))
            if key is None:
                raise InvalidRequest(f"a {request['mold'].get('shape')} mold has no rotation to "
                                     "place; leave placement.rotation_deg out",
                                     field="placement.rotation_deg")
            request["mold"][key] = place.rotation_deg
    try:
        plan_body = PlanRequest.model_validate(request)
    except ValueError as exc:
        raise InvalidRequest(f"recipe {recipe_id} v{row['version']} with this placement and the "
                             f"brush of {request['cleaning']['brush_diameter_mm']:g} mm is not a "
                             f"valid request: {_first_line(exc)}", field="placement") from None
    ref = {"id": recipe_id, "name": row["name"], "version": row["version"]}
    return await plan_request(http, plan_body, ctx, recipe=ref)
