"""Read-only views the console draws from: a plan's brush path in the machine frame and the
audit log (viewer role)."""
from __future__ import annotations

import numpy as np
from fastapi import APIRouter, Depends, Query, Request, Response

from ..auth.tokens import Principal
from ..planning.errors import InvalidRequest
from .deps import Context, get_ctx, viewer
from .errors import error_responses
from .plan_responses import BrushPath
from .plans import JSON_ROW_LIMIT, json_rows, streamed
from .responses import AuditLog

router = APIRouter(tags=["views"])
PATH_POINTS = 6000  #: a path longer than this is decimated (every N-th cycle)


@router.get("/plans/{plan_id}/path", response_model=BrushPath,
            responses=error_responses(401, 403, 404, 422),
            summary="brush-tip path in the machine frame, decimated, with layer and cycle")
def get_path(request: Request, plan_id: str,
             every: int | None = Query(None, ge=1, le=1_000_000,
                                                     description="every N-th cycle (default: "
                                                     f"≤ {PATH_POINTS} points)"),
             ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> Response:
    """``rows`` = ``[cycle, layer, x_mm, y_mm, z_mm]`` (forward kinematics of the sampled joint
    stream); the console maps a job's acknowledged cycle to the brush position with it."""
    with ctx.library.heavy:  # the rows are made piece by piece as they are sent
        return _path(request, ctx, plan_id, every)


def _path(request: Request, ctx: Context, plan_id: str, every: int | None) -> Response:
    plan = ctx.library.load(plan_id)
    n = len(plan.q)
    step = every or max(1, -(-n // PATH_POINTS))
    if -(-n // step) > JSON_ROW_LIMIT:  # an answer of bounded size, as /trajectory's JSON
        raise InvalidRequest(f"{-(-n // step)} rows exceed the limit of {JSON_ROW_LIMIT}; use "
                             f"every >= {-(-n // JSON_ROW_LIMIT)}", field="every")
    idx = np.arange(0, n, step)
    if n and idx[-1] != n - 1:
        idx = np.append(idx, n - 1)
    p, _ = ctx.machine.kinematics.fk(plan.q[idx])
    layer = np.asarray(plan.layer)[idx]
    xyz = np.round(p[:, :3], 2)

    def rows(at: np.ndarray) -> list[list[object]]:  # positions in idx
        return [[int(idx[k]), int(layer[k]), *map(float, xyz[k])] for k in at]

    head = {"cycle_s": plan.cycle_s, "n_cycles": n, "every": step,
            "layer_cycles": np.asarray(plan.layer_cycles, dtype=int).reshape(-1, 2).tolist(),
            "columns": ["cycle", "layer", "x_mm", "y_mm", "z_mm"]}
    return streamed(request, json_rows(head, np.arange(len(idx)), rows, ctx.library.heavy),
                    "application/json")


@router.get("/audit", response_model=AuditLog, response_model_exclude_unset=True,
            responses=error_responses(401, 403, 422),
            summary="audit log of motion commands: who, what, result (newest first)")
def audit(limit: int = Query(100, ge=1, le=1000), ctx: Context = Depends(get_ctx),
          _: Principal = Depends(viewer)) -> dict:
    return {"items": ctx.storage.list_audit(limit)}
