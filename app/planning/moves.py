"""Jerk-limited point-to-point moves (approach, Z step between layers, retract).

A move is a straight line in joint space, q(t) = q0 + σ(t)·(q1 − q0), with one rest-to-rest
S-curve σ: 0 → 1 shared by all axes, so every axis starts and arrives together. The S-curve
(≤ 7 phases of constant jerk) is time-optimal for the scalar limits

    V = min_k v_max_k / |Δq_k|,  A = min_k a_max_k / |Δq_k|,  J = min_k j_max_k / |Δq_k|

so no axis ever exceeds its own v/a/j. Where j_max is unset the default ramp is
j = a_max / DEFAULT_RAMP_S (50 ms from zero to full acceleration). The duration is rounded up
to whole servo cycles by a uniform time stretch (λ ≥ 1 only lowers v, a and j).
"""
from __future__ import annotations

import math
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from .errors import InfeasiblePlan, InvalidRequest
from .machine import AXES, AxisLimits
from .path import FloatArray
from .verify import distinct

DEFAULT_RAMP_S = 0.05   # [s] jerk ramp time used where j_max is not set
_MARGIN = 1e-9
TINY_MOVE = 1e-9        # [mm/deg] moves shorter than this are one cycle step

#: an S-curve: its phases of constant jerk, (duration [s], jerk)
Segments: TypeAlias = list[tuple[float, float]]


def _phase(v: float, A: float, J: float) -> tuple[float, float, float]:
    """Jerk ramp time, constant-acceleration time and distance to go from rest to speed v."""
    if v * J >= A * A:
        tj, tc = A / J, v / A - A / J
    else:
        tj, tc = math.sqrt(v / J), 0.0
    return tj, tc, v * (2 * tj + tc) / 2.0


def scurve_segments(D: float, V: float, A: float, J: float) -> Segments:
    """Rest-to-rest S-curve over distance D > 0: list of (duration [s], jerk) phases."""
    tj, tc, d = _phase(V, A, J)
    if 2 * d <= D:
        vp, tv = V, (D - 2 * d) / V
    else:
        vp = A / 2.0 * (-A / J + math.sqrt((A / J) ** 2 + 4 * D / A))
        if vp < A * A / J:
            vp = (D * math.sqrt(J) / 2.0) ** (2.0 / 3.0)
        tj, tc, _ = _phase(vp, A, J)
        tv = 0.0
    return [(tj, J), (tc, 0.0), (tj, -J), (tv, 0.0), (tj, -J), (tc, 0.0), (tj, J)]


def eval_segments(segs: Segments, t: FloatArray) -> FloatArray:
    """Position of the piecewise-constant-jerk motion from rest at 0 at times t (m,)."""
    dur = np.array([d for d, _ in segs])
    jer = np.array([j for _, j in segs])
    t0 = np.r_[0.0, np.cumsum(dur)]
    p = np.zeros(len(segs) + 1)
    v = np.zeros(len(segs) + 1)
    a = np.zeros(len(segs) + 1)
    for i, (d, j) in enumerate(segs):
        a[i + 1] = a[i] + j * d
        v[i + 1] = v[i] + a[i] * d + j * d * d / 2
        p[i + 1] = p[i] + v[i] * d + a[i] * d * d / 2 + j * d ** 3 / 6
    k = np.clip(np.searchsorted(t0, t, side="right") - 1, 0, len(segs) - 1)
    tau = np.minimum(t - t0[k], dur[k])
    pos: FloatArray = p[k] + v[k] * tau + a[k] * tau ** 2 / 2 + jer[k] * tau ** 3 / 6
    return pos


def make_move(q0: ArrayLike, q1: ArrayLike, limits: AxisLimits, cycle_s: float) -> FloatArray:
    """Sampled straight-line move from rest at q0 to rest at q1.

    q0, q1 : (dof,) [mm, mm, mm, deg];  cycle_s : servo cycle [s]
    returns : (K+1, dof) positions at t_k = k·cycle_s; row 0 is exactly q0 and row K exactly q1;
        a zero-length move returns the single row q0.
    Raises InvalidRequest on bad shapes/limits, InfeasiblePlan when an end point lies outside
    the joint range q_min..q_max (the straight line between two points inside stays inside).
    """
    q0 = np.asarray(q0, float)
    q1 = np.asarray(q1, float)
    dof = len(limits.v_max)
    if q0.shape != (dof,) or q1.shape != (dof,) or not (np.all(np.isfinite(q0))
                                                        and np.all(np.isfinite(q1))):
        raise InvalidRequest(f"move end points must be finite with shape ({dof},)", field="move")
    if not (math.isfinite(cycle_s) and cycle_s > 0):
        raise InvalidRequest(f"must be > 0, got {cycle_s!r}", field="machine.cycle_ms")
    vmax, amax = np.asarray(limits.v_max, float), np.asarray(limits.a_max, float)
    for name, arr in (("v_max", vmax), ("a_max", amax)):
        if not np.all(arr > 0):
            k = int(np.argmin(arr > 0))
            raise InvalidRequest(f"must be > 0, got {arr[k]!r}", field=f"axes.{AXES[k]}.{name}")
    for label, q in (("start", q0), ("end", q1)):
        out = (q < limits.q_min) | (q > limits.q_max)
        if out.any():
            k = int(np.argmax(out))
            lim = limits.q_min[k] if q[k] < limits.q_min[k] else limits.q_max[k]
            shown, _ = distinct(float(q[k]), float(lim))
            raise InfeasiblePlan(f"move {label} {AXES[k]} = {shown} is outside the joint range "
                                 f"[{limits.q_min[k]:g}, {limits.q_max[k]:g}] by "
                                 f"{abs(q[k] - lim):.3g}", field=f"axes.{AXES[k]}")
    dq = q1 - q0
    mov = np.abs(dq) > 0
    if not mov.any():
        return q0[None, :].copy()
    if np.abs(dq).max() < TINY_MOVE:        # far below one pulse: a single step is within limits
        return np.vstack([q0, q1])
    jmax = np.where(np.isfinite(limits.j_max), limits.j_max, amax / DEFAULT_RAMP_S)
    ad = np.abs(dq[mov])
    V, A, J = ((np.min(lim[mov] / ad)) * (1 - _MARGIN) for lim in (vmax, amax, jmax))
    segs = scurve_segments(1.0, V, A, J)
    T = sum(d for d, _ in segs)
    K = max(1, int(math.ceil(T / cycle_s * (1 - 1e-12))))
    sig = np.clip(eval_segments(segs, np.arange(K + 1, dtype=float) * (T / K)), 0.0, 1.0)
    sig[0], sig[-1] = 0.0, 1.0
    samples: FloatArray = q0[None, :] + sig[:, None] * dq[None, :]
    samples[0], samples[-1] = q0, q1
    return samples
