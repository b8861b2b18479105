"""``/faults``: the alarms, each in its ISA-18.2 state (active or cleared, acknowledged or
not), in pages; ``/faults/acknowledge``: an operator acknowledges them (audited)."""
from __future__ import annotations

from typing import Annotated

from fastapi import APIRouter, Depends, Query
from fastapi.concurrency import run_in_threadpool
from pydantic import BaseModel, ConfigDict, Field

from ..auth.tokens import Principal
from .deps import Context, audited, get_ctx, operator, viewer
from .errors import error_responses
from .responses import Acknowledged, AlarmState, FaultLog

router = APIRouter(tags=["alarms"])
MAX_ID = 2 ** 62  #: an alarm id or offset SQLite can hold


class AcknowledgeRequest(BaseModel):
    model_config = ConfigDict(extra="forbid")
    ids: list[Annotated[int, Field(ge=1, le=MAX_ID)]] | None = Field(
        None, max_length=1000, description="the alarms to acknowledge; null: every one")


@router.get("/faults", response_model=FaultLog, response_model_exclude_unset=True,
            responses=error_responses(401, 403, 422),
            summary="alarms (newest first), each with its ISA-18.2 state; counts")
def faults(limit: int = Query(100, ge=1, le=1000), offset: int = Query(0, ge=0, le=MAX_ID),
           state: list[AlarmState] | None = Query(None, description="only alarms in these states"),
           ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict:
    return {"items": ctx.storage.list_faults(limit, offset, state),
            "counts": ctx.storage.alarm_counts()}


@router.post("/faults/acknowledge", response_model=Acknowledged,
             responses=error_responses(400, 401, 403, 413, 422, 507),
             summary="acknowledge alarms (all unacknowledged ones without ids)")
async def acknowledge(body: AcknowledgeRequest | None = None, ctx: Context = Depends(get_ctx),
                      who: Principal = Depends(operator)) -> dict:
    ids = None if body is None else body.ids

    def ack() -> dict:
        done = ctx.storage.acknowledge_faults(who.name, ids)
        return {"acknowledged": done, "counts": ctx.storage.alarm_counts()}

    return await run_in_threadpool(audited, ctx, who, "acknowledge_alarms",
                                   "all" if ids is None else ",".join(map(str, ids)),
                                   {"ids": ids}, ack)
