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
        self.m = int(self.targets.shape[1])
        self._tf = self.targets.astype(np.float64)
        self._a = np.asarray(a_max, dtype=np.float64) * cycle_s * cycle_s  # counts/cycle²
        # The cycle thread reads rows through flat memoryviews: a slice's ``tolist()`` gives
        # Python ints/floats directly (no per-row ndarray, no numpy scalars, no extra copy of
        # the whole plan); the arithmetic below is the same IEEE double sequence as numpy's.
        self._flat = self.targets.reshape(-1).data
        self._flat_f = self._tf.reshape(-1).data
        self._a_list = self._a.tolist()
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
        """Largest |Δr| per cycle the axis limits allow at segment k.

        Per axis i with d = q[k+1] − q[k], dd = q[k+1] − 2·q[k] + q[k−1] (clamped at the ends):
        budget = max(a − r²·max(0, ±sign(d)·dd), MIN_BUDGET·a) and the step is
        min(1, min over moving axes of budget / |d|). Plain floats: 4 axes are cheaper in
        Python than through numpy's per-call overhead (this runs every cycle of a ramp)."""
        m = self.m
        tf = self._flat_f
        n = self.n
        k1 = min(k + 1, n - 1)
        k0 = max(k - 1, 0)
        q1 = tf[k1 * m:k1 * m + m].tolist()
        q = tf[k * m:k * m + m].tolist()
        q0 = tf[k0 * m:k0 * m + m].tolist()
        # planned acceleration in the direction of the ramp's own term (-d for a slow-down)
        direction = 1.0 if self.goal > self.r else -1.0
        rr = self.r * self.r
        best = math.inf
        for i, a in enumerate(self._a_list):
            x = q[i]
            d = q1[i] - x
            ad = abs(d)
            if ad > 1e-12:
                dd = q1[i] - 2.0 * x + q0[i]
                aligned = direction * (1.0 if d > 0.0 else -1.0) * dd
                if aligned < 0.0:
                    aligned = 0.0
                budget = a - rr * aligned
                floor = MIN_BUDGET * a
                if budget < floor:
                    budget = floor
                step = budget / ad
                if step < best:
                    best = step
        if best == math.inf:
            return 1.0
        return min(1.0, best)

    def next(self) -> list[int]:
        """Targets for this cycle (Python ints), then advance ``u`` by the updated rate."""
        n = self.n
        m = self.m
        u = self.u
        k = int(u)
        if k >= n - 1:
            self.u = float(n - 1)
            self.emitted_end = True
            out = self._flat[(n - 1) * m:n * m].tolist()
        else:
            f = u - k
            if f == 0.0:
                out = self._flat[k * m:k * m + m].tolist()
            else:
                a = self._flat_f[k * m:k * m + m].tolist()
                b = self._flat_f[k * m + m:k * m + 2 * m].tolist()
                out = [int(math.floor(x + f * (y - x) + 0.5)) for x, y in zip(a, b)]
        if self.r != self.goal:
            step = self._rate_step(min(k, n - 1))
            if self.goal > self.r:
                self.r = min(self.goal, self.r + step)
            else:
                self.r = max(self.goal, self.r - step)
        self.u = min(u + self.r, float(n - 1))
        return out
