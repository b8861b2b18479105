"""Orchestration: a cleaning job on a machine → a verified, pulse-quantized servo stream.

mold → layers → reach and workspace checks → per layer: offset contour, waypoints, path,
time-optimal profile → approach / steps / retract → one stream sampled every cycle →
integer pulses → 100 % verification (limits, v/a/j, contour deviation, waypoint hits).
A plan that fails any check is refused, naming layer, time, axis and value.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, TypeAlias

import numpy as np

from .corners import check_reach, make_brush_contour
from .errors import InfeasiblePlan, VerificationFailed
from .facing import (
    MAX_FACING_ERROR_DEG,
    FacingReport,
    along_path,
    facing_bound_deg,
    facing_report,
)
from .jerk import DEFAULT_WINDOW_FACTORS, JerkOptions
from .layers import Layers, make_layers, own_bands_mm
from .machine import AXES, Machine
from .mold import Mold
from .offset import brush_offset_mm, contour_deviation, project
from .path import FloatArray, IntArray
from .profile import make_profile
from .pulses import to_pulses
from .travel import TravelFrame, chain_moves, make_transfer, make_travel_frame
from .verify import StreamStats, stream_peaks, verify_stream
from .waypoints import C_AXIS, choose_waypoints, layer_path, make_layer_waypoints

PHASES = ("approach", "contour", "step", "retract")
APPROACH, CONTOUR, STEP, RETRACT = range(4)
INTERPOLATING = ("improved_bspline", "linear", "c2_spline")
#: without tolerance_mm, a path farther than this from the true contour is refused [mm]
DEFAULT_DEVIATION_LIMIT_MM = 1.0
#: what a valid plan warns about: code → English template (the summary's ``warnings`` text and
#: ``warning_codes``; part of the service's reason table, app/reasons.py)
WARNINGS = {
    "plan.off_waypoints": "traditional B-spline: the path does not pass through the waypoints "
                          "(max deviation {deviation_mm} mm)",
    "plan.pitch_fitted": "layer pitch {pitch_mm} mm (requested ≤ {requested_mm} mm) so the "
                         "first and last layers sit flush with rim and bottom",
}
WAYPOINT_HIT_MM = 1e-6
#: a facing error this close above its bound is the bound (float noise of the projection) [deg]
FACING_SNAP_DEG = 1e-6
#: a sampled position this close outside a joint limit is float noise of the evaluation (the
#: paths never leave the range by construction) and is set onto the limit [mm, deg]
RANGE_SNAP = 1e-9

#: the JSON-ready summary of a plan: numbers, strings, lists and nested objects by key
Summary: TypeAlias = dict[str, Any]


@dataclass(frozen=True)
class CleaningJob:
    """A validated request (built by ``app.schemas.PlanRequest.to_job``)."""

    mold: Mold
    brush_diameter_mm: float
    press_mm: float = 0.0
    layer_pitch_mm: float | None = None
    depths_mm: tuple[float, ...] | None = None
    interpolation: str = "improved_bspline"
    waypoints_per_layer: int | None = 120
    tolerance_mm: float | None = None
    feed_mm_s: float | None = None
    direction: str = "alternate"
    max_facing_error_deg: float = 0.0
    allow_uncleaned: bool = False


@dataclass(frozen=True)
class Plan:
    """The planned stream, one row per servo cycle.

    q : (K, 4) joint [mm, mm, mm, deg];  pulses : (K, 4) int64 (what the drives get)
    phase : (K,) int8 index into PHASES;  layer : (K,) int16 (−1 outside layers)
    layer_cycles : (L, 2) first and end (exclusive) cycle of each layer's contour
    waypoints : per layer (N, 3) brush-centre waypoints, machine frame [mm]
    travel : the frame used for safe moves (mold axis, travel height)
    summary : JSON-ready totals and per-layer figures
    """

    cycle_s: float
    q: FloatArray
    pulses: IntArray
    phase: IntArray
    layer: IntArray
    layer_cycles: IntArray
    waypoints: list[FloatArray]
    travel: TravelFrame
    summary: Summary

    @property
    def t_s(self) -> FloatArray:
        return np.arange(len(self.q), dtype=float) * self.cycle_s


@dataclass(frozen=True)
class _Layer:
    index: int
    depth_mm: float
    direction: int
    p_waypoints: FloatArray
    q: FloatArray            # (n, 4) contour samples, at rest at both ends
    dev_max: float
    dev_rms: float
    t_dev_max: float
    binding_axis: str
    binding: dict[str, float]
    n_waypoints: int
    waypoint_error_mm: float | None
    facing: FacingReport
    uncleaned_wall_mm: float = 0.0


@dataclass
class _LayerCache:
    """What later layers of a plan reuse: a planned layer per (direction, N) of an untapered
    mold (same section, only z differs), the N the tolerance search chose per direction, and
    the jerk options the first profile settled on."""

    layers: dict[tuple[int, int], _Layer] = field(default_factory=dict)
    jerk_options: JerkOptions | None = None
    chosen: dict[int, int] = field(default_factory=dict)   # direction → N the tolerance chose


def _axis_dict(values: Iterable[float]) -> dict[str, float]:
    return {a: float(v) for a, v in zip(AXES, values)}


def _c_range(machine: Machine) -> tuple[float, float]:
    return float(machine.limits.q_min[C_AXIS]), float(machine.limits.q_max[C_AXIS])


def _snap_to_range(q: FloatArray, machine: Machine) -> FloatArray:
    """Positions within RANGE_SNAP outside a joint limit set onto it; shape kept."""
    lo, hi = machine.limits.q_min, machine.limits.q_max
    q = np.where((q < lo) & (q > lo - RANGE_SNAP), lo, q)
    return np.where((q > hi) & (q < hi + RANGE_SNAP), hi, q)


def _check_workspace(job: CleaningJob, machine: Machine, depths: FloatArray,
                     offset: float, directions: IntArray) -> None:
    """Every brush-centre point of every layer must map inside the joint range, and the C sweep
    of the first and last layer must fit the C range (cheap, before any profile is computed;
    every layer's own waypoints check C again)."""
    kin, lim = machine.kinematics, machine.limits
    for d in (depths[0], depths[-1]):
        contour = make_brush_contour(job.mold, float(d), offset, job.allow_uncleaned)
        for direction in sorted(set(int(v) for v in directions)):
            make_layer_waypoints(contour, kin, direction, 8, _c_range(machine),
                                 max_facing_error_deg=job.max_facing_error_deg)
        u = np.linspace(0.0, contour.period, 2049)
        xy = contour.point(u)
        p = np.column_stack([xy, np.full(len(u), contour.z_mm)])
        q = kin.ik(p, np.zeros(len(u)))
        for k, name in enumerate(AXES[:3]):
            lo, hi = q[:, k].min(), q[:, k].max()
            if lo < lim.q_min[k] - 1e-9 or hi > lim.q_max[k] + 1e-9:
                field = "mold.rim_z_mm" if k == 2 else "mold.center_mm"
                raise InfeasiblePlan(
                    f"mold outside the workspace: axis {name} needs {lo:.3f}..{hi:.3f} mm at "
                    f"depth {d:g} mm, its range is {lim.q_min[k]:g}..{lim.q_max[k]:g} mm",
                    field=field)


def _reused(job: CleaningJob, machine: Machine, index: int, depth: float, direction: int,
            cache: _LayerCache) -> _Layer | None:
    """The layer of an untapered mold planned before in the same direction (the same section:
    only z differs), moved to this depth; None if there is none yet."""
    if job.mold.taper_mm != 0:
        return None
    n = job.waypoints_per_layer if job.tolerance_mm is None else cache.chosen.get(direction)
    base = cache.layers.get((direction, n)) if n else None
    if base is None:
        return None
    p = base.p_waypoints.copy()
    p[:, 2] = float(job.mold.z_at(depth))
    q = base.q.copy()
    q[:, 2] = machine.kinematics.ik(p[:1], [0.0])[0, 2]
    return _Layer(index, depth, direction, p, q, base.dev_max, base.dev_rms, base.t_dev_max,
                  base.binding_axis, base.binding, base.n_waypoints, base.waypoint_error_mm,
                  base.facing, base.uncleaned_wall_mm)


def _plan_layer(job: CleaningJob, machine: Machine, index: int, depth: float, direction: int,
                offset: float, cache: _LayerCache) -> _Layer:
    again = _reused(job, machine, index, depth, direction, cache)
    if again is not None:
        return again
    kin = machine.kinematics
    contour = make_brush_contour(job.mold, depth, offset, job.allow_uncleaned)
    if job.tolerance_mm is not None:
        wp, path, _ = choose_waypoints(contour, kin, direction, job.interpolation,
                                       job.tolerance_mm, c_range=_c_range(machine),
                                       max_facing_error_deg=job.max_facing_error_deg)
        cache.chosen[direction] = wp.n
    else:
        wp = make_layer_waypoints(contour, kin, direction, job.waypoints_per_layer or 120,
                                  _c_range(machine),
                                  max_facing_error_deg=job.max_facing_error_deg)
        path = layer_path(job.interpolation, wp, contour, kin)
    key = (direction, wp.n) if job.mold.taper_mm == 0 else None
    prof = make_profile(path, machine.limits, machine.cycle_s, feed_mm_s=job.feed_mm_s,
                        jerk_options=cache.jerk_options)
    if prof.jerk and cache.jerk_options is None:
        # neighbouring sections differ only by the taper: the filter window that won on the
        # first layer wins on the others too, so later layers try only that one
        windows = [w for w, _ in prof.jerk["candidates"]]
        won = DEFAULT_WINDOW_FACTORS[windows.index(prof.jerk["window_s"])]
        cache.jerk_options = {"window_factors": (won,)}
    q_layer = _snap_to_range(prof.q, machine)
    p_xyz, _ = kin.fk(q_layer)
    # where the brush is (its facing and deviation), seeded by where the path is at each cycle
    u, dist = project(contour, p_xyz[:, :2], seed=along_path(path, wp.u, prof.s))
    dev = contour_deviation(contour, p_xyz[:, :2]) if contour.closed_form else dist
    k = int(np.argmax(dev))
    hit = None
    if job.interpolation in INTERPOLATING:
        hit = float(np.max(np.abs(path(path.waypoint_s)[:, :3] - wp.q[:, :3])))
    layer = _Layer(index, depth, direction, wp.p, q_layer, float(dev[k]),
                   float(np.sqrt(np.mean(dev ** 2))), k * machine.cycle_s, prof.binding_axis,
                   {kk: float(v) for kk, v in prof.binding.items()}, wp.n, hit,
                   facing_report(contour, kin, q_layer, u), contour.uncleaned_wall_mm)
    if key is not None:
        cache.layers[key] = layer
    return layer


def _check_layer(job: CleaningJob, layer: _Layer, t0: float, cycle_s: float) -> None:
    limit = job.tolerance_mm if job.tolerance_mm is not None else DEFAULT_DEVIATION_LIMIT_MM
    if layer.dev_max > limit:
        t = t0 + layer.t_dev_max
        hint = ("set more waypoints_per_layer or a tolerance_mm" if job.tolerance_mm is None
                else "the tolerance search did not converge")
        raise VerificationFailed(
            f"layer {layer.index} at t={t:.3f} s: brush path deviates {layer.dev_max:.4f} mm "
            f"from the true contour, limit {limit:g} mm ({job.interpolation}, "
            f"{layer.n_waypoints} waypoints; {hint})", layer=layer.index, t_s=t, axis="xy",
            value=layer.dev_max, limit=limit, quantity="deviation",
            field="cleaning.tolerance_mm" if job.tolerance_mm else "cleaning.waypoints_per_layer")
    bound = facing_bound_deg(job.max_facing_error_deg)
    f = layer.facing
    if f.max_deg > bound + FACING_SNAP_DEG:
        t = t0 + f.at_cycle * cycle_s
        need = float(np.ceil(f.max_deg * 10.0 - 1e-9) / 10.0)
        hint = (f"; with cleaning.max_facing_error_deg at least {need:.1f}" if
                need <= MAX_FACING_ERROR_DEG else "")
        raise VerificationFailed(
            f"layer {layer.index} at t={t:.3f} s: the brush faces {f.max_deg:.3f}° away from "
            f"the wall normal, {f.at_path_mm:.0f} mm along the layer at (x, y) = "
            f"({f.at_xy_mm[0]:.1f}, {f.at_xy_mm[1]:.1f}) mm, limit {bound:g}° "
            f"({job.interpolation}, {layer.n_waypoints} waypoints; set more "
            f"waypoints_per_layer{hint})", layer=layer.index, t_s=t, axis="c",
            value=f.max_deg, limit=bound, quantity="facing",
            field="cleaning.max_facing_error_deg")
    if layer.waypoint_error_mm is not None and layer.waypoint_error_mm > WAYPOINT_HIT_MM:
        raise VerificationFailed(
            f"layer {layer.index}: path misses a waypoint by {layer.waypoint_error_mm:.3g} mm",
            layer=layer.index, t_s=t0, axis="xyz", value=layer.waypoint_error_mm,
            limit=WAYPOINT_HIT_MM, quantity="waypoint", field="cleaning.interpolation")


def make_plan(job: CleaningJob, machine: Machine) -> Plan:
    """Plan, sample, quantize and verify a whole cleaning job. Raises InvalidRequest or
    InfeasiblePlan (incl. VerificationFailed) naming the field; returns a verified Plan."""
    layers = make_layers(job.mold.height_mm, job.brush_diameter_mm,
                         layer_pitch_mm=job.layer_pitch_mm, depths_mm=job.depths_mm,
                         direction=job.direction)
    depths = np.asarray(layers.depths_mm, float)
    check_reach(job.mold, depths, job.brush_diameter_mm, job.press_mm, job.allow_uncleaned)
    offset = brush_offset_mm(job.brush_diameter_mm, job.press_mm)
    _check_workspace(job, machine, depths, offset, layers.directions)
    frame = make_travel_frame(machine, job.mold.center_mm, job.mold.rim_z_mm)
    if frame.below_travel_height(machine.park_q):
        raise InfeasiblePlan("machine.park is below the travel height above this mold's rim",
                             field="machine.park")

    cache = _LayerCache()
    planned = [_plan_layer(job, machine, i, float(d), int(s), offset, cache)
               for i, (d, s) in enumerate(zip(depths, layers.directions))]

    pieces: list[tuple[FloatArray, int, int]] = []     # (rows, phase, layer)
    pieces.append((make_transfer(machine.park_q, planned[0].q[0], machine, frame), APPROACH, -1))
    for i, lay in enumerate(planned):
        if i:
            prev = planned[i - 1].q[-1]
            pieces.append((chain_moves([prev, lay.q[0]], machine), STEP, i))
        pieces.append((lay.q, CONTOUR, i))
    pieces.append((make_transfer(planned[-1].q[-1], machine.park_q, machine, frame),
                   RETRACT, -1))

    q, phase, layer_of, layer_cycles = _concatenate(pieces, len(planned))
    t_layer0 = layer_cycles[:, 0] * machine.cycle_s
    for lay, t0 in zip(planned, t_layer0):
        _check_layer(job, lay, float(t0), machine.cycle_s)
    stats = verify_stream(q, machine.cycle_s, machine.limits, layer=layer_of)
    pulses = to_pulses(q, machine.pulses_per_unit, machine.max_pulses_per_cycle)
    summary = _summary(job, machine, planned, q, phase, layer_cycles, stats, frame, layers)
    return Plan(machine.cycle_s, q, pulses, phase, layer_of, layer_cycles,
                [lay.p_waypoints for lay in planned], frame, summary)


def _concatenate(pieces: list[tuple[FloatArray, int, int]], n_layers: int
                 ) -> tuple[FloatArray, IntArray, IntArray, IntArray]:
    rows, phases, layers = [], [], []
    layer_cycles = np.zeros((n_layers, 2), dtype=np.int64)
    n = 0
    for k, (r, ph, li) in enumerate(pieces):
        r = r if k == 0 else r[1:]              # each piece starts where the previous ended
        if ph == CONTOUR:                       # from the at-rest start sample (the join)
            layer_cycles[li] = (max(n - 1, 0), n + len(r))
        rows.append(r)
        phases.append(np.full(len(r), ph, np.int8))
        layers.append(np.full(len(r), li if ph in (CONTOUR, STEP) else -1, np.int16))
        n += len(r)
    return (np.concatenate(rows), np.concatenate(phases), np.concatenate(layers), layer_cycles)


def _summary(job: CleaningJob, machine: Machine, planned: list[_Layer], q: FloatArray,
             phase: IntArray, layer_cycles: IntArray, stats: StreamStats, frame: TravelFrame,
             layers: Layers) -> Summary:
    T = machine.cycle_s
    xyz = machine.kinematics.fk(q)[0]
    step_len = np.linalg.norm(np.diff(xyz, axis=0), axis=1)
    per_layer: list[Summary] = []
    own = own_bands_mm(job.mold.height_mm, job.brush_diameter_mm,
                       [lay.depth_mm for lay in planned])
    notes: list[tuple[str, dict[str, str]]] = []  # (code of WARNINGS, its values)
    for lay, (a, b), band in zip(planned, layer_cycles, own):
        peaks, _ = stream_peaks(q[a:b], T, machine.limits)
        per_layer.append({
            "index": lay.index, "depth_mm": lay.depth_mm, "z_mm": float(xyz[a, 2]),
            "direction": "ccw" if lay.direction > 0 else "cw",
            "waypoints": lay.n_waypoints, "first_cycle": int(a), "end_cycle": int(b),
            "duration_s": (int(b) - int(a) - 1) * T,
            "path_length_mm": float(step_len[a:b - 1].sum()),
            "max_v": _axis_dict(peaks["v"]), "max_a": _axis_dict(peaks["a"]),
            "max_j": _axis_dict(peaks["j"]),
            "max_deviation_mm": lay.dev_max, "rms_deviation_mm": lay.dev_rms,
            "waypoint_error_mm": lay.waypoint_error_mm,
            "binding": lay.binding_axis, "binding_shares": lay.binding,
            "facing": lay.facing.to_json(),
            "uncleaned_wall_mm": round(lay.uncleaned_wall_mm, 3),
            "uncleaned_mm2": round(lay.uncleaned_wall_mm * band, 1),
        })
    if job.interpolation == "bspline":
        notes.append(("plan.off_waypoints",
                      {"deviation_mm": f"{max(lay.dev_max for lay in planned):.3f}"}))
    if layers.pitch_mm is not None and job.layer_pitch_mm and layers.pitch_mm < job.layer_pitch_mm - 1e-9:
        notes.append(("plan.pitch_fitted", {"pitch_mm": f"{layers.pitch_mm:.3f}",
                                            "requested_mm": f"{job.layer_pitch_mm:g}"}))
    by_phase = {name: float(np.count_nonzero(phase == k) * T) for k, name in enumerate(PHASES)}
    return {
        "n_layers": len(planned), "n_cycles": int(len(q)), "cycle_s": T,
        "duration_s": (len(q) - 1) * T, "phase_durations_s": by_phase,
        "phases": list(PHASES), "axes": list(AXES),
        "interpolation": job.interpolation, "direction": job.direction,
        "brush_offset_mm": brush_offset_mm(job.brush_diameter_mm, job.press_mm),
        "layer_pitch_mm": layers.pitch_mm,
        "path_length_mm": float(step_len.sum()),
        "contour_length_mm": float(sum(lay["path_length_mm"] for lay in per_layer)),
        "max_v": _axis_dict(stats.max_v), "max_a": _axis_dict(stats.max_a),
        "max_j": _axis_dict(stats.max_j),
        "limits": {"v_max": _axis_dict(machine.limits.v_max),
                   "a_max": _axis_dict(machine.limits.a_max),
                   "j_max": {a: (float(v) if np.isfinite(v) else None)
                             for a, v in zip(AXES, machine.limits.j_max)}},
        "q_min": _axis_dict(stats.q_lo), "q_max": _axis_dict(stats.q_hi),
        "max_deviation_mm": max(lay.dev_max for lay in planned),
        "max_facing_error_deg": round(max(lay.facing.max_deg for lay in planned), 4),
        "facing_bound_deg": facing_bound_deg(job.max_facing_error_deg),
        "uncleaned_mm2": round(sum(lay["uncleaned_mm2"] for lay in per_layer), 1),
        "travel": {"center_mm": [float(v) for v in frame.center_xy],
                   "safe_z_mm": frame.safe_z_mm},
        "pulses_per_unit": _axis_dict(machine.pulses_per_unit),
        "layers": per_layer, "warnings": [WARNINGS[c].format(**a) for c, a in notes],
        "warning_codes": [{"code": c, "args": a} for c, a in notes],
    }
