"""A jog's motion on one axis: the time-optimal rest-to-rest profile under v, a and j limits.

The profile is the classic seven-phase S-curve (jerk +J, 0, −J while accelerating, a cruise,
and the mirror while braking); where the distance is too short for the full speed or the full
acceleration, the peak is lowered until the phases fit. Without a jerk limit the jerk phases
vanish (a trapezoid). Sampled once per cycle from rest at 0 to rest at the distance, exactly.
"""
from __future__ import annotations

import math

import numpy as np

from .errors import InvalidRequest


def s_curve_phases(distance: float, v: float, a: float, j: float | None) -> list[tuple[float, float]]:
    """(duration [s], jerk [units/s³]) of each phase from rest to rest over ``distance`` ≥ 0.

    v, a, j : the limits [units/s, units/s², units/s³]. Without ``j`` three phases of constant
    acceleration +a, 0, −a (their jerk given as 0; :func:`make_jog_profile` steps the
    acceleration).
    """
    if distance <= 0.0:
        return []
    if j is None:
        t_a = v / a
        if v * t_a > distance:  # triangle: never reaches v
            v = math.sqrt(distance * a)
            t_a = v / a
        t_v = (distance - v * t_a) / v
        return [(t_a, 0.0), (t_v, 0.0), (t_a, 0.0)]
    if v * j >= a * a:
        t_j = a / j
        t_a = v / a + t_j
    else:
        t_j = math.sqrt(v / j)
        t_a = 2.0 * t_j
    if v * t_a > distance:  # the two ramps alone are longer than the way: a lower peak
        vp = (-a * a / j + math.sqrt((a * a / j) ** 2 + 4.0 * a * distance)) / 2.0
        if vp * j >= a * a:
            v, t_j, t_a = vp, a / j, vp / a + a / j
        else:
            v = (distance * math.sqrt(j) / 2.0) ** (2.0 / 3.0)
            t_j = math.sqrt(v / j)
            t_a = 2.0 * t_j
    t_v = max(0.0, (distance - v * t_a) / v)
    t_c = max(0.0, t_a - 2.0 * t_j)
    return [(t_j, j), (t_c, 0.0), (t_j, -j), (t_v, 0.0), (t_j, -j), (t_c, 0.0), (t_j, j)]


def make_jog_profile(distance: float, v: float, a: float, j: float | None,
                     cycle_s: float) -> np.ndarray:
    """Positions [units] from 0 to ``distance`` (either sign), one per cycle, shape (n,).

    The first sample is 0 and the last exactly ``distance``; velocity ≤ v, acceleration ≤ a,
    jerk ≤ j (if given) between samples. Refused (``InvalidRequest``) for non-positive limits.
    """
    for name, value in (("v", v), ("a", a), ("cycle_s", cycle_s)):
        if not (math.isfinite(value) and value > 0):
            raise InvalidRequest(f"{name} must be positive and finite, got {value!r}", field=name)
    if j is not None and not (math.isfinite(j) and j > 0):
        raise InvalidRequest(f"j must be positive and finite, got {j!r}", field="j")
    sign = 1.0 if distance >= 0 else -1.0
    d = abs(float(distance))
    phases = s_curve_phases(d, v, a, j)
    if not phases:
        return np.zeros(1)
    # the state (p, v, a) at each phase start; without j the acceleration steps per phase
    acc_steps = [a, 0.0, -a] if j is None else [0.0] * len(phases)
    starts, states = [0.0], [(0.0, 0.0, 0.0)]
    t = 0.0
    p = vel = acc = 0.0
    for (dur, jerk), step in zip(phases, acc_steps):
        acc = step if j is None else acc
        p, vel, acc = (p + vel * dur + acc * dur ** 2 / 2 + jerk * dur ** 3 / 6,
                       vel + acc * dur + jerk * dur ** 2 / 2, acc + jerk * dur)
        t += dur
        starts.append(t)
        states.append((p, vel, acc))
    total = t
    n = int(math.ceil(total / cycle_s - 1e-9)) + 1
    ts = np.minimum(np.arange(n) * cycle_s, total)
    k = np.clip(np.searchsorted(np.array(starts), ts, side="right") - 1, 0, len(phases) - 1)
    tau = ts - np.array(starts)[k]
    p0 = np.array([s[0] for s in states])[k]
    v0 = np.array([s[1] for s in states])[k]
    a0 = np.array(acc_steps)[k] if j is None else np.array([s[2] for s in states])[k]
    jk = np.array([ph[1] for ph in phases])[k]
    pos = p0 + v0 * tau + a0 * tau ** 2 / 2 + jk * tau ** 3 / 6
    pos[-1] = d
    out: np.ndarray = sign * np.clip(pos, 0.0, d)
    return out
