"""``GET /machine``: the effective configuration, limits, cycle and bus load."""
from __future__ import annotations

from fastapi import APIRouter, Depends, Request

from ..auth.tokens import Principal
from ..planning.machine import AXES, UNITS
from .deps import Context, get_ctx, viewer
from .errors import error_responses
from .responses import MachineInfo

router = APIRouter(tags=["machine"])


@router.get("/machine", response_model=MachineInfo, response_model_exclude_unset=True,
            responses=error_responses(401, 403),
            summary="effective config, limits, cycle, bus load %")
def get_machine(request: Request, ctx: Context = Depends(get_ctx),
                _: Principal = Depends(viewer)) -> dict:
    """``config`` is the file's configuration; ``service`` is what this process actually uses:
    the address it listens on (``--host``/``--port`` override the file), the data directory,
    and whether each role has a token (from the environment, the file or the generated token
    file) — never a token itself."""
    s = ctx.settings
    cfg = s.model_dump(mode="json")
    svc = cfg.get("service", {})
    for key in ("operator_token", "viewer_token"):  # never echo secrets
        if svc.get(key):
            svc[key] = "***"
    listen = getattr(request.app.state, "listen", None) or {}
    assert ctx.tokens is not None  # the HTTP service always opens its tokens (composition)
    roles = ctx.tokens.roles()
    effective = dict(svc, host=listen.get("host", svc.get("host")),
                     port=listen.get("port", svc.get("port")), data_dir=str(ctx.data_dir),
                     operator_token="configured" if "operator" in roles else "none",
                     viewer_token="configured" if "viewer" in roles else "none")
    lim = ctx.machine.limits
    return {
        "config": cfg, "config_hash": s.config_hash(), "cycle_ms": s.machine.cycle_ms,
        "bus_load_percent": round(100 * ctx.hardware.bus_load(), 2),
        "simulated": bool(s.bus.simulated),
        "axes": {ax: {"unit": u, "v_max": float(lim.v_max[i]), "a_max": float(lim.a_max[i]),
                      "j_max": None if lim.j_max[i] == float("inf") else float(lim.j_max[i]),
                      "min": float(lim.q_min[i]), "max": float(lim.q_max[i]),
                      "pulses_per_unit": float(ctx.machine.pulses_per_unit[i])}
                 for i, (ax, u) in enumerate(zip(AXES, UNITS))},
        "data_dir": str(ctx.data_dir), "service": effective,
    }
