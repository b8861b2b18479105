"""``/plans``: plan a request (off the event loop), list, inspect, trajectory, waypoints, preview."""
from __future__ import annotations

import asyncio
import threading
import time
import zlib
from collections.abc import Callable, Iterator
from concurrent.futures import CancelledError
from typing import Any

import numpy as np
from fastapi import APIRouter, Depends, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.responses import StreamingResponse

from ..auth.tokens import Principal
from ..jobs.errors import JobError
from ..planning.errors import InvalidRequest
from ..planning.mold import make_mold
from ..schemas import PlanRequest
from ..storage.planfiles import TRAJECTORY_COLUMNS, WAYPOINT_COLUMNS, trajectory_csv
from . import preview
from .deps import Context, audited, get_ctx, operator, viewer
from .errors import error_responses
from .plan_responses import PlanCreated, PlanList, PlanRecord, Trajectory, Waypoints
from .responses import SVGResponse

router = APIRouter(tags=["plans"])
ERRORS = error_responses(401, 403, 404, 422, s404="no such plan")
JSON_ROW_LIMIT = 200_000
CSV_CHUNK = 20_000
#: rows of a JSON answer made at a time (:func:`json_rows`): ``json.dumps`` holds the interpreter
#: for a whole piece (≈ 3 ms for 500 rows, 30 ms for 5000), and every other thread — the event
#: loop answering /healthz and job commands — waits that long each time it needs it
JSON_CHUNK = 500
#: after each piece of a long answer, a rest of this many times its CPU (:func:`_paced`)
READ_REST = 1.0

PLAN_CREATED_EXAMPLE = {"id": "p-3f9c0a1b2d4e",
                        "summary": {"n_layers": 2, "duration_s": 21.3, "n_cycles": 10650}}


def _wants_json(request: Request) -> bool:
    accept = request.headers.get("accept", "")
    return "application/json" in accept and "text/csv" not in accept


def _brief(row: dict) -> dict:
    s = row["summary"]
    keys = ("n_layers", "n_cycles", "duration_s", "cycle_s", "interpolation")
    shape = ((row.get("request") or {}).get("mold") or {}).get("shape")
    brief = {"id": row["id"], "created_at": row["created_at"], "shape": shape,
             "machine_hash": row["machine_hash"], "summary": {k: s[k] for k in keys if k in s}}
    if row.get("recipe"):
        brief["recipe"] = row["recipe"]
    return brief


DISCONNECT_POLL_S = 0.25  # how often a planning request checks that its client is still there


@router.post("/plans", status_code=201, response_model=PlanCreated, responses={
    **error_responses(400, 401, 403, 413, 422, 503, 507), 201: {
        "description": "planned and verified", "content": {"application/json": {
            "example": PLAN_CREATED_EXAMPLE}}}}, summary="plan a cleaning job")
async def create_plan(http: Request, body: PlanRequest, ctx: Context = Depends(get_ctx),
                      who: Principal = Depends(operator)) -> Response:
    """The body is the planner's request JSON (same contract as ``moldclean plan``). A request
    over the service's work limits is refused (422, naming the field and the ``[service]``
    key) before planning. Planning runs in the planner worker; a refused request stores
    nothing, and neither does one whose client goes away (the planning is stopped)."""
    return await plan_request(http, body, ctx)


async def plan_request(http: Request, body: PlanRequest, ctx: Context,
                       recipe: dict | None = None) -> Response:
    """Plan ``body`` in the planner worker while watching the client (gone: the planning is
    stopped, nothing stored); 201 with the new plan, recorded with ``recipe`` ({id, name,
    version}) when it comes from one."""
    request = body.model_dump(mode="json")
    job = body.to_job()
    cancel = threading.Event()
    task = asyncio.ensure_future(run_in_threadpool(ctx.library.create, request, job, cancel,
                                                   recipe))
    try:
        while True:
            done, _ = await asyncio.wait({task}, timeout=DISCONNECT_POLL_S)
            if done:
                break
            if await http.is_disconnected():
                cancel.set()
    except asyncio.CancelledError:  # the server cancels the request (shutdown)
        cancel.set()
        raise
    try:
        return Response(_json(task.result()), status_code=201, media_type="application/json")
    except CancelledError:
        return Response(status_code=499)  # nobody reads it: the client has gone


@router.delete("/plans/{plan_id}", status_code=204, responses=error_responses(
    401, 403, 404, 409, 422, s404="no such plan",
    s409="a job may still run this plan (active, interrupted or faulted)"),
    summary="delete a plan")
def delete_plan(plan_id: str, ctx: Context = Depends(get_ctx),
                who: Principal = Depends(operator)) -> Response:
    """Delete the plan's files and record. Jobs that ran it keep their history (the plan id
    stays in them); 409 ``busy`` while a job may still run it."""
    audited(ctx, who, "plan.delete", plan_id[:64], None, lambda: ctx.library.delete(plan_id))
    return Response(status_code=204)


@router.get("/plans", response_model=PlanList, response_model_exclude_unset=True,
            responses=ERRORS, summary="list plans (newest first)")
def list_plans(limit: int = Query(50, ge=1, le=500),
              offset: int = Query(0, ge=0, le=1_000_000),
               ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> dict:
    return {"items": [_brief(r) for r in ctx.storage.list_plans(limit, offset)]}


@router.get("/plans/{plan_id}", response_model=PlanRecord, response_model_exclude_unset=True,
            responses=ERRORS, summary="one plan: request and full summary")
def get_plan(plan_id: str, ctx: Context = Depends(get_ctx),
             _: Principal = Depends(viewer)) -> dict:
    row = ctx.library.record(plan_id)
    row.pop("files_dir", None)
    row["matches_machine"] = row["machine_hash"] == ctx.library.machine_hash
    return row


def _rows(plan, layer: int | None, every: int) -> np.ndarray:
    idx = np.arange(len(plan.q))
    if layer is not None:
        n_layers = len(plan.layer_cycles)
        if not -1 <= layer < n_layers:
            raise InvalidRequest(f"must be within -1..{n_layers - 1} (-1 = outside layers), "
                                 f"got {layer}", field="layer")
        idx = idx[np.asarray(plan.layer) == layer]
    return idx[::every]


@router.get("/plans/{plan_id}/trajectory", response_model=Trajectory,
            summary="the sampled stream (CSV or JSON by Accept)",
            responses={**ERRORS, 200: {"content": {"text/csv": {"schema": {"type": "string"}}},
                                       "description": "one row per servo cycle: CSV, or JSON "
                                       "with `Accept: application/json` (at most "
                                       f"{JSON_ROW_LIMIT} rows)"}})
def get_trajectory(request: Request, plan_id: str,
                   layer: int | None = Query(None, ge=-1, description="only rows of this layer "
                                             "(-1: approach/step/retract outside layers)"),
                   every: int = Query(1, ge=1, le=1_000_000, description="every N-th cycle"),
                   ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> Response:
    with ctx.library.heavy:
        plan = ctx.library.load(plan_id)
        idx = _rows(plan, layer, every)
    phases = plan.summary["phases"]
    if _wants_json(request):
        if len(idx) > JSON_ROW_LIMIT:
            need = -(-len(idx) * every // JSON_ROW_LIMIT)
            raise InvalidRequest(f"{len(idx)} rows exceed the JSON limit of {JSON_ROW_LIMIT}; "
                                 f"use every >= {need} or Accept: text/csv", field="every")
        def rows(part: np.ndarray) -> list[list[object]]:
            names = np.asarray(phases, dtype=object)[plan.phase[part]]
            return [[int(i), round(float(i) * plan.cycle_s, 6), str(n), int(lv),
                     *map(float, q), *map(int, p)]
                    for i, n, lv, q, p in zip(part, names, plan.layer[part], plan.q[part],
                                              plan.pulses[part])]

        return streamed(request, json_rows({"columns": list(TRAJECTORY_COLUMNS)}, idx, rows,
                                           ctx.library.heavy), "application/json")

    def csv_of(part: np.ndarray) -> bytes:
        return trajectory_csv(phases, plan.q, plan.pulses, plan.phase, plan.layer,
                              plan.cycle_s, part).encode()

    def chunks() -> Iterator[str]:
        for k in range(0, max(len(idx), 1), CSV_CHUNK):
            with ctx.library.heavy:  # a chunk at a time: a slow reader holds nothing between
                text = _paced(csv_of, idx[k:k + CSV_CHUNK]).decode()
            yield text if k == 0 else text.split("\n", 1)[1]

    return streamed(request, (c.encode() for c in chunks()), "text/csv")


@router.get("/plans/{plan_id}/waypoints", response_model=Waypoints,
            summary="waypoints per layer (JSON or CSV by Accept)",
            responses={**ERRORS, 200: {"content": {"text/csv": {"schema": {"type": "string"}}},
                                       "description": "JSON, or CSV with `Accept: text/csv`"}})
def get_waypoints(request: Request, plan_id: str, ctx: Context = Depends(get_ctx),
                  _: Principal = Depends(viewer)) -> Response:
    wps = ctx.library.waypoints(plan_id)
    accept = request.headers.get("accept", "")
    if "text/csv" in accept:
        lines = [",".join(WAYPOINT_COLUMNS)]
        for li, pts in enumerate(wps):
            lines += [f"{li},{i},{p[0]:.6f},{p[1]:.6f},{p[2]:.6f}" for i, p in enumerate(pts)]
        return Response("\n".join(lines) + "\n", media_type="text/csv")
    return Response(_json({"columns": ["x_mm", "y_mm", "z_mm"], "layers": [
        {"layer": li, "points": np.round(pts, 6).tolist()} for li, pts in enumerate(wps)]}),
        media_type="application/json")


@router.get("/plans/{plan_id}/preview.svg", response_class=SVGResponse,
            summary="top view per layer and v/a against limits",
            responses={**error_responses(401, 403, 404, 422, not_json=True, s404="no such plan"),
                       200: {"content": {"image/svg+xml": {"schema": {"type": "string"}}},
                             "description": "SVG image"}})
def get_preview(plan_id: str, layer: int | None = Query(None, ge=-1),
                lang: preview.Lang = Query("en", description="the drawing's words: English or "
                                                             "Simplified Chinese"),
                ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> Response:
    row = ctx.library.record(plan_id)
    with ctx.library.heavy:
        plan = ctx.library.load(plan_id)
        svg = _render_preview(ctx, row, plan, ctx.library.waypoints(plan_id), layer,
                              preview.WORDS[lang])
    return Response(svg, media_type="image/svg+xml")


def _render_preview(ctx: Context, row: dict, plan, waypoints, only: int | None,
                    words: dict[str, str]) -> str:
    lc = np.asarray(plan.layer_cycles, dtype=np.int64).reshape(-1, 2)
    if only is not None and not 0 <= only < len(lc):
        raise InvalidRequest(f"must be within 0..{len(lc) - 1}, got {only}", field="layer")
    layers = _shown_layers(len(lc)) if only is None else [only]
    n = max(len(layers), 1)
    per_path = max(PREVIEW_MIN_PATH, PREVIEW_PATH_POINTS // n)
    per_wps = max(PREVIEW_MIN_WAYPOINTS, PREVIEW_WAYPOINTS // n)
    wall_pts = 361 if n <= 16 else 121
    kin = ctx.machine.kinematics
    wall_of = _wall_sections(row.get("request") or {}, wall_pts)
    paths, walls, wps, shown = [], [], [], []
    for li in layers:
        a, b = int(lc[li, 0]), int(lc[li, 1])
        p, _ = kin.fk(plan.q[_spread(a, b, per_path)])
        paths.append(p[:, :2])
        w = waypoints[li] if li < len(waypoints) else np.zeros((0, 3))
        wps.append(w[_spread(0, len(w), per_wps), :2])
        depth = None if wall_of is None or not len(w) else float(np.mean(w[:, 2]))
        walls.append(wall_of(depth) if depth is not None else np.zeros((0, 2)))
        shown.append((li + 1, float(np.mean(p[:, 2])) if len(p) else float("nan"),
                      (b - a) * plan.cycle_s))
    note = (words["shown"].format(k=len(layers), n=len(lc))
            if len(layers) < len(lc) and only is None else "")
    q = plan.q if only is None else plan.q[int(lc[only, 0]):int(lc[only, 1])]
    lim = ctx.machine.limits
    title = words["title"].format(id=row["id"], n=len(lc), s=f"{len(plan.q) * plan.cycle_s:.1f}")
    return preview.render(title, preview.top_view(paths, walls, wps, shown, note, words),
                          preview.kinematic_plots(q, plan.cycle_s, lim.v_max, lim.a_max,
                                                  words=words))


#: the preview's size bounds, whatever the plan (a 4 M-cycle plan was a 46 MB, 8.5 s SVG):
#: path points over all shown layers, waypoint dots over all shown layers, layers shown
PREVIEW_PATH_POINTS, PREVIEW_MIN_PATH = 24_000, 200
PREVIEW_WAYPOINTS, PREVIEW_MIN_WAYPOINTS = 4_000, 12
PREVIEW_MAX_LAYERS = 64


def _shown_layers(n_layers: int) -> list[int]:
    """All layers, or ``PREVIEW_MAX_LAYERS`` of them evenly spread (first and last included)."""
    if n_layers <= PREVIEW_MAX_LAYERS:
        return list(range(n_layers))
    return sorted(set(np.linspace(0, n_layers - 1, PREVIEW_MAX_LAYERS).round().astype(int)))


def _spread(a: int, b: int, most: int) -> np.ndarray:
    """Indices a..b-1, at most ``most`` of them evenly spread (first and last kept)."""
    if b - a <= most:
        return np.arange(a, b)
    return np.unique(np.linspace(a, b - 1, most).round().astype(np.int64))


def _wall_sections(request: dict, points: int = 361):
    """A function machine z [mm] → wall contour (n, 2), or None when the mold is unknown."""
    mold_req = dict(request.get("mold") or {})
    if not mold_req:
        return None
    try:
        shape = mold_req.pop("shape")
        mold = make_mold(shape, **mold_req)
    except (KeyError, TypeError, ValueError, JobError):
        return None

    def wall(z: float) -> np.ndarray:
        depth = min(max(z - mold.rim_z_mm, 0.0), mold.height_mm)
        sec = mold.section(depth)
        return sec.point(np.linspace(0.0, sec.period, points))

    return wall


def streamed(request: Request, pieces: Iterator[bytes], media_type: str) -> StreamingResponse:
    """A long answer sent as it is made; compressed piece by piece in the worker thread that
    makes it (not on the event loop, as the gzip middleware would) when the client accepts
    gzip."""
    if "gzip" not in request.headers.get("accept-encoding", "").lower():
        return StreamingResponse(pieces, media_type=media_type)

    def gzipped() -> Iterator[bytes]:
        z = zlib.compressobj(6, zlib.DEFLATED, 31)  # 31: the gzip container
        for piece in pieces:
            out = z.compress(piece)
            if out:
                yield out
        yield z.flush()

    return StreamingResponse(gzipped(), media_type=media_type,
                             headers={"Content-Encoding": "gzip", "Vary": "Accept-Encoding"})


def json_rows(head: dict[str, Any], idx: np.ndarray,
              rows: Callable[[np.ndarray], list[list[object]]],
              heavy: threading.BoundedSemaphore) -> Iterator[bytes]:
    """``{**head, "rows": [...]}`` as JSON in pieces of :data:`JSON_CHUNK` rows, each made
    under ``heavy``: the answer takes constant memory, and no piece holds the interpreter (or
    the event loop, compressing it) for long."""
    yield _json(head)[:-1] + (b',"rows":[' if head else b'"rows":[')
    for k in range(0, len(idx), JSON_CHUNK):
        with heavy:
            text = _paced(lambda part: _json(rows(part))[1:-1], idx[k:k + JSON_CHUNK])
        yield text if k == 0 else b"," + text
    yield b"]}"


def _paced(make: Callable[[np.ndarray], bytes], part: np.ndarray) -> bytes:
    """``make(part)``, then a rest of :data:`READ_REST` times the CPU it took, still holding the
    readers' semaphore: all readers together use at most half a CPU, the rest stays for the
    event loop and the motion process."""
    t0 = time.thread_time()
    out = make(part)
    time.sleep(READ_REST * (time.thread_time() - t0))
    return out


def _json(obj) -> bytes:
    import json

    return json.dumps(obj, separators=(",", ":")).encode()
