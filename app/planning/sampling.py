"""Time laws → servo-cycle samples: the moving-average (FIR) of a schedule and the sampling with
a uniform stretch to whole cycles.

A *time law* here is any callable ``at(t)`` mapping times (m,) [s] to path parameters (m,) that is
monotone from s = 0 at t = 0 to s_end at t = duration. Both helpers depend only on the ``Path``
protocol (``path(s, order)``, ``s_end``) and on :class:`app.planning.topp.Schedule`'s arrays
(s, x = ṡ², u = s̈, t at gridpoints).

* :func:`filtered_schedule` — box filter of width W over s(t) of a piecewise-quadratic schedule,
  exact (through the antiderivative), pieces split at rest points. The average of a monotone s(t)
  is monotone, so the filtered motion stays on the path; ṡ, s̈ become continuous and
  s⃛ = (s̈(t) − s̈(t − W)) / W is bounded. Each piece starts and ends at rest with s̈ = 0.
* :func:`sample_schedule` — sample ``at`` at K + 1 equally spaced times (K whole cycles), measure
  the stream (``verify.stream_peaks``) and grow K until every finite v/a/j limit (and the chord
  speed cap) holds on the *sampled* stream.
"""
from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import TypeAlias

import numpy as np

from .errors import InfeasiblePlan
from .machine import AxisLimits
from .path import FloatArray, Path
from .topp import Schedule
from .verify import Peaks, stream_peaks

#: a time law: times (m,) [s] → path parameters (m,) (module doc)
TimeLaw: TypeAlias = Callable[[FloatArray], FloatArray]

#: stretch attempts; retry k adds a safety factor 1 + STRETCH_PAD·(2^k − 1) on top of the
#: measured excess (sampled peaks move with the sample phase, so an exact rescale can miss)
STRETCH_TRIES, STRETCH_PAD = 12, 1e-4


def sample_schedule(path: Path, at: TimeLaw, duration: float, cycle_s: float,
                    limits: AxisLimits, feed_mm_s: float | None = None,
                    feed_axes: Sequence[int] = (0, 1, 2)
                    ) -> tuple[FloatArray, FloatArray, int, float, Peaks]:
    """Sample ``at`` stretched to a whole number of cycles K ≥ ⌈duration / cycle_s⌉; grow the
    stretch until the sampled stream is within limits (and the chord speed on ``feed_axes``
    within ``feed_mm_s`` [mm/s]).

    duration : length of the time law [s];  cycle_s : servo cycle [s]
    Returns (s (K+1,), q (K+1, dof), K, stretch λ = K·cycle_s / duration, peaks dict).
    Raises InfeasiblePlan if STRETCH_TRIES stretches do not suffice (not seen in practice).
    """
    K = max(1, int(math.ceil(duration / cycle_s * (1.0 - 1e-12))))
    worst = math.inf
    for attempt in range(STRETCH_TRIES):
        lam = K * cycle_s / duration
        tk = np.arange(K + 1, dtype=float) * (duration / K)
        s = at(tk)
        s[0], s[-1] = 0.0, float(path.s_end)
        q = path(s, 0)
        peaks, worst = stream_peaks(q, cycle_s, limits)
        if feed_mm_s is not None and K > 0:
            chord = np.linalg.norm(np.diff(q[:, list(feed_axes)], axis=0), axis=1).max()
            worst = max(worst, chord / cycle_s / feed_mm_s)
        if worst <= 1.0:
            return s, q, K, lam, peaks
        K = max(K + 1, int(math.ceil(K * worst * (1.0 + STRETCH_PAD * (2.0 ** attempt - 1.0)))))
    raise InfeasiblePlan(f"sampled stream still exceeds limits by {worst:.6g}×", field="profile")


def _antiderivative(sched: Schedule, c: float) -> FloatArray:
    """(n+1,) gridpoint values of S̃(t) = ∫_0^t (s(τ) − c·τ) dτ (subtracting c·τ keeps S̃ small)."""
    dt = np.diff(sched.t)
    sd = np.sqrt(sched.x[:-1])
    inc = sched.s[:-1] * dt + sd * dt ** 2 / 2 + sched.u * dt ** 3 / 6 - c * (
        sched.t[1:] ** 2 - sched.t[:-1] ** 2) / 2
    S: FloatArray = np.r_[0.0, np.cumsum(inc)]
    return S


def filtered_schedule(sched: Schedule, W: float,
                      rests: FloatArray) -> tuple[TimeLaw, float, TimeLaw]:
    """Moving average of width ``W`` [s] over s(t) of ``sched`` (finite duration), split at the
    path parameters ``rests`` (r,) where the schedule is at rest.

    Returns (at, duration_s, to_filtered): ``at(t)`` the filtered time law (times (m,) [s] →
    s (m,)), its duration = base duration + W per piece, and ``to_filtered(t_base)`` mapping a
    base time to the filtered time at which the window's right edge is there.
    """
    T = sched.duration_s
    c = float(sched.s[-1]) / T
    S = _antiderivative(sched, c)
    rsd = np.sqrt(sched.x)

    def S_of(t: FloatArray) -> FloatArray:      # t within [0, T]
        i = np.clip(np.searchsorted(sched.t, t, side="right") - 1, 0, len(sched.u) - 1)
        tau = t - sched.t[i]
        return (S[i] + sched.s[i] * tau + rsd[i] * tau ** 2 / 2
                + sched.u[i] * tau ** 3 / 6 - c * (t ** 2 - sched.t[i] ** 2) / 2)

    tr = np.interp(rests, sched.s, sched.t) if rests.size else np.zeros(0)
    bounds: FloatArray = np.r_[0.0, tr, T]                    # piece boundaries in base time
    s_bounds = np.interp(bounds, sched.t, sched.s)
    starts = np.r_[0.0, np.cumsum(np.diff(bounds) + W)][:-1]   # filtered piece start times

    def at(t: FloatArray) -> FloatArray:
        t = np.asarray(t, float)
        p = np.clip(np.searchsorted(starts, t, side="right") - 1, 0, len(bounds) - 2)
        tb = bounds[p] + (t - starts[p])          # base time of the window's right edge
        hi = np.minimum(tb, bounds[p + 1])
        lo = np.maximum(tb - W, bounds[p])
        s_lo, s_hi = s_bounds[p], s_bounds[p + 1]
        inside = (S_of(hi) - S_of(lo)) + c * (hi ** 2 - lo ** 2) / 2
        before = s_lo * np.maximum(bounds[p] - (tb - W), 0.0)
        after = s_hi * np.maximum(tb - bounds[p + 1], 0.0)
        s: FloatArray = np.clip((inside + before + after) / W, s_lo, s_hi)
        return s

    def to_filtered(tb: FloatArray) -> FloatArray:
        return tb + W * np.clip(np.searchsorted(bounds, tb, side="right") - 1, 0,
                                len(bounds) - 2)

    return at, float(bounds[-1] + W * (len(bounds) - 1)), to_filtered
