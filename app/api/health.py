"""``GET /healthz`` (no token: container health checks) and ``GET /metrics`` (Prometheus
text exposition format 0.0.4, viewer role)."""
from __future__ import annotations

import math
import time

from fastapi import APIRouter, Depends
from fastapi.responses import PlainTextResponse

from ..auth.tokens import Principal
from ..jobs.states import JobState
from ..reasons import reason, said
from .deps import Context, get_ctx, viewer
from .errors import error_responses
from .responses import Health

router = APIRouter(tags=["health"])


@router.get("/healthz", response_model=Health, response_model_exclude_unset=True,
            responses=error_responses(), summary="liveness and readiness (no token needed)")
def healthz(ctx: Context = Depends(get_ctx)) -> dict:
    ready, why = ctx.hardware.readiness()
    active = ctx.runner.active_job()
    trouble, waiting, dropped = ctx.storage.trouble()
    stored = reason("storage.ok") if trouble is None else reason(
        "storage.unwritable", dir=str(ctx.storage.data_dir), cause=trouble.cause, waiting=waiting)
    storage = {"writable": trouble is None, "waiting": waiting, "dropped": dropped, **said(stored)}
    return {"status": "ok" if ready and trouble is None else "degraded", "drives_ready": ready,
            **said(why), "storage": storage, "active_job": active,
            "alarms_unacknowledged": ctx.storage.alarm_counts()["unacknowledged"],
            "uptime_s": round(time.time() - ctx.started_at, 3)}


def _fmt(v: float) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "NaN"
    if isinstance(v, float) and math.isinf(v):
        return "+Inf" if v > 0 else "-Inf"
    return repr(float(v)) if isinstance(v, float) else str(v)


class _Metrics:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def family(self, name: str, kind: str, help_: str) -> None:
        self.lines += [f"# HELP {name} {help_}", f"# TYPE {name} {kind}"]

    def sample(self, name: str, value: float, **labels: str) -> None:
        lab = ",".join(f'{k}="{v}"' for k, v in labels.items())
        self.lines.append(f"{name}{{{lab}}} {_fmt(value)}" if lab else f"{name} {_fmt(value)}")

    def text(self) -> str:
        return "\n".join(self.lines) + "\n"


@router.get("/metrics", response_class=PlainTextResponse, responses={
    **error_responses(401, 403, not_json=True),
    200: {"description": "Prometheus text exposition format 0.0.4"}},
            summary="Prometheus metrics: cycle lateness, deadline misses, bus load, jobs")
def metrics(ctx: Context = Depends(get_ctx), _: Principal = Depends(viewer)) -> PlainTextResponse:
    m = _Metrics()
    st = ctx.runner.stream_metrics()
    t = st["timing"] or {}
    h = ctx.hardware.lateness_histogram()
    m.family("moldclean_cycle_lateness_seconds", "histogram",
             "wake-up lateness of the cyclic streamer, every cycle since the drives opened")
    if h is not None:
        for bound, n in zip(h.bounds_us, h.le):
            m.sample("moldclean_cycle_lateness_seconds_bucket", n, le=_fmt(bound / 1e6))
        m.sample("moldclean_cycle_lateness_seconds_bucket", h.count, le="+Inf")
        m.sample("moldclean_cycle_lateness_seconds_sum", h.sum_us / 1e6)
        m.sample("moldclean_cycle_lateness_seconds_count", h.count)
    m.family("moldclean_job_cycle_lateness_quantile_seconds", "gauge",
             "wake-up lateness quantiles of the current or last job")
    for q, key in (("0.5", "lateness_p50_us"), ("0.99", "lateness_p99_us"),
                   ("1", "lateness_max_us")):
        value = t.get(key)
        m.sample("moldclean_job_cycle_lateness_quantile_seconds",
                 math.nan if value is None else value / 1e6, quantile=q)
    m.family("moldclean_deadline_misses_total", "counter", "cycles the streamer missed")
    m.sample("moldclean_deadline_misses_total", st["misses_total"])
    m.family("moldclean_cycles_streamed_total", "counter", "cycles acknowledged by the drives")
    m.sample("moldclean_cycles_streamed_total", st["cycles_total"])
    m.family("moldclean_bus_load_ratio", "gauge", "worst-case CAN bus load of the config (0..1)")
    m.sample("moldclean_bus_load_ratio", ctx.hardware.bus_load())
    m.family("moldclean_jobs", "gauge", "jobs by state")
    counts = ctx.storage.count_jobs_by_state()
    for s in JobState:
        m.sample("moldclean_jobs", counts.get(s.value, 0), state=s.value)
    ready, _why = ctx.hardware.readiness()
    m.family("moldclean_drives_ready", "gauge", "1 when the drives are commissioned, without fault")
    m.sample("moldclean_drives_ready", int(ready))
    return PlainTextResponse(m.text(), media_type="text/plain; version=0.0.4; charset=utf-8")
