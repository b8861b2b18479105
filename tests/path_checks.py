"""Checks of a streamed target sequence against the planned one it was scaled from: every
streamed row lies on the planned path (the same points in space), whatever the rate."""
from __future__ import annotations

import numpy as np


def hermite_bow(path: np.ndarray) -> float:
    """Largest distance [counts] of the Catmull–Rom curve through ``path`` from its polyline:
    4/27 of its largest second difference (the streamer's curve between samples)."""
    d2 = np.abs(np.diff(np.asarray(path, float), 2, axis=0))
    return float(4.0 / 27.0 * d2.max()) if len(d2) else 0.0


def path_gaps(points: np.ndarray, path: np.ndarray, window: int = 64) -> np.ndarray:
    """For each of ``points`` (shape (p, m), in the order streamed), its inf-norm distance
    [counts] to the planned polyline ``path`` (shape (n, m)), searched forward from where the
    previous point was found (a stream moves forward along its path). Points before the path
    starts (a move before it) count from the first segment onwards."""
    pts = np.asarray(points, float)
    q = np.asarray(path, float)
    a, d = q[:-1], np.diff(q, axis=0)
    dd = np.einsum("ij,ij->i", d, d)
    out = np.empty(len(pts))
    k = 0
    for i, p in enumerate(pts):
        lo, hi = max(0, k - 2), min(len(a), k + window)
        rel = p[None, :] - a[lo:hi]
        t = np.where(dd[lo:hi] > 0, np.einsum("ij,ij->i", rel, d[lo:hi])
                     / np.where(dd[lo:hi] > 0, dd[lo:hi], 1), 0.0)
        t = np.clip(t, 0.0, 1.0)
        gap = np.abs(a[lo:hi] + t[:, None] * d[lo:hi] - p[None, :]).max(axis=1)
        j = int(np.argmin(gap))
        out[i] = gap[j]
        k = lo + j
    return out
