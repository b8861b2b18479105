"""``/drives``, ``/drives/home``, ``/drives/{axis}/home``, ``/drives/reset`` and
``/quick-stop``."""
from __future__ import annotations

from fastapi import APIRouter, Depends, Path
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

from ..auth.tokens import Principal
from ..planning.machine import AXES
from ..reasons import said
from .deps import Context, audited, get_ctx, operator, viewer
from .errors import error_responses
from .responses import DriveList, DriveOverview, QuickStop

router = APIRouter(tags=["drives"])


class HomeRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {}, {"axes": ["z"]}]})

    axes: list[str] | None = Field(None, min_length=1, max_length=4,
                                   description=f"axes to home, any of {list(AXES)}; "
                                               "default: every axis that is not referenced")
    force: bool = Field(False, description="home the axes even when already referenced")


@router.get("/drives", response_model=DriveOverview, response_model_exclude_unset=True,
            responses=error_responses(401, 403),
            summary="per drive: state, statusword, position, following error, last fault")
def get_drives(ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict:
    ready, why = ctx.hardware.readiness()
    return {"ready": ready, **said(why), "drives": ctx.hardware.drives()}


@router.post("/drives/home", status_code=200, response_model=DriveList,
             response_model_exclude_unset=True,
             responses=error_responses(400, 401, 403, 409, 413, 422, 503), summary="reference the axes")
async def home(body: HomeRequest | None = None, ctx: Context = Depends(get_ctx),
               who: Principal = Depends(operator)) -> dict:
    body = body or HomeRequest()
    if body.axes is not None:
        from ..planning.errors import InvalidRequest

        bad = [a for a in body.axes if a not in AXES]
        if bad or len(set(body.axes)) != len(body.axes):
            raise InvalidRequest(f"unknown or repeated axis in {body.axes}; expected a subset "
                                 f"of {list(AXES)}", field="axes")
    return await run_in_threadpool(audited, ctx, who, "drives.home", ",".join(body.axes or []),
                                   body.model_dump(),
                                   lambda: ctx.runner.home(body.axes, body.force, who.name))


class AxisHomeRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {}, {"force": False}]})

    force: bool = Field(True, description="home the axis even when it is referenced (default); "
                                          "false: only if it is not")


@router.post("/drives/{axis}/home", status_code=200, response_model=DriveList,
             response_model_exclude_unset=True,
             responses=error_responses(400, 401, 403, 409, 413, 422, 503),
             summary="reference one axis (the others keep their reference)")
async def home_axis(axis: str = Path(description=f"one of {list(AXES)}"),
                    body: AxisHomeRequest | None = None, ctx: Context = Depends(get_ctx),
                    who: Principal = Depends(operator)) -> dict:
    body = body or AxisHomeRequest()
    if axis not in AXES:
        from ..planning.errors import InvalidRequest

        raise InvalidRequest(f"unknown axis {axis!r}; expected one of {list(AXES)}", field="axis")
    return await run_in_threadpool(audited, ctx, who, "drives.home", axis, body.model_dump(),
                                   lambda: ctx.runner.home([axis], body.force, who.name))


@router.post("/drives/reset", status_code=200, response_model=DriveList,
             response_model_exclude_unset=True, responses=error_responses(401, 403, 409, 503),
             summary="fault reset (0→1 edge on controlword bit 7), then re-commission")
async def reset(ctx: Context = Depends(get_ctx), who: Principal = Depends(operator)) -> dict:
    return await run_in_threadpool(audited, ctx, who, "drives.reset", "", None,
                                   lambda: ctx.runner.reset_faults(who.name))


@router.post("/quick-stop", status_code=202, response_model=QuickStop,
             response_model_exclude_unset=True, responses=error_responses(401, 403, 503),
             summary="stop all axes (along the path when a job runs), then disable")
async def quick_stop(ctx: Context = Depends(get_ctx), who: Principal = Depends(operator)) -> dict:
    return await run_in_threadpool(audited, ctx, who, "quick_stop", "", None,
                                   lambda: ctx.runner.quick_stop(who.name))
