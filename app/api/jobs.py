"""``/jobs``: start, list, inspect, hold / resume / abort, and the server-sent event stream."""
from __future__ import annotations

import json
import time
from collections.abc import AsyncIterator
from typing import Any

from fastapi import APIRouter, Depends, Header, Query, Request
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse
from pydantic import BaseModel, ConfigDict, Field

from drivers.cycle.scaling import RATE_MAX

from ..auth.tokens import Principal
from ..jobs.states import SETTLED, JobState
from .deps import Context, audited, get_ctx, operator, viewer
from .errors import error_responses
from .responses import EventStreamResponse, JobList, JobStatus

router = APIRouter(tags=["jobs"])
#: a job status answer: the keys of the runner's dict, the ones of an active job only then
STATUS: dict[str, Any] = {"response_model": JobStatus, "response_model_exclude_unset": True}
OVERRIDE_MAX_PERCENT = round(RATE_MAX * 100.0)
HEARTBEAT_S = 1.0  #: an idle stream still carries an event this often: a client sees a frozen service


class JobCreate(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"plan_id": "p-3f9c0a1b2d4e"}, {"plan_id": "p-3f9c0a1b2d4e", "start_layer": 3}]})

    plan_id: str = Field(min_length=1, max_length=64)
    start_layer: int | None = Field(None, ge=0, description="first layer to clean (default 0); "
                                    "the job approaches it with a limit-checked re-entry move")


@router.post("/jobs", status_code=202, **STATUS,
             responses=error_responses(400, 401, 403, 404, 409, 413, 422, 503, 507),
             summary="start a job on a plan")
async def start_job(body: JobCreate, ctx: Context = Depends(get_ctx),
                    who: Principal = Depends(operator)) -> dict:
    """Refused with 409 while another job is active or the drives are not ready (not
    commissioned, not referenced — ``POST /drives/home`` — or in fault)."""
    params = body.model_dump()
    return await run_in_threadpool(
        audited, ctx, who, "job.start", body.plan_id, params,
        lambda: ctx.runner.start(body.plan_id, body.start_layer, who.name))


@router.get("/jobs", response_model=JobList, response_model_exclude_unset=True,
            responses=error_responses(401, 403, 422), summary="list jobs (newest first)")
def list_jobs(limit: int = Query(50, ge=1, le=500),
              offset: int = Query(0, ge=0, le=1_000_000),
              state: JobState | None = Query(None), ctx: Context = Depends(get_ctx),
              _: Principal = Depends(viewer)) -> dict:
    rows = ctx.storage.list_jobs(limit, offset, None if state is None else [state.value])
    return {"items": rows}


@router.get("/jobs/{job_id}", **STATUS, responses=error_responses(401, 403, 404, 422),
            summary="state, layer, cycle, % done, ETA, timing, per-drive snapshot")
def get_job(job_id: str, ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict:
    return ctx.runner.status(job_id)


def _command(action: str):
    async def endpoint(job_id: str, ctx: Context = Depends(get_ctx),
                       who: Principal = Depends(operator)) -> dict:
        fn = getattr(ctx.runner, action)
        return await run_in_threadpool(audited, ctx, who, f"job.{action}", job_id, None,
                                       lambda: fn(job_id, who.name))
    endpoint.__name__ = f"{action}_job"
    return endpoint


COMMAND_ERRORS = error_responses(401, 403, 404, 409, 422, 503, 507)
router.add_api_route("/jobs/{job_id}/hold", _command("hold"), methods=["POST"], status_code=202,
                     **STATUS, responses=COMMAND_ERRORS,
                     summary="controlled stop along the path, then hold")
router.add_api_route("/jobs/{job_id}/resume", _command("resume"), methods=["POST"],
                     status_code=202, **STATUS, responses=COMMAND_ERRORS,
                     summary="continue a held job; or an interrupted/faulted one from the next "
                             "unfinished layer")
router.add_api_route("/jobs/{job_id}/abort", _command("abort"), methods=["POST"], status_code=202,
                     **STATUS, responses=COMMAND_ERRORS,
                     summary="controlled stop along the path, then disable")


class OverrideBody(BaseModel):
    model_config = ConfigDict(extra="forbid", json_schema_extra={"examples": [
        {"percent": 50}, {"percent": 120}, {"percent": 0}]})

    percent: float = Field(ge=0, le=OVERRIDE_MAX_PERCENT, allow_inf_nan=False,
                           description="feed override: 0 (a hold) .. 150 % of the planned rate; "
                                       "above 100 only where the axis limits allow")


@router.post("/jobs/{job_id}/override", status_code=202, **STATUS,
             responses=error_responses(400, 401, 403, 404, 409, 413, 422, 503, 507),
             summary="feed override: the rest of the job along the same path at P % of its rate")
async def override_job(job_id: str, body: OverrideBody, ctx: Context = Depends(get_ctx),
                       who: Principal = Depends(operator)) -> dict:
    """Takes effect within two cycles. The answer's ``override.effective_percent`` is what the
    path allows where the job stands (the job's record keeps every change)."""
    return await run_in_threadpool(
        audited, ctx, who, "job.override", job_id, body.model_dump(),
        lambda: ctx.runner.override(job_id, body.percent, who.name))


def _sse(event_id: int | None, event: str, data: dict) -> str:
    head = f"id: {event_id}\n" if event_id else ""
    return f"{head}event: {event}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


@router.get("/jobs/{job_id}/events", response_class=EventStreamResponse, responses={
    **error_responses(401, 403, 404, 422, not_json=True), 200: {
        "content": {"text/event-stream": {"schema": {"type": "string"}}},
        "description": "server-sent events: `snapshot` (the job status, first, without id), "
                       "then `state`, `progress`, `layer_done`, `fault` and `gap`; each `data` "
                       "is one JSON object; `heartbeat` (without id, `data` = {\"at\": epoch s}) "
                       "after a second without another event"}},
    summary="server-sent events: state, layer_done, fault, progress (≥ 5 Hz)")
async def job_events(request: Request, job_id: str,
                     last_event_id: str | None = Header(None, alias="Last-Event-ID"),
                     after_id: int | None = Query(None, alias="last_event_id", ge=0, description=(
                         "a new subscriber's start: the `last_event_id` of the job status it "
                         "just read (a browser cannot set the header on a new stream); the "
                         "header, sent on a reconnect, takes precedence")),
                     ctx: Context = Depends(get_ctx),
                     _: Principal = Depends(viewer)) -> StreamingResponse:
    """Each event carries its sequence number as ``id``; reconnect with ``Last-Event-ID`` to
    get what you missed, or pass ``?last_event_id=`` from a status just read to get only what
    came after it. The first event (without id) is a ``snapshot`` of the job; a ``heartbeat``
    follows every second without another event. The stream ends after the job settles
    (completed, aborted, faulted, interrupted)."""
    first = ctx.runner.status(job_id)  # 404 before the stream starts
    try:
        after = max(0, int(last_event_id)) if last_event_id else (after_id or 0)
    except ValueError:
        after = after_id or 0
    broker = ctx.broker

    async def stream() -> AsyncIterator[str]:
        nonlocal after
        yield "retry: 1000\n\n" + _sse(None, "snapshot", first)
        last_sent = time.monotonic()
        while not broker.closed:
            events = broker.since(job_id, after)
            if events:
                # one write per batch, and only to a client that is still there: a client that
                # left must not cost a write per event (each failed send is a log line)
                if await request.is_disconnected():
                    return
                yield "".join(_sse(ev.seq or None, ev.type, ev.as_dict()) for ev in events)
                after = max(after, *(ev.seq for ev in events))
                last_sent = time.monotonic()
            state = ctx.runner.state_of(job_id)
            if state in SETTLED and not broker.since(job_id, after):
                return
            if await request.is_disconnected():
                return
            await broker.wait(job_id, after, 1.0)
            if time.monotonic() - last_sent >= HEARTBEAT_S:
                last_sent = time.monotonic()
                yield _sse(None, "heartbeat", {"at": round(time.time(), 3)})

    return StreamingResponse(stream(), media_type="text/event-stream",
                             headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})
