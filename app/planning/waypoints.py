"""Per-layer waypoints in joint space, and the choice of their number from a tolerance.

For one layer (an ``OffsetContour`` at depth d, machine z = rim_z + d) the N waypoints are the
brush-centre points at contour parameters evenly spaced by ``period/N`` (θ for polar shapes as in
the paper, wall arc length for the rounded rectangle), in the traversal direction, starting at
the START POINT.

C (joint 4) is the brush facing angle turned into a joint value by the kinematics
(facing = offset + sign·θ4, Table 1: facing = θ4) and the brush faces the OUTWARD wall normal. Over
one ccw loop the normal turns +360°, so C winds by ``w = 360·sign·direction`` degrees; C runs from
``−w/2`` to ``+w/2`` (joint 4 range ±180°): with Table 1 a ccw layer runs C −180° → +180° and a
cw layer +180° → −180°. Both start where the outward normal points along facing
``offset + 180°`` (with Table 1: the −X machine direction), i.e. at the wall's support point in
that direction — the wall point with the smallest x for Table 1 (a petal tip at θ = 180° for the
paper's 6-petal plum with phase 0, the middle of the −X side for a rounded rectangle). κ ≥ 0 at a
support point, so the normal angle is monotone near the start. C is unwrapped continuously and
ends exactly at ``C_0 + w``; x, y, z return, so the path drift is (0, 0, 0, w).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InfeasiblePlan, InvalidRequest
from .kinematics import Kinematics
from .offset import OffsetContour, contour_deviation
from .spline import SplinePath, make_path

N_MIN = 8
N_MAX = 5000


@dataclass(frozen=True)
class LayerWaypoints:
    """One layer's waypoints.

    depth_mm, z_mm : layer depth below the rim / machine z [mm]; direction : +1 ccw, −1 cw
    u : shape (N,), contour parameters; p : shape (N, 3), machine brush-centre positions [mm]
    facing_deg : shape (N,), unwrapped facing angle [deg]; q : shape (N, 4), joints
    [mm, mm, mm, deg]; drift : shape (4,), q_{N} − q_0 = (0, 0, 0, ±360)
    """

    depth_mm: float
    z_mm: float
    direction: int
    u: np.ndarray
    p: np.ndarray
    facing_deg: np.ndarray
    q: np.ndarray
    drift: np.ndarray

    @property
    def n(self) -> int:
        return int(self.u.size)


def start_parameter(contour: OffsetContour, kin: Kinematics) -> float:
    """Contour parameter of the start point: the wall support point whose outward normal points
    along facing ``kin.facing_offset_deg + 180°`` (C = ±180°)."""
    return contour.section.support_parameter(np.deg2rad(kin.facing_offset_deg + 180.0))


def make_layer_waypoints(contour: OffsetContour, kin: Kinematics, direction: int,
                         n_points: int) -> LayerWaypoints:
    """N waypoints of one layer (see module doc). direction: +1 ccw, −1 cw."""
    n = int(n_points)
    if n < 3:
        raise InvalidRequest(f"waypoints_per_layer must be ≥ 3, got {n}", field="cleaning.waypoints_per_layer")
    u0 = start_parameter(contour, kin)
    # the normal angle is unwrapped on a dense grid through the waypoints (k samples per gap),
    # so C follows the true continuous normal even where it swings back between waypoints
    k = max(1, int(np.ceil(8192 / n)))
    ud = u0 + direction * contour.period * np.arange(n * k + 1) / (n * k)
    nd = contour.normal(ud)
    phi = np.unwrap(np.arctan2(nd[:, 1], nd[:, 0]))
    turn = np.rad2deg(phi[-1] - phi[0])
    wind = 360.0 * kin.facing_sign * direction
    if abs(kin.facing_sign * turn - wind) > 1e-6:      # cannot happen for a simple closed wall
        raise InvalidRequest(f"wall normal turns {turn:g}° per loop, expected ±360°", field="mold")
    u = ud[:-1:k]
    xy = contour.point(u)
    c = -wind / 2.0 + kin.facing_sign * np.rad2deg(phi[:-1:k] - phi[0])
    facing = kin.facing_offset_deg + kin.facing_sign * c
    p = np.column_stack([xy, np.full(n, contour.z_mm)])
    q = kin.ik(p, facing)
    q[:, 3] = c                                   # exact, not re-derived
    return LayerWaypoints(contour.depth_mm, contour.z_mm, int(direction), u, p, facing, q,
                          np.array([0.0, 0.0, 0.0, wind]))


def path_deviation(path: SplinePath, contour: OffsetContour, kin: Kinematics,
                   samples_per_segment: int = 16) -> tuple[float, float]:
    """(max, rms) distance [mm] of the path's brush centre (x, y) from the true offset contour,
    sampled uniformly in s with ``samples_per_segment`` points per polynomial segment."""
    m = int(round(path.s_end)) * samples_per_segment
    s = np.arange(m + 1) * (path.s_end / m)
    p, _ = kin.fk(path(s))
    d = contour_deviation(contour, p[:, :2])
    return float(d.max()), float(np.sqrt(np.mean(d ** 2)))


def choose_waypoints(contour: OffsetContour, kin: Kinematics, direction: int, method: str,
                     tolerance_mm: float, n_max: int = N_MAX,
                     samples_per_segment: int = 16) -> tuple[LayerWaypoints, SplinePath, float]:
    """Smallest N (≥ N_MIN) whose ``method`` path stays within ``tolerance_mm`` of the contour.

    Two probes (64, 128) fit the power law dev ≈ c·N^−α, the estimate is refined by expanding
    and then bisecting (assumes dev decreases with N, which holds up to small ripples).
    Returns (waypoints, path, max deviation). Raises InfeasiblePlan(field
    "cleaning.tolerance_mm") if even ``n_max`` waypoints are not within tolerance.
    """
    cache: dict[int, tuple[bool, LayerWaypoints, SplinePath, float]] = {}

    def test(n: int):
        if n not in cache:
            wp = make_layer_waypoints(contour, kin, direction, n)
            path = make_path(method, wp.q, wp.drift)
            dev = path_deviation(path, contour, kin, samples_per_segment)[0]
            cache[n] = (dev <= tolerance_mm, wp, path, dev)
        return cache[n]

    def result(n: int):
        _, wp, path, dev = cache[n]
        return wp, path, dev

    d1, d2 = test(64)[3], test(128)[3]
    alpha = float(np.clip(np.log2(d1 / d2), 1.0, 6.0)) if d1 > 0 and d2 > 0 else 2.0
    est = 128.0 * (d2 / tolerance_mm) ** (1.0 / alpha) if d2 > 0 else N_MIN
    n = int(np.clip(np.ceil(est), N_MIN, n_max))
    if test(n)[0]:                               # walk down to a failing N
        hi, lo = n, None
        while lo is None:
            cand = max(N_MIN, int(hi * 0.93))
            if cand == hi:
                return result(hi)
            if test(cand)[0]:
                hi = cand
            else:
                lo = cand
    else:                                        # walk up to a passing N
        lo, hi = n, None
        while hi is None:
            if lo >= n_max:
                raise InfeasiblePlan(
                    f"tolerance {tolerance_mm:g} mm not reachable with {method}: {n_max} waypoints "
                    f"give {cache[lo][3]:.4g} mm", field="cleaning.tolerance_mm")
            cand = min(n_max, int(np.ceil(lo * 1.08)) + 1)
            if test(cand)[0]:
                hi = cand
            else:
                lo = cand
    while hi - lo > 1:                           # lo fails, hi passes
        mid = (lo + hi) // 2
        if test(mid)[0]:
            hi = mid
        else:
            lo = mid
    return result(hi)
