"""Time scaling of a planned target sequence: controlled stops along the path (pure numpy).

The streamer does not index the target array by cycle directly: it advances a fractional index
``u`` by a rate ``r`` ∈ [0, 1] per cycle and sends the linear interpolation between samples,
rounded to absolute counts. ``r = 1`` reproduces the planned samples exactly. A hold, abort or
fault sets the goal to 0: ``r`` ramps down so that every axis decelerates *along the planned
polyline* within its acceleration limit; resume ramps it back to 1.

With q(u) the polyline, the axis velocity is r·q' and the acceleration r²·q'' + ṙ·q'. The ramp
uses, per axis, the budget a_max − r²·q'' where the planned acceleration adds to the ramp's
(in the other direction the two terms oppose and the sum stays within a_max), floored at
``MIN_BUDGET`` · a_max so a stop always progresses. Velocities never exceed the planned ones
(r ≤ 1), hence v_max holds if the plan respected it.
"""
from __future__ import annotations

import math

import numpy as np

MIN_BUDGET = 0.05


class PathScaler:
    """Iterates a planned target array under a variable rate.

    Parameters
    ----------
    targets : ndarray, shape (n, m), int64 — absolute counts per cycle per axis
    a_max : ndarray, shape (m,) — counts/s² per axis
    cycle_s : float — seconds per cycle
    """

    def __init__(self, targets: np.ndarray, a_max: np.ndarray, cycle_s: float):
        self.targets = np.ascontiguousarray(targets, dtype=np.int64)
        self.n = int(self.targets.shape[0])
        self._tf = self.targets.astype(np.float64)
        self._a = np.asarray(a_max, dtype=np.float64) * cycle_s * cycle_s  # counts/cycle²
        self.u = 0.0
        self.r = 1.0
        self.goal = 1.0
        self.emitted_end = False  # the last output row was the final sample

    @property
    def at_end(self) -> bool:
        return self.emitted_end

    @property
    def standstill(self) -> bool:
        return self.r == 0.0 and self.goal == 0.0

    def set_goal(self, goal: float) -> None:
        self.goal = 1.0 if goal >= 1.0 else 0.0

    def _rate_step(self, k: int) -> float:
        """Largest |Δr| per cycle the axis limits allow at segment k."""
        tf = self._tf
        k1 = min(k + 1, self.n - 1)
        d = tf[k1] - tf[k]
        k0 = max(k - 1, 0)
        dd = tf[k1] - 2.0 * tf[k] + tf[k0]
        # planned acceleration in the direction of the ramp's own term (-d for a slow-down)
        direction = 1.0 if self.goal > self.r else -1.0
        aligned = np.maximum(0.0, direction * np.sign(d) * dd)
        budget = np.maximum(self._a - self.r * self.r * aligned, MIN_BUDGET * self._a)
        ad = np.abs(d)
        moving = ad > 1e-12
        if not moving.any():
            return 1.0
        return float(min(1.0, np.min(budget[moving] / ad[moving])))

    def next(self) -> list[int]:
        """Targets for this cycle (Python ints), then advance ``u`` by the updated rate."""
        n = self.n
        u = self.u
        k = int(u)
        if k >= n - 1:
            self.u = float(n - 1)
            self.emitted_end = True
            out = self.targets[n - 1].tolist()
        else:
            f = u - k
            if f == 0.0:
                out = self.targets[k].tolist()
            else:
                row = self._tf[k] + f * (self._tf[k + 1] - self._tf[k])
                out = [int(math.floor(x + 0.5)) for x in row.tolist()]
        if self.r != self.goal:
            step = self._rate_step(min(k, n - 1))
            if self.goal > self.r:
                self.r = min(self.goal, self.r + step)
            else:
                self.r = max(self.goal, self.r - step)
        self.u = min(u + self.r, float(n - 1))
        return out
