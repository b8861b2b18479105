"""Per-layer waypoints in joint space, and the choice of their number from a tolerance.

For one layer (an ``OffsetContour`` at depth d, machine z = rim_z + d) the N waypoints are the
brush-centre points at contour parameters evenly spaced by ``period/N`` (θ for polar shapes as in
the paper, wall arc length for the rounded rectangle), in the traversal direction, starting at
the START POINT.

C (joint 4) is the brush facing angle turned into a joint value by the kinematics
(facing = offset + sign·θ4, Table 1: facing = θ4) and the brush faces the OUTWARD wall normal.
Over one ccw loop the normal turns +360°, so C winds by ``w = 360·sign·direction`` degrees.

Where the sweep sits in the joint range ``[lo, hi]`` (mid m = (lo + hi)/2): a layer starts where
C is ``m − w/2`` and, for a convex wall, ends at ``m + w/2`` — the loop is centred in the range
(Table 1, C ±180°: a ccw layer runs C −180° → +180°, a cw layer +180° → −180°). The start point
is therefore the wall's support point whose outward normal points along facing
``offset + sign·(m − w/2)`` (Table 1, ±180°: the −X direction, the wall point with the smallest
x; a petal tip at θ = 180° for the paper's plum with phase 0, the middle of the −X side for a
rounded rectangle). κ ≥ 0 at a support point, so the normal turns forward there. Both directions
start at the same wall point, so alternating layers meet at the same C and a layer step moves
no C. C is unwrapped continuously on a dense grid and ends exactly at ``C_0 + w``; x, y, z
return, so the path drift is (0, 0, 0, w).

The C sweep of a layer is the range of the dense unwrapped normal (float noise within
``C_SNAP_DEG`` of a loop end is that end). A convex wall sweeps exactly 360°; a wall that bulges
inward (a plum's valleys) can swing back behind its start or past its end. The sweep is placed
by whole turns (k·360°, the same facing) as centrally as the range allows; a sweep wider than
the range, or one that cannot be placed inside it, refuses the plan (``InfeasiblePlan``, field
``axes.c``, naming the sweep in degrees and the range). A machine whose C range is less than one
loop (< 360°) refuses every closed layer: the brush cannot face the normal all the way round
without unwinding mid-layer, which this planner does not do.

The C channel of a layer's path (:func:`layer_path`) stays inside the layer's C sweep
(``spline.make_path(..., bounds=...)``): the method's own curve when it does, else the improved
B-spline construction with its handles clipped to the sweep (convex hull), so a plan whose
waypoints fit never leaves the range.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .errors import InfeasiblePlan, InvalidRequest
from .facing import (
    MAX_FACING_ERROR_DEG,
    facing_bound_deg,
    facing_channel,
    facing_report,
    wrap_deg,
)
from .kinematics import Kinematics
from .offset import OffsetContour, contour_deviation
from .path import FloatArray, Path
from .spline import SplinePath, make_path
from .verify import distinct

N_MIN = 8
N_MAX = 5000
#: the tolerance search keeps the sampled facing error this share below its bound
FACING_SEARCH_MARGIN = 0.05


@dataclass(frozen=True)
class LayerWaypoints:
    """One layer's waypoints.

    depth_mm, z_mm : layer depth below the rim / machine z [mm]; direction : +1 ccw, −1 cw
    u : shape (N,), contour parameters; p : shape (N, 3), machine brush-centre positions [mm]
    facing_deg : shape (N,), unwrapped facing angle [deg]; q : shape (N, 4), joints
    [mm, mm, mm, deg]; drift : shape (4,), q_{N} − q_0 = (0, 0, 0, ±360)
    c_sweep : (lo, hi), the range of C over the layer's loop on the dense normal [deg]
    """

    depth_mm: float
    z_mm: float
    direction: int
    u: FloatArray
    p: FloatArray
    facing_deg: FloatArray
    q: FloatArray
    drift: FloatArray
    c_sweep: tuple[float, float] = (-180.0, 180.0)

    @property
    def n(self) -> int:
        return int(self.u.size)


#: C values closer than this to a loop end are that end (float noise of the unwrap) [deg]
C_SNAP_DEG = 1e-9
#: starts whose overshoots differ by less than this are equally good (the default is kept) [deg]
START_TIE_DEG = 1e-3
#: a start point whose normal is this close to the facing of c_start faces it [deg]
START_FACES_DEG = 1e-6
#: the C axis: its joint index in q and its name in messages and error fields
C_AXIS = 3


#: dense samples per loop for the unwrapped normal (C sweep)
DENSE = 8192


def _normal_deg(contour: OffsetContour, u: FloatArray) -> FloatArray:
    """Unwrapped angle the brush is to face (the outward normal, ``OffsetContour.facing``)
    along increasing u, shape like u [deg]."""
    nd = contour.facing(u)
    return np.rad2deg(np.unwrap(np.arctan2(nd[:, 1], nd[:, 0])))


def swing_excess(contour: OffsetContour, a: float) -> float:
    """How much more than 360° the normal sweeps over a loop that starts and ends at u = a
    (either direction) [deg]: how far it runs ahead of φ(a) over the loop behind a plus how
    far it swings back behind φ(a) over the loop ahead (0 for a convex wall)."""
    u = a + contour.period * np.arange(-DENSE, DENSE + 1) / DENSE
    phi = _normal_deg(contour, u)
    phi = phi - phi[DENSE]
    return float(max(phi[:DENSE + 1].max(), 0.0) - min(phi[DENSE:].min(), 0.0))


def start_parameter(contour: OffsetContour, kin: Kinematics, c_deg: float = -180.0) -> float:
    """Contour parameter of the start point: the wall support point whose outward normal points
    along the facing of joint value ``c_deg`` (default −180°: Table 1's −X direction)."""
    facing = kin.facing_offset_deg + kin.facing_sign * c_deg
    return contour.support_parameter(np.deg2rad(facing))


def layer_start(contour: OffsetContour, kin: Kinematics, c_range: tuple[float, float],
                max_facing_error_deg: float = 0.0) -> float:
    """Contour parameter where every layer of this section starts (either direction).

    The wall support point facing C = ``mid − 180°·sign`` (``start_parameter``) when the
    normal's sweep from there fits the C range or no tolerance is allowed. Otherwise the point
    from which the sweep leaves the range least (:func:`least_overshoot_start`): where the wall
    bulges inward the span of the normal over one loop depends on where the loop starts, and C
    held at the range's ends turns away from the normal by as much as the sweep passes them.
    """
    u0 = start_parameter(contour, kin, c_start_deg(kin, 1, c_range))
    if max_facing_error_deg <= 0.0:
        return u0
    u_best, over_best, over0 = least_overshoot_start(contour, kin, c_range, u0)
    return u0 if over0 <= over_best + START_TIE_DEG else u_best


def least_overshoot_start(contour: OffsetContour, kin: Kinematics, c_range: tuple[float, float],
                          u_default: float) -> tuple[float, float, float]:
    """(u, overshoot there, overshoot from ``u_default``) [contour parameter, deg, deg]: the
    start of the loop, on the dense grid, from which the normal's C sweep — placed by whole turns
    — leaves ``c_range`` least. Ties go to the start nearest ``u_default``."""
    from scipy.ndimage import maximum_filter1d, minimum_filter1d

    lo, hi = float(c_range[0]), float(c_range[1])
    u = u_default + contour.period * np.arange(2 * DENSE + 1) / DENSE
    c = kin.facing_sign * (_normal_deg(contour, u) - kin.facing_offset_deg)  # C, by whole turns
    half = DENSE // 2                                   # windows of DENSE + 1 samples from i
    c_min = minimum_filter1d(c, DENSE + 1, origin=-half)[:DENSE]
    c_max = maximum_filter1d(c, DENSE + 1, origin=-half)[:DENSE]
    over = np.full(DENSE, np.inf)
    for dk in (-1, 0, 1):
        k = np.round(((lo + hi) / 2.0 - (c_min + c_max) / 2.0) / 360.0) + dk
        over = np.minimum(over, np.maximum.reduce([lo - (c_min + 360.0 * k),
                                                   c_max + 360.0 * k - hi,
                                                   np.zeros(DENSE)]))
    best = float(over.min())
    near = np.minimum(np.arange(DENSE), DENSE - np.arange(DENSE))     # grid steps from default
    i = int(np.argmin(np.where(over <= best + START_TIE_DEG, near, DENSE)))
    return float(np.mod(u[i], contour.period)), float(over[i]), float(over[0])


def _snap_ends(c: FloatArray, a: float, b: float) -> FloatArray:
    """Values within C_SNAP_DEG outside [min(a, b), max(a, b)] set onto that end."""
    lo, hi = min(a, b), max(a, b)
    c = np.where((c < lo) & (c > lo - C_SNAP_DEG), lo, c)
    return np.where((c > hi) & (c < hi + C_SNAP_DEG), hi, c)


def place_c_sweep(c_rel: FloatArray, c_start: float, c_range: tuple[float, float], depth_mm: float,
                  direction: int, max_facing_error_deg: float = 0.0) -> float:
    """Whole-turn shift (k·360°) of a layer's C sweep: the start value ``c_start + k·360``
    whose sweep ``c_start + k·360 + [min c_rel, max c_rel]`` leaves ``c_range`` least, the most
    central of those. Where it still leaves the range, C is held at the range's end and turns
    away from the normal by as much as the sweep passes the end; more than
    ``max_facing_error_deg`` raises InfeasiblePlan naming the tolerance that would plan it
    (module doc)."""
    lo, hi = float(c_range[0]), float(c_range[1])
    a, b = float(c_rel.min()), float(c_rel.max())
    k0 = int(np.round(((lo + hi) / 2.0 - (c_start + (a + b) / 2.0)) / 360.0))
    over, c0 = min((max(lo - (c_start + 360.0 * k + a), c_start + 360.0 * k + b - hi, 0.0),
                    abs(k - k0), c_start + 360.0 * k) for k in (k0, k0 - 1, k0 + 1))[::2]
    if over <= max_facing_error_deg + C_SNAP_DEG:
        return c0
    span, have = b - a, hi - lo
    why = ("less than one loop (360 deg): a closed wall cannot be cleaned facing its "
           "normal" if have < 360.0 else
           "the sweep is wider than the range" if span > have + C_SNAP_DEG else
           "the sweep cannot be placed inside the range by whole turns")
    need_s, have_s = distinct(span, have)
    need_tol = np.ceil(over * 10.0 - 1e-9) / 10.0
    fixable = have >= 360.0 and need_tol <= MAX_FACING_ERROR_DEG   # C still winds one loop
    hint = (f"; with cleaning.max_facing_error_deg at least {need_tol:.1f} (now "
            f"{max_facing_error_deg:g}) C stays inside its range and turns at most that far "
            "from the wall normal" if fixable else "")
    raise InfeasiblePlan(
        f"axis c needs {need_s} deg of range for the layer at depth {depth_mm:g} mm "
        f"({'ccw' if direction > 0 else 'cw'}: the wall normal sweeps C over "
        f"{c0 + a:.6f}..{c0 + b:.6f} deg); it has {have_s} deg ({lo:.10g}..{hi:.10g} deg): "
        f"{why}{hint}",
        field="cleaning.max_facing_error_deg" if fixable else "axes.c")


def c_start_deg(kin: Kinematics, direction: int, c_range: tuple[float, float]) -> float:
    """C where a layer in ``direction`` starts so that a one-loop sweep is centred in c_range."""
    return (float(c_range[0]) + float(c_range[1])) / 2.0 - 180.0 * kin.facing_sign * direction


def make_layer_waypoints(contour: OffsetContour, kin: Kinematics, direction: int,
                         n_points: int, c_range: tuple[float, float] = (-180.0, 180.0),
                         u_start: float | None = None,
                         max_facing_error_deg: float = 0.0) -> LayerWaypoints:
    """N waypoints of one layer (see module doc). direction: +1 ccw, −1 cw; c_range : the C
    joint's (q_min, q_max) [deg]; u_start : the start point's contour parameter if already
    known (``start_parameter``); max_facing_error_deg : how far C may turn from the normal
    where the sweep leaves c_range (``place_c_sweep``, which raises InfeasiblePlan beyond it)."""
    n = int(n_points)
    if n < 3:
        raise InvalidRequest(f"waypoints_per_layer must be ≥ 3, got {n}", field="cleaning.waypoints_per_layer")
    wind = 360.0 * kin.facing_sign * direction
    c_start = c_start_deg(kin, direction, c_range)
    u0 = (layer_start(contour, kin, c_range, max_facing_error_deg) if u_start is None
          else float(u_start))
    # the normal angle is unwrapped on a dense grid through the waypoints (k samples per gap),
    # so C follows the true continuous normal even where it swings back between waypoints
    k = max(1, int(np.ceil(DENSE / n)))
    ud = u0 + direction * contour.period * np.arange(n * k + 1) / (n * k)
    nd = contour.facing(ud)
    phi = np.unwrap(np.arctan2(nd[:, 1], nd[:, 0]))
    turn = np.rad2deg(phi[-1] - phi[0])
    if abs(kin.facing_sign * turn - wind) > 1e-6:      # cannot happen for a simple closed wall
        raise InvalidRequest(f"wall normal turns {turn:g}° per loop, expected ±360°", field="mold")
    c_rel = kin.facing_sign * np.rad2deg(phi - phi[0])
    c_rel[0], c_rel[-1] = 0.0, wind
    c_rel = _snap_ends(c_rel, 0.0, wind)
    # the start's own C: c_start where the start faces it, else the normal there by whole turns
    turn0 = float(wrap_deg((float(np.rad2deg(phi[0])) - kin.facing_offset_deg) * kin.facing_sign
                           - c_start))
    if abs(turn0) > START_FACES_DEG:                   # a start chosen by least_overshoot_start
        c_start += turn0
    c0 = place_c_sweep(c_rel, c_start, c_range, contour.depth_mm, direction,
                       max_facing_error_deg)
    sweep = (max(c0 + float(c_rel.min()), float(c_range[0])),
             min(c0 + float(c_rel.max()), float(c_range[1])))         # snap noise only
    c = np.clip(c0 + c_rel[:-1:k], *sweep)
    u = ud[:-1:k]
    xy = contour.point(u)
    facing = kin.facing_offset_deg + kin.facing_sign * c
    p = np.column_stack([xy, np.full(n, contour.z_mm)])
    q = kin.ik(p, facing)
    q[:, C_AXIS] = c                                   # exact, not re-derived
    return LayerWaypoints(contour.depth_mm, contour.z_mm, int(direction), u, p, facing, q,
                          np.array([0.0, 0.0, 0.0, wind]), sweep)


def layer_path(method: str, wp: LayerWaypoints, contour: OffsetContour,
               kin: Kinematics) -> SplinePath:
    """The layer's joint path by ``method``: x, y, z the method's own; C inside the C sweep
    (module doc), facing the normal where the brush actually is (``facing.facing_channel``;
    for ``linear`` too: its chords stop at every waypoint, but a C interpolated along a chord
    is up to 3° off the normal where a chord crosses a rectangle's corner)."""
    path = make_path(method, wp.q, wp.drift, bounds={C_AXIS: wp.c_sweep})
    return facing_channel(path, wp.q[:, C_AXIS], contour, kin, wp.c_sweep, wp.u)


def path_deviation(path: Path, contour: OffsetContour, kin: Kinematics,
                   samples_per_segment: int = 16) -> tuple[float, float]:
    """(max, rms) distance [mm] of the path's brush centre (x, y) from the true offset contour,
    sampled uniformly in s with ``samples_per_segment`` points per polynomial segment."""
    d = contour_deviation(contour, kin.fk(_samples(path, samples_per_segment))[0][:, :2])
    return float(d.max()), float(np.sqrt(np.mean(d ** 2)))


def path_facing_error(path: Path, contour: OffsetContour, kin: Kinematics,
                      samples_per_segment: int = 16) -> float:
    """Worst facing error [deg] of the path sampled as in :func:`path_deviation`, where the
    brush touches the wall (``facing.facing_report``)."""
    return facing_report(contour, kin, _samples(path, samples_per_segment)).max_deg


def _samples(path: Path, per_segment: int) -> FloatArray:
    m = int(round(path.s_end)) * per_segment
    q: FloatArray = path(np.arange(m + 1) * (path.s_end / m))
    return q


def choose_waypoints(contour: OffsetContour, kin: Kinematics, direction: int, method: str,
                     tolerance_mm: float, n_max: int = N_MAX, samples_per_segment: int = 16,
                     c_range: tuple[float, float] = (-180.0, 180.0),
                     max_facing_error_deg: float = 0.0
                     ) -> tuple[LayerWaypoints, SplinePath, float]:
    """Smallest N (≥ N_MIN) whose ``method`` path stays within ``tolerance_mm`` of the contour
    and faces the wall within the facing bound (``facing.facing_bound_deg``, less
    :data:`FACING_SEARCH_MARGIN`: the plan checks it on every cycle, the search on samples).

    Two probes (64, 128) fit the power law dev ≈ c·N^−α, the estimate is refined by expanding
    and then bisecting (assumes dev decreases with N, which holds up to small ripples).
    Returns (waypoints, path, max deviation). Raises InfeasiblePlan(field
    "cleaning.tolerance_mm") if even ``n_max`` waypoints are not within tolerance.
    """
    cache: dict[int, tuple[bool, LayerWaypoints, SplinePath, float]] = {}
    u_start = layer_start(contour, kin, c_range, max_facing_error_deg)
    facing_limit = facing_bound_deg(max_facing_error_deg) * (1.0 - FACING_SEARCH_MARGIN)

    def test(n: int) -> tuple[bool, LayerWaypoints, SplinePath, float]:
        if n not in cache:
            wp = make_layer_waypoints(contour, kin, direction, n, c_range, u_start,
                                      max_facing_error_deg)
            path = layer_path(method, wp, contour, kin)
            dev = path_deviation(path, contour, kin, samples_per_segment)[0]
            ok = dev <= tolerance_mm and (
                path_facing_error(path, contour, kin, samples_per_segment) <= facing_limit)
            cache[n] = (ok, wp, path, dev)
        return cache[n]

    def result(n: int) -> tuple[LayerWaypoints, SplinePath, float]:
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
                dev_lo = cache[lo][3]
                why = (f"give {dev_lo:.4g} mm" if dev_lo > tolerance_mm else
                       f"keep it but face the wall more than {facing_limit:.3g}° away")
                raise InfeasiblePlan(
                    f"tolerance {tolerance_mm:g} mm not reachable with {method}: {n_max} waypoints "
                    f"{why}", field="cleaning.tolerance_mm")
            cand = min(n_max, int(np.ceil(lo * 1.08)) + 1)
            if test(cand)[0]:
                hi = cand
            else:
                lo = cand
    assert lo is not None and hi is not None     # each walk ends with both set
    while hi - lo > 1:                           # lo fails, hi passes
        mid = (lo + hi) // 2
        if test(mid)[0]:
            hi = mid
        else:
            lo = mid
    return result(hi)
