"""``/jog``: move one axis by hand — hold-to-run with a lease (the deadman), or a step."""
from __future__ import annotations

from typing import Any

from fastapi import APIRouter, Depends, Path
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

from ..auth.tokens import Principal
from ..jobs.jog import LEASE_MS, LINEAR_STEPS, ROTARY_STEPS
from ..planning.machine import AXES
from .deps import Context, audited, get_ctx, operator, viewer
from .errors import error_responses
from .responses import JogInfo, JogMotion, JogStopped

router = APIRouter(tags=["jog"])


class JogRequest(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"axis": "x", "direction": 1}, {"axis": "z", "distance": -1.0},
        {"axis": "c", "distance": 10.0}]})

    axis: str = Field(description=f"one of {list(AXES)}")
    direction: int | None = Field(None, description="hold-to-run towards +1 or -1: runs while "
                                  f"POST /jog/{{id}}/renew comes within lease_ms ({LEASE_MS} ms)")
    distance: float | None = Field(None, allow_inf_nan=False,
                                   description=f"a step: ±{list(LINEAR_STEPS)} mm, "
                                               f"c ±{list(ROTARY_STEPS)} deg")


@router.get("/jog", response_model=JogInfo, responses=error_responses(401, 403),
            summary="the jog in motion, the lease, and per axis speed, steps, limits, position")
def get_jog(ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict[str, Any]:
    return ctx.runner.jogger.info()


@router.post("/jog", status_code=202, response_model=JogMotion,
             responses=error_responses(400, 401, 403, 409, 413, 422, 503),
             summary="jog one axis: hold-to-run (direction) or a step (distance)")
async def start_jog(body: JogRequest, ctx: Context = Depends(get_ctx),
                    who: Principal = Depends(operator)) -> dict[str, Any]:
    """At ``axes.*.jog_v`` under the axis's a and j limits, never past its soft limit (it stops
    there). A jog already moving is stopped first. Refused with 409 while a job runs, for an
    axis that is not referenced, or one at the soft limit it would move towards."""
    return await run_in_threadpool(
        audited, ctx, who, "jog.start", body.axis, body.model_dump(exclude_none=True),
        lambda: ctx.runner.jog(body.axis, body.direction, body.distance, who.name))


@router.post("/jog/{jog_id}/renew", response_model=JogMotion,
             responses=error_responses(401, 403, 404, 409, 422),
             summary="keep a hold-to-run jog moving for another lease")
async def renew_jog(jog_id: str = Path(max_length=64), ctx: Context = Depends(get_ctx),
                    _: Principal = Depends(operator)) -> dict[str, Any]:
    """409 once the jog has ended (a lapsed lease, a stop, the soft limit): start a new one."""
    return await run_in_threadpool(ctx.runner.jog_renew, jog_id)


@router.post("/jog/stop", response_model=JogStopped, responses=error_responses(401, 403, 503),
             summary="stop the jog along its way (jerk-limited), drives kept enabled")
async def stop_jog(ctx: Context = Depends(get_ctx),
                   who: Principal = Depends(operator)) -> dict[str, Any]:
    return await run_in_threadpool(audited, ctx, who, "jog.stop", "", None,
                                   lambda: ctx.runner.jog_stop(who.name))
