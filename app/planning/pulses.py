"""Joint positions → integer command pulses, by rounding the ABSOLUTE position every cycle.

``round(q · pulses_per_unit)`` is at most ½ pulse from the exact target at every cycle and cannot
drift, however long the stream; accumulating rounded (or truncated) increments drifts without
bound (motion-planning.md §1d: 57 pulses per layer, 5.7 mm after 100 layers).
"""
from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike

from .errors import InfeasiblePlan, InvalidRequest
from .machine import AXES
from .path import IntArray

INT32_MIN, INT32_MAX = -(2 ** 31), 2 ** 31 - 1


def to_pulses(q: ArrayLike, pulses_per_unit: ArrayLike, max_pulses_per_cycle: ArrayLike, *,
              axes: Sequence[str] = AXES, t0_cycle: int = 0) -> IntArray:
    """Integer pulse targets per cycle.

    q : (n, dof) joint positions [mm, mm, mm, deg], one row per servo cycle
    pulses_per_unit : (dof,) [pulses/mm, …, pulses/deg];  max_pulses_per_cycle : (dof,)
    t0_cycle : cycle number of row 0 (named in errors)
    returns : (n, dof) int64, each value inside int32, |Δ| ≤ max_pulses_per_cycle per cycle
    Raises InvalidRequest on bad shapes, InfeasiblePlan naming axis, cycle and value when a
    target is outside int32 or a per-cycle step is larger than the drive accepts.
    """
    q = np.asarray(q, float)
    ppu = np.asarray(pulses_per_unit, float)
    mpc = np.asarray(max_pulses_per_cycle, float)
    if q.ndim != 2 or ppu.shape != (q.shape[1],) or mpc.shape != (q.shape[1],):
        raise InvalidRequest(f"shapes q {q.shape}, pulses_per_unit {ppu.shape}, "
                             f"max_pulses_per_cycle {mpc.shape} do not match", field="pulses")
    if not np.all(np.isfinite(q)):
        i, k = np.argwhere(~np.isfinite(q))[0]
        raise InvalidRequest(f"position is not finite at cycle {t0_cycle + i} axis {axes[k]}",
                             field="trajectory")
    if not (np.all(ppu > 0) and np.all(np.isfinite(ppu)) and np.all(mpc > 0)):
        raise InvalidRequest("pulses_per_unit and max_pulses_per_cycle must be > 0",
                             field="axes.pulses_per_unit")
    raw = np.rint(q * ppu)
    out = (raw < INT32_MIN) | (raw > INT32_MAX)
    if out.any():
        i, k = np.argwhere(out)[0]
        raise InfeasiblePlan(f"axis {axes[k]} at cycle {t0_cycle + i}: target {raw[i, k]:.0f} "
                             f"pulses ({q[i, k]:.6g}) is outside int32", field=f"axes.{axes[k]}")
    p: IntArray = raw.astype(np.int64)
    if len(p) > 1:
        step = np.abs(np.diff(p, axis=0))
        bad = step > mpc
        if bad.any():
            i, k = np.argwhere(bad)[0]
            raise InfeasiblePlan(
                f"axis {axes[k]} at cycle {t0_cycle + i + 1}: step of {step[i, k]} pulses per "
                f"cycle exceeds max_pulses_per_cycle {mpc[k]:g}", field=f"axes.{axes[k]}")
    return p
