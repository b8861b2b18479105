"""Work bounded before it starts: a cheap estimate of a job's stream from the request alone.

Planning is linear in the number of servo cycles (time, memory, bytes on disk), and the number
of cycles follows from the request: layers × the time one loop of the contour needs at the
fastest the machine (or the feed cap) allows. :func:`estimate_work` computes that *lower bound*
in milliseconds (two offset contours, 2049 samples each, before any profile), and
:func:`check_budget` refuses a request whose bound is already above a service limit — naming
the request field that makes it large (``cleaning.feed_mm_s``, ``cleaning.layer_pitch_mm``,
``cleaning.depths_mm``) and the limit. A lower bound never refuses a plan that would have
fitted; the real stream is longer (corners, acceleration, moves between layers), measured
1.01–2.03× on the benchmark molds, which the memory and byte figures include.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from .corners import make_brush_contour
from .errors import InvalidRequest
from .layers import make_layers
from .machine import Machine
from .offset import brush_offset_mm
from .topp import MAX_DURATION_S

if TYPE_CHECKING:  # pragma: no cover
    from .plan import CleaningJob

#: bytes of one cycle in a plan: q (4 float64) + pulses (4 int64) + phase (int8) + layer (int16)
PLAN_BYTES_PER_CYCLE = 67
#: peak planner-process bytes per real cycle (profile arrays, sampling, verification,
#: pickling back); measured 186–190 B on the 1800 mm plum at 0.6–9.6 M cycles
PLANNER_BYTES_PER_CYCLE = 200
#: real stream / lower bound, measured on the 1800 mm plum (untapered and tapered, 2 and 4 ms):
#: 2.02–2.03 where the axis limits bind (corners, C), 1.01–1.19 where the feed cap binds
STREAM_FACTOR = {False: 2.1, True: 1.2}
#: the planner process before any plan (interpreter, numpy, scipy) [bytes]
PLANNER_BASE_BYTES = 120 * 2**20
_SAMPLES = 2049
#: one contour loop longer than the profile makers' ``max_duration_s`` is infeasible there (as
#: ``limits``); refused here first, naming the feed
PROFILE_MAX_LOOP_S = MAX_DURATION_S


@dataclass(frozen=True)
class WorkLimits:
    """Service limits (``[service]`` keys); ``None`` = no limit."""

    max_cycles: int | None = None
    max_duration_s: float | None = None
    max_plan_bytes: int | None = None
    max_memory_bytes: int | None = None


@dataclass(frozen=True)
class WorkEstimate:
    """Lower bound of the stream and what it costs.

    n_layers; loop_s: seconds of one contour loop (longest section); duration_s: ≥ stream
    duration; cycles: ≥ stream cycles; plan_bytes / memory_bytes: expected on disk / planner peak.
    feed_bound: the feed cap (not an axis limit) sets loop_s; axes_loop_s: the loop without the
    feed cap (what the axis limits alone allow).
    """

    n_layers: int
    loop_s: float
    duration_s: float
    cycles: int
    plan_bytes: int
    memory_bytes: int
    feed_bound: bool
    axes_loop_s: float = 0.0


def _loop_s(job: CleaningJob, machine: Machine, depth: float,
            offset: float) -> tuple[float, bool, float]:
    contour = make_brush_contour(job.mold, depth, offset, job.allow_uncleaned)
    u = np.linspace(0.0, contour.period, _SAMPLES)
    xy = contour.point(u)
    length = float(np.sum(np.hypot(*np.diff(xy, axis=0).T)))
    n = contour.normal(u)
    turn_deg = float(np.degrees(np.sum(np.abs(np.diff(np.unwrap(np.arctan2(n[:, 1], n[:, 0])))))))
    v = machine.limits.v_max
    v_xy = float(np.hypot(v[0], v[1]))
    t_axes = max(length / v_xy, turn_deg / float(v[3]))
    if job.feed_mm_s is not None and length / job.feed_mm_s > t_axes:
        return length / job.feed_mm_s, True, t_axes
    return t_axes, False, t_axes


def estimate_work(job: CleaningJob, machine: Machine) -> WorkEstimate:
    """Lower bound of the stream of ``job`` on ``machine`` (see module doc). Raises the layer
    rules' InvalidRequest like :func:`make_plan` would."""
    layers = make_layers(job.mold.height_mm, job.brush_diameter_mm,
                         layer_pitch_mm=job.layer_pitch_mm, depths_mm=job.depths_mm,
                         direction=job.direction)
    depths = np.asarray(layers.depths_mm, float)
    offset = brush_offset_mm(job.brush_diameter_mm, job.press_mm)
    loops = [_loop_s(job, machine, float(d), offset) for d in {depths[0], depths[-1]}]
    loop_s, feed_bound, axes_loop_s = max(loops)
    duration = loop_s * len(depths)
    cycles = int(duration / machine.cycle_s)
    expected = cycles * STREAM_FACTOR[feed_bound]
    return WorkEstimate(n_layers=len(depths), loop_s=loop_s, duration_s=duration, cycles=cycles,
                        plan_bytes=int(expected * PLAN_BYTES_PER_CYCLE),
                        memory_bytes=int(PLANNER_BASE_BYTES + expected * PLANNER_BYTES_PER_CYCLE),
                        feed_bound=feed_bound, axes_loop_s=axes_loop_s)


def check_budget(job: CleaningJob, est: WorkEstimate, limits: WorkLimits) -> None:
    """Raise InvalidRequest (naming the request field and the service limit) when the lower
    bound ``est`` is already above one of ``limits``. The field is ``cleaning.feed_mm_s`` when
    the request would fit without its feed cap, else the layers (``layer_pitch_mm`` or
    ``depths_mm``)."""
    uncapped = est.axes_loop_s / est.loop_s if est.loop_s > 0 else 1.0
    for lim, value, what, name in _checks(est, limits):
        if lim is not None and value > lim:
            blame_feed = est.feed_bound and value * uncapped <= lim
            field = ("cleaning.feed_mm_s" if blame_feed else "cleaning.depths_mm"
                     if job.depths_mm is not None else "cleaning.layer_pitch_mm")
            why = (f"{est.n_layers} layers × ≥ {est.loop_s:.1f} s per loop"
                   + (f" at feed_mm_s {job.feed_mm_s:g}" if est.feed_bound else ""))
            hint = ("raise feed_mm_s" if blame_feed else "use fewer layers (a larger "
                    "layer_pitch_mm or fewer depths_mm)")
            ctx = dict(v=value, lim=lim, mb=value / 2**20, limmb=lim / 2**20)
            raise InvalidRequest(f"{what.format(**ctx)} ({why}), above {name.format(**ctx)}; "
                                 f"{hint}", field=field)
    if est.feed_bound and est.loop_s > PROFILE_MAX_LOOP_S >= est.axes_loop_s:
        raise InvalidRequest(f"one layer's loop would take at least {est.loop_s:.0f} s at "
                             f"feed_mm_s {job.feed_mm_s:g}, above the planner's "
                             f"{PROFILE_MAX_LOOP_S:g} s per loop; raise feed_mm_s",
                             field="cleaning.feed_mm_s")


def _checks(est: WorkEstimate, limits: WorkLimits
            ) -> tuple[tuple[float | None, float, str, str], ...]:
    """(limit, value, what, key) per limit; memory and bytes scale like cycles (the uncapped
    ratio applies to each)."""
    return (
        (limits.max_duration_s, est.duration_s, "the job would take at least {v:.0f} s",
         "service.max_job_duration_s {lim:g} s"),
        (limits.max_cycles, est.cycles, "the plan would have at least {v} cycles",
         "service.max_plan_cycles {lim}"),
        (limits.max_memory_bytes, est.memory_bytes,
         "planning would need about {mb:.0f} MB", "service.planner_memory_mb {limmb:.0f}"),
        (limits.max_plan_bytes, est.plan_bytes, "the plan would take about {mb:.0f} MB on disk",
         "service.max_plan_mb {limmb:.0f}"),
    )
