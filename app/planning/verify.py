"""100 % check of a sampled joint stream against the machine limits.

Velocity, acceleration and jerk are read from finite differences of the sampled positions:
v_k = Δq / T, a_k = Δ²q / T², j_k = Δ³q / T³. A finite difference of a continuous motion is a
(B-spline-weighted) average of the continuous derivative, so a profile that respects a limit
continuously never exceeds it here; the only tolerance is for float rounding:

    value ≤ limit · (1 + rtol) + 2^d · 4 ε · max|q| / T^d      (d = order of the difference)

Times in messages are at the centre of the difference stencil: t0 + (k + d/2) · T.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import TypeAlias

import numpy as np
from numpy.typing import ArrayLike

from .errors import VerificationFailed
from .machine import AXES, UNITS, AxisLimits
from .path import FloatArray

#: measured per-axis maxima of a sampled stream: "v", "a", "j" → (dof,)
Peaks: TypeAlias = dict[str, FloatArray]

_EPS = np.finfo(float).eps
_QUANT = (("v", 1, "v_max"), ("a", 2, "a_max"), ("j", 3, "j_max"))


@dataclass(frozen=True)
class StreamStats:
    """Measured maxima of a sampled stream.

    n_samples : number of cycles (rows);  duration_s : (n − 1)·cycle_s [s]
    max_v, max_a, max_j : (dof,) per-axis max |v| [unit/s], |a| [unit/s²], |j| [unit/s³]
        (max_j is computed on every axis, checked only where j_max is finite)
    t_max_v, t_max_a, t_max_j : (dof,) time where each maximum occurs [s]
    q_lo, q_hi : (dof,) smallest and largest position [unit]
    """

    n_samples: int
    duration_s: float
    max_v: FloatArray
    max_a: FloatArray
    max_j: FloatArray
    t_max_v: FloatArray
    t_max_a: FloatArray
    t_max_j: FloatArray
    q_lo: FloatArray
    q_hi: FloatArray


def _tol(q: FloatArray, cycle_s: float, d: int) -> float:
    scale = float(np.max(np.abs(q))) if q.size else 0.0
    return (2.0 ** d) * 4.0 * _EPS * max(scale, 1.0) / cycle_s ** d


def stream_peaks(q: ArrayLike, cycle_s: float, limits: AxisLimits) -> tuple[Peaks, float]:
    """Per-axis peaks {"v","a","j"} → (dof,) and the uniform time stretch the stream would need
    to satisfy every finite limit (≤ 1: it already does; exact limits, rounding tolerance only)."""
    q = np.asarray(q, float)
    peaks: Peaks = {}
    need = 0.0
    dq = q
    for name, d, attr in _QUANT:
        dq = np.diff(dq, axis=0)
        pk = (np.abs(dq).max(axis=0) / cycle_s ** d if len(dq) else np.zeros(q.shape[1]))
        peaks[name] = pk
        lim = np.asarray(getattr(limits, attr), float)
        fin = np.isfinite(lim)
        if fin.any() and len(dq):
            ratio = pk[fin] / (lim[fin] + _tol(q, cycle_s, d))
            need = max(need, float(ratio.max()) ** (1.0 / d))
    return peaks, need


def distinct(value: float, limit: float) -> tuple[str, str]:
    """(value, limit) as text with just enough significant digits (≥ 6, ≤ 17) that two
    different numbers never print alike (e.g. "-180.0000001" vs "-180", "360" vs "359.9999999")."""
    for digits in range(6, 18):
        v, lim = f"{value:.{digits}g}", f"{limit:.{digits}g}"
        if v != lim or value == limit:
            return v, lim
    return repr(float(value)), repr(float(limit))


def _label(value: float, d: int, k: int, axes: Sequence[str]) -> str:
    unit = UNITS[k] if k < len(UNITS) else "unit"
    return f"{value:.6g} {unit}/s" + ("" if d == 1 else ("²" if d == 2 else "³"))


def verify_stream(q: ArrayLike, cycle_s: float, limits: AxisLimits, *,
                  layer: ArrayLike | None = None, t0_s: float = 0.0,
                  axes: Sequence[str] = AXES, rtol: float = 1e-9) -> StreamStats:
    """Check every sample of ``q`` (n, dof) [mm, mm, mm, deg] taken every ``cycle_s`` [s].

    Checks q_min ≤ q ≤ q_max, |v| ≤ v_max, |a| ≤ a_max and |j| ≤ j_max where j_max is finite.
    layer : optional (n,) int layer index per sample (named in the error)
    Raises VerificationFailed at the earliest violation (layer, time, axis, quantity, value,
    limit); returns :class:`StreamStats` otherwise.
    """
    q = np.asarray(q, float)
    n, dof = q.shape
    T = float(cycle_s)
    # (time, d, k, index, value, limit, quantity)
    hits: list[tuple[float, int, int, int, float, float, str]] = []
    lo, hi = np.asarray(limits.q_min, float), np.asarray(limits.q_max, float)
    tolq = 4 * _EPS * max(float(np.max(np.abs(q))) if n else 1.0, 1.0)
    for side, bad in (("min", q < lo - tolq), ("max", q > hi + tolq)):
        if bad.any():
            i = int(np.argmax(bad.any(axis=1)))
            k = int(np.argmax(bad[i]))
            lim = lo[k] if side == "min" else hi[k]
            hits.append((t0_s + i * T, 0, k, i, q[i, k], lim, f"q_{side}"))
    maxes: Peaks = {}
    tmax: Peaks = {}
    dq = q
    for name, d, attr in _QUANT:
        dq = np.diff(dq, axis=0)
        val = np.abs(dq) / T ** d
        if len(val) == 0:
            maxes[name] = np.zeros(dof)
            tmax[name] = np.full(dof, t0_s)
            continue
        imax = np.argmax(val, axis=0)
        maxes[name] = val[imax, np.arange(dof)]
        tmax[name] = t0_s + (imax + d / 2.0) * T
        lim = np.asarray(getattr(limits, attr), float)
        allowed = np.where(np.isfinite(lim), lim * (1.0 + rtol) + _tol(q, T, d), np.inf)
        bad = val > allowed
        if bad.any():
            i = int(np.argmax(bad.any(axis=1)))
            k = int(np.argmax(bad[i]))
            hits.append((t0_s + (i + d / 2.0) * T, d, k, i + d // 2, val[i, k], lim[k], name))
    if hits:
        t, d, k, i, value, lim, quantity = min(hits, key=lambda h: (h[0], h[1]))
        lay = None if layer is None else int(np.asarray(layer)[min(i, n - 1)])
        where = f"layer {lay} at t={t:.3f} s" if lay is not None else f"t={t:.3f} s"
        ax = axes[k] if k < len(axes) else str(k)
        if d == 0:
            unit = UNITS[k] if k < len(UNITS) else "unit"
            word = "below q_min" if quantity == "q_min" else "above q_max"
            vs, ls = distinct(value, lim)
            msg = (f"{where}: axis {ax} position {vs} {unit} {word} {ls} (by "
                   f"{abs(value - lim):.3g} {unit})")
        else:
            msg = (f"{where}: axis {ax} |{quantity}| = {_label(value, d, k, axes)} exceeds "
                   f"{quantity}_max {lim:g}")
        raise VerificationFailed(msg, layer=lay, t_s=float(t), axis=ax, value=float(value),
                                 limit=float(lim), quantity=quantity, field="trajectory")
    return StreamStats(n, (n - 1) * T, maxes["v"], maxes["a"], maxes["j"], tmax["v"],
                       tmax["a"], tmax["j"], q.min(axis=0) if n else np.zeros(dof),
                       q.max(axis=0) if n else np.zeros(dof))
