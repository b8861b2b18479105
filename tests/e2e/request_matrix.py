"""The request matrix on ``configs/gantry.toml`` and an independent check of what it writes.

Each case is a request body (the JSON a user sends). It is planned in-process through the door
a user's request takes (``PlanRequest.model_validate(body).to_job()``, ``load_settings(...)
.to_machine()``, ``make_plan``) and written with ``save_plan(plan, out, fmt="npz")``. The check
then reads only what was written (``summary.json``, ``waypoints.csv``, ``trajectory.npz``) with
numpy and compares it with the request and the machine TOML, with its own geometry (the wall
from the request's shape parameters, FK from the MD-H rows) — nothing of the planner's own
verification is used:

* the stream starts and ends at ``machine.park``; every joint stays inside ``[min, max]``;
* per-axis |v|, |a|, |j| from finite differences of the written joint positions stay within
  the machine's v_max, a_max, j_max (ratios are reported);
* pulses are the rounded absolute positions, each per-cycle step within max_pulse_rate_hz;
* every contour sample of a layer lies at the layer's z and within the stated deviation bound
  (``tolerance_mm``, or 1.0 mm without it: docs/request.md) of the brush-centre contour, measured as
  the distance to the wall polyline moved inward by ``b/2 − press`` along its normals;
* interpolating methods pass through every written waypoint (distance to the polyline of the
  samples, beyond the sagitta L²κ/8 of the longest chord on the contour's sharpest bend);
  every waypoint lies on the brush-centre contour;
* the brush faces the outward wall normal at the waypoints (C, through FK, against the direction
  from the brush centre to its nearest wall point);
* with ``direction: alternate`` C never unwinds between layers.

A refused case must be an ``InfeasiblePlan`` whose field names a geometric limit
(``GEOMETRIC_FIELDS``), never the stream verification (field ``trajectory``).
"""
from __future__ import annotations

import csv
import itertools
import json
import math
import time
import tomllib
from dataclasses import dataclass
from dataclasses import field as dc_field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

ROOT = Path(__file__).resolve().parents[2]
GANTRY = ROOT / "configs" / "gantry.toml"
SIMULATOR = ROOT / "configs" / "simulator.toml"      # the embedded default
AXES = ("x", "y", "z", "c")

SHAPES = ("round", "plum_blossom", "rounded_rectangle")
METHODS = ("improved_bspline", "bspline", "linear", "c2_spline")
DIRECTIONS = ("alternate", "ccw", "cw")
TAPERS = (-20.0, 0.0, 20.0)
PRESSES = (0.0, 10.0)
INTERPOLATING = ("improved_bspline", "linear", "c2_spline")
#: refusals for these fields are geometric (the request does not fit the machine or the wall)
GEOMETRIC_FIELDS = {
    "axes.c": "C range",
    "cleaning.max_facing_error_deg": "C range (a facing tolerance would plan it)",
    "cleaning.brush_diameter_mm": "brush reach",
    "mold.center_mm": "workspace x/y",
    "mold.rim_z_mm": "workspace z",
    "cleaning.tolerance_mm": "tolerance unreachable",
    "cleaning.waypoints_per_layer": "deviation over the 1 mm bound",
}
DEFAULT_DEVIATION_MM = 1.0          # docs/request.md: without tolerance_mm, 1.0 mm from the true contour
HIT_MM = 1e-4                       # waypoint to sampled polyline, beyond the chords' sagitta
ON_CONTOUR_MM = 1e-4                # waypoint to the brush-centre contour
RTOL = 1e-6                         # v/a/j ratio allowance for float rounding
RANGE_TOL = 1e-9                    # joint range [mm, deg]

MOLDS = {
    "round": {"shape": "round", "r0_mm": 300},
    "plum_blossom": {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50},
    "rounded_rectangle": {"shape": "rounded_rectangle", "width_mm": 800, "depth_mm": 600,
                          "corner_radius_mm": 100},
}


def body(shape: str, method: str, direction: str, taper: float = 0.0, press: float = 0.0, *,
         height: float = 140.0, brush: float = 80.0, pitch: float = 60.0,
         waypoints: int | None = None, tolerance: float | None = None, **mold_kw) -> dict:
    """A request body: 2 layers (height 140, brush 80, pitch 60: depths 40 and 100) unless told
    otherwise; the mold is centred at (1000, 900) with the rim at z 500."""
    mold = dict(MOLDS[shape], height_mm=height, taper_mm=taper, center_mm=[1000, 900],
                rim_z_mm=500, **mold_kw)
    clean = {"brush_diameter_mm": brush, "press_mm": press, "layer_pitch_mm": pitch,
             "interpolation": method, "direction": direction, "feed_mm_s": None}
    if waypoints is not None:
        clean["waypoints_per_layer"] = waypoints
    if tolerance is not None:
        clean["tolerance_mm"] = tolerance
    return {"mold": mold, "cleaning": clean}


def base_matrix() -> list[tuple[str, dict]]:
    """shapes × methods × directions × taper −/0/+ × press 0/>0, default waypoints (120)."""
    out = []
    for shape, method, direction, taper, press in itertools.product(
            SHAPES, METHODS, DIRECTIONS, TAPERS, PRESSES):
        name = f"{shape}-{method}-{direction}-taper{taper:+g}-press{press:g}"
        out.append((name, body(shape, method, direction, taper, press)))
    return out


def variant_matrix() -> list[tuple[str, dict]]:
    """waypoints_per_layer (6, 24, 400) and tolerance_mm (0.5, 0.05) for every shape × method
    (alternate, positive taper, press 10)."""
    out = []
    for shape, method in itertools.product(SHAPES, METHODS):
        for n in (6, 24, 400):
            out.append((f"{shape}-{method}-N{n}",
                        body(shape, method, "alternate", 20.0, 10.0, waypoints=n)))
        for tol in (0.5, 0.05):
            if method == "linear" and tol < 0.1:
                continue       # hundreds of rest-to-rest corners: minutes of motion, same check
            out.append((f"{shape}-{method}-tol{tol:g}",
                        body(shape, method, "alternate", 20.0, 10.0, tolerance=tol)))
    return out


def ci_subset(cases: list[tuple[str, dict]], every: int = 5) -> list[tuple[str, dict]]:
    """Every ``every``-th case (5 is coprime with the 2 presses and 3 directions and tapers, so
    every shape, method, direction, taper and press still occurs)."""
    return [c for i, c in enumerate(cases) if i % every == 0]


# --------------------------------------------------------------------------- independent model

def _link(alpha, a, theta, d):
    ca, sa, ct, st = math.cos(alpha), math.sin(alpha), math.cos(theta), math.sin(theta)
    return np.array([[ct, -st, 0, a], [ca * st, ca * ct, -sa, -sa * d],
                     [sa * st, sa * ct, ca, ca * d], [0, 0, 0, 1.0]])


class Machine:
    """What the check needs from the machine TOML, read directly."""

    def __init__(self, path: Path = GANTRY):
        cfg = tomllib.loads(Path(path).read_text())
        ax = [cfg["axes"][a] for a in AXES]
        self.cycle_s = cfg["machine"]["cycle_ms"] / 1000.0
        self.park = np.array(cfg["machine"]["park"], float)
        self.lo = np.array([a["min"] for a in ax], float)
        self.hi = np.array([a["max"] for a in ax], float)
        self.limits = {"v": np.array([a["v_max"] for a in ax], float),
                       "a": np.array([a["a_max"] for a in ax], float),
                       "j": np.array([a.get("j_max", np.inf) for a in ax], float)}
        self.ppu = np.array([a["pulses_per_unit"] for a in ax], float)
        self.max_step = np.floor(np.array([a["max_pulse_rate_hz"] for a in ax]) * self.cycle_s)
        self.rows = cfg["kinematics"]["rows"]

    def fk(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(machine xyz (n, 3) [mm], facing (n,) [deg]) by the MD-H chain; machine X, Y, Z are
        the z axes of frames 1, 2, 3. Evaluated at q = 0 and per unit step (the chain is affine
        in the prismatic joints and the facing is affine in θ4 for a gantry)."""
        def chain(qv):
            t = np.eye(4)
            frames = []
            for r, v in zip(self.rows, qv):
                d = r["d_mm"] + (v if r["joint"] == "prismatic" else 0.0)
                th = r["theta_deg"] + (v if r["joint"] == "revolute" else 0.0)
                t = t @ _link(math.radians(r["alpha_deg"]), r["a_mm"], math.radians(th), d)
                frames.append(t)
            return frames
        f0 = chain(np.zeros(4))
        axes = np.stack([f0[i][:3, 2] for i in range(3)])
        p0 = axes @ f0[3][:3, 3]
        x4 = [axes @ chain(np.array([0, 0, 0, c]))[3][:3, 0] for c in (0.0, 90.0)]
        off = math.degrees(math.atan2(x4[0][1], x4[0][0]))
        turn = (math.degrees(math.atan2(x4[1][1], x4[1][0])) - off + 180) % 360 - 180
        sign = 1.0 if turn > 0 else -1.0
        q = np.atleast_2d(q)
        return q[:, :3] @ np.eye(3) + p0, off + sign * q[:, 3]


def wall_polyline(mold: dict, depth: float, m: int = 1 << 14) -> np.ndarray:
    """Dense closed polyline (m, 2) of the wall section at ``depth`` [mm below the rim]."""
    t = mold.get("taper_mm", 0.0) * depth / mold["height_mm"]
    cx, cy = mold["center_mm"]
    th = np.arange(m) * (2 * np.pi / m)
    if mold["shape"] in ("round", "plum_blossom"):
        r = mold["r0_mm"] - t
        if mold["shape"] == "plum_blossom":
            r = r + mold["amplitude_mm"] * np.cos(mold["petals"]
                                                  * (th - np.radians(mold.get("phase_deg", 0))))
        return np.column_stack([cx + r * np.cos(th), cy + r * np.sin(th)])
    hx, hy, rc = mold["width_mm"] / 2 - t, mold["depth_mm"] / 2 - t, mold["corner_radius_mm"]
    sides = (2 * (hy - rc), 2 * (hx - rc), 2 * (hy - rc), 2 * (hx - rc))   # +X, +Y, −X, −Y
    spacing = (sum(sides) + 2 * np.pi * rc) / m
    pts = []
    for (sx, sy), a0, side in zip(((1, 1), (-1, 1), (-1, -1), (1, -1)), (0, 90, 180, 270),
                                  (1, 2, 3, 0)):
        k = max(int(0.5 * np.pi * rc / spacing), 8)
        a = np.radians(a0 + 90 * np.arange(k) / k)            # corner arc, ccw
        pts.append(np.column_stack([cx + sx * (hx - rc) + rc * np.cos(a),
                                    cy + sy * (hy - rc) + rc * np.sin(a)]))
        end = np.radians(a0 + 90)                              # then the side after it
        start = np.array([cx + sx * (hx - rc) + rc * np.cos(end),
                          cy + sy * (hy - rc) + rc * np.sin(end)])
        direction = np.array([-np.sin(end), np.cos(end)])
        ks = max(int(sides[side] / spacing), 1)
        pts.append(start + np.outer(np.arange(ks) * (sides[side] / ks), direction))
    out = np.concatenate(pts)
    turn = np.radians(mold.get("rotation_deg", 0.0))       # ccw about the mold axis
    if turn:
        c, s = np.cos(turn), np.sin(turn)
        rel = out - (cx, cy)
        out = np.column_stack([cx + c * rel[:, 0] - s * rel[:, 1], cy + s * rel[:, 0] + c * rel[:, 1]])
    return out


class BrushContour:
    """The brush-centre contour of a wall section: the dense wall polyline moved inward by
    ``o`` along its own (finite-difference) outward normals. ``nearest`` gives each point's
    distance to it and the outward wall normal there."""

    def __init__(self, wall: np.ndarray, o: float):
        t = np.roll(wall, -1, axis=0) - np.roll(wall, 1, axis=0)
        t /= np.linalg.norm(t, axis=1, keepdims=True)
        self.normal = np.column_stack([t[:, 1], -t[:, 0]])        # ccw wall: outward
        self.a = wall - o * self.normal
        self.b = np.roll(self.a, -1, axis=0)
        self.tree = cKDTree(self.a)
        seg = self.b - self.a                                     # largest curvature: turn
        ang = np.arctan2(seg[:, 1], seg[:, 0])                    # per length between segments
        turn = np.abs((np.diff(np.r_[ang, ang[:1]]) + np.pi) % (2 * np.pi) - np.pi)
        self.kappa_max = float(np.max(turn / np.linalg.norm(seg, axis=1)))

    def nearest(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(distance (n,) [mm], outward normal (n, 2)) from the four segments around the
        nearest vertex; the normal interpolated along the nearest segment between its two
        vertices' (a vertex's own normal is off by up to half the turn between vertices:
        0.07° on a 56 mm corner, as much as the planner's margin)."""
        _, j = self.tree.query(xy)
        best_d = np.full(len(xy), np.inf)
        best_n = self.normal[j].copy()
        n = len(self.a)
        for seg in ((j - 2) % n, (j - 1) % n, j, (j + 1) % n):
            a, b = self.a[seg], self.b[seg]
            ab = b - a
            t = np.clip(np.einsum("ij,ij->i", xy - a, ab) / np.einsum("ij,ij->i", ab, ab), 0, 1)
            d = np.linalg.norm(xy - (a + t[:, None] * ab), axis=1)
            nrm = (1 - t)[:, None] * self.normal[seg] + t[:, None] * self.normal[(seg + 1) % n]
            nrm /= np.linalg.norm(nrm, axis=1, keepdims=True)
            closer = d < best_d
            best_d = np.where(closer, d, best_d)
            best_n[closer] = nrm[closer]
        return best_d, best_n


_CONTOURS: dict = {}


def _brush_contour(mold: dict, depth: float, o: float) -> BrushContour:
    """Cached: the cases of a matrix share a few sections."""
    key = (json.dumps(mold, sort_keys=True), float(depth), float(o))
    if key not in _CONTOURS:
        if len(_CONTOURS) > 256:
            _CONTOURS.clear()
        _CONTOURS[key] = BrushContour(wall_polyline(mold, depth), o)
    return _CONTOURS[key]


def polyline_distance(points: np.ndarray, samples: np.ndarray) -> np.ndarray:
    """Distance of each point (n, 3) to the open polyline through ``samples`` (m, 3)."""
    tree = cKDTree(samples)
    _, j = tree.query(points)
    best = np.full(len(points), np.inf)
    for lo in (j - 1, j):
        lo = np.clip(lo, 0, len(samples) - 2)
        a, b = samples[lo], samples[lo + 1]
        ab = b - a
        den = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300)
        t = np.clip(np.einsum("ij,ij->i", points - a, ab) / den, 0, 1)
        best = np.minimum(best, np.linalg.norm(points - (a + t[:, None] * ab), axis=1))
    return best


# --------------------------------------------------------------------------- one case

@dataclass
class Outcome:
    name: str
    planned: bool
    field: str | None = None
    reason: str = ""
    seconds: float = 0.0
    deviation_mm: float = 0.0
    bound_mm: float = 0.0
    ratios: dict = dc_field(default_factory=dict)       # "v" → (dof,) peak / limit
    waypoint_miss_mm: float = 0.0
    facing_err_deg: float = 0.0
    facing_all_deg: float = 0.0                      # over every contour sample, within its bound
    problems: list = dc_field(default_factory=list)     # failed independent checks


def plan_case(name: str, req: dict, machine, out: Path, config: Path = GANTRY) -> Outcome:
    """Plan ``req`` on ``machine`` (the app's Machine from ``config``), write it to ``out``
    (npz) and check it against ``config`` read directly."""
    from app.planning.errors import InfeasiblePlan
    from app.planning.plan import make_plan
    from app.schemas import PlanRequest
    from app.storage.planfiles import save_plan

    t0 = time.perf_counter()
    try:
        plan = make_plan(PlanRequest.model_validate(req).to_job(), machine)
    except InfeasiblePlan as exc:
        return Outcome(name, False, exc.field, exc.message, time.perf_counter() - t0)
    save_plan(plan, out, fmt="npz")
    res = check_written(name, req, out, Machine(config))
    res.seconds = time.perf_counter() - t0
    return res


def _read(out: Path):
    summary = json.loads((out / "summary.json").read_text())
    with np.load(out / summary["trajectory_file"]) as z:
        traj = {k: z[k] for k in ("q", "pulses", "phase", "layer")}
    wps: dict[int, list] = {}
    with open(out / "waypoints.csv", newline="") as fh:
        for row in csv.DictReader(fh):
            wps.setdefault(int(row["layer"]), []).append(
                [float(row["x_mm"]), float(row["y_mm"]), float(row["z_mm"])])
    return summary, traj, {k: np.array(v) for k, v in wps.items()}


def check_written(name: str, req: dict, out: Path, m: Machine) -> Outcome:
    """The independent check (module doc) of the plan directory ``out``."""
    summary, tr, wps = _read(out)
    q, pulses, phase, layer = tr["q"], tr["pulses"], tr["phase"], tr["layer"]
    res = Outcome(name, True)
    bad = res.problems
    mold, clean = req["mold"], req["cleaning"]
    T = m.cycle_s
    if not (np.array_equal(q[0], m.park) and np.array_equal(q[-1], m.park)):
        bad.append("stream does not start and end at park")
    lo_x = np.min(q - m.lo, axis=0)
    hi_x = np.max(q - m.hi, axis=0)
    for k, a in enumerate(AXES):
        if lo_x[k] < -RANGE_TOL or hi_x[k] > RANGE_TOL:
            bad.append(f"axis {a} leaves its range {m.lo[k]:g}..{m.hi[k]:g}: "
                       f"{q[:, k].min()!r}..{q[:, k].max()!r}")
    d = q
    for order, qty in enumerate(("v", "a", "j"), start=1):
        d = np.diff(d, axis=0)
        peak = np.abs(d).max(axis=0) / T ** order
        lim = m.limits[qty]
        res.ratios[qty] = np.where(np.isfinite(lim), peak / lim, 0.0)
        for k in np.flatnonzero(res.ratios[qty] > 1 + RTOL):
            bad.append(f"axis {AXES[k]} |{qty}| {peak[k]:.6g} exceeds {lim[k]:g}")
    if np.abs(pulses - q * m.ppu).max() > 0.5 + 1e-6:
        bad.append("pulses are not the rounded absolute positions")
    step = np.abs(np.diff(pulses, axis=0)).max(axis=0)
    if np.any(step > m.max_step):
        bad.append(f"pulse step {step.tolist()} exceeds {m.max_step.tolist()}")
    phases = summary["phases"]
    contour = phases.index("contour")
    o = clean["brush_diameter_mm"] / 2 - clean.get("press_mm", 0.0)
    bound = clean.get("tolerance_mm") or DEFAULT_DEVIATION_MM
    res.bound_mm = bound
    xyz, facing = m.fk(q)
    layers = summary["layers"]
    depths = [lay["depth_mm"] for lay in layers]
    b, H = clean["brush_diameter_mm"], mold["height_mm"]
    if H <= b:                                       # docs/request.md: one layer at H/2
        rule = len(depths) == 1 and math.isclose(depths[0], H / 2)
    else:                                            # b/2 … H − b/2, gaps ≤ the pitch
        rule = (math.isclose(depths[0], b / 2) and math.isclose(depths[-1], H - b / 2)
                and bool(np.all(np.diff(depths) <= clean["layer_pitch_mm"] + 1e-9)))
    if not rule:
        bad.append(f"layer depths {depths} do not follow the pitch rule")
    for i, depth in enumerate(depths):
        rows = np.flatnonzero((phase == contour) & (layer == i))
        if rows.size == 0:
            bad.append(f"layer {i} has no contour samples")
            continue
        p = xyz[rows]
        if np.abs(p[:, 2] - (mold["rim_z_mm"] + depth)).max() > 1e-6:
            bad.append(f"layer {i} leaves its z {mold['rim_z_mm'] + depth:g}")
        brush = _brush_contour(mold, depth, o)
        dist, nrm_all = brush.nearest(p[:, :2])
        dev = float(dist.max())
        off = (facing[rows] - np.degrees(np.arctan2(nrm_all[:, 1], nrm_all[:, 0])) + 180.0)
        layer_facing = float(np.abs(off % 360.0 - 180.0).max())
        res.facing_all_deg = max(res.facing_all_deg, layer_facing)
        # docs/planning-geometry.md: the tolerance, and 1° between waypoints, on every cycle
        facing_bound = max(clean.get("max_facing_error_deg", 0.0), 1.0)
        if layer_facing > facing_bound + 1e-6:
            bad.append(f"layer {i}: C faces {layer_facing:.3f}° off the wall normal, more than "
                       f"{facing_bound:g}°")
        res.deviation_mm = max(res.deviation_mm, dev)
        if dev > bound + 1e-4:
            bad.append(f"layer {i} deviates {dev:.4f} mm > {bound:g} mm")
        w = wps.get(i)
        if w is None:
            bad.append(f"layer {i} has no waypoints")
            continue
        dw, nrm = brush.nearest(w[:, :2])
        if dw.max() > ON_CONTOUR_MM:
            bad.append(f"layer {i}: a waypoint is {dw.max():.3g} mm off the contour")
        if clean["interpolation"] in INTERPOLATING:
            # between two samples the path bows away from their chord by ≤ L²κ/8
            chord = float(np.linalg.norm(np.diff(p, axis=0), axis=1).max())
            sag = chord ** 2 * brush.kappa_max / 8.0
            miss = polyline_distance(w, p)
            res.waypoint_miss_mm = max(res.waypoint_miss_mm, float(miss.max()))
            if miss.max() > sag + HIT_MM:
                bad.append(f"layer {i}: the stream misses a waypoint by {miss.max():.3g} mm "
                           f"(chord sagitta {sag:.3g} mm)")
            # facing at the waypoints: the sample closest to each one, against the wall's
            # outward normal there
            _, j = cKDTree(p).query(w)
            want = np.degrees(np.arctan2(nrm[:, 1], nrm[:, 0]))
            err = np.abs((facing[rows][j] - want + 180.0) % 360.0 - 180.0)
            res.facing_err_deg = max(res.facing_err_deg, float(err.max()))  # reported
    if clean["direction"] == "alternate":            # a layer step moves no C
        step = phases.index("step")
        for i in range(1, len(depths)):
            rows = np.flatnonzero((phase == step) & (layer == i))
            if rows.size and np.ptp(q[rows[0] - 1:rows[-1] + 1, 3]) > 1e-9:
                bad.append(f"C turns {np.ptp(q[rows[0] - 1:rows[-1] + 1, 3]):.6g}° in the step "
                           f"to layer {i}")
    return res


def run_matrix(cases: list[tuple[str, dict]], tmp: Path, config: Path = GANTRY) -> list[Outcome]:
    """Plan, write and check every case on the machine ``config``; the plan directories go
    under ``tmp``."""
    from app.config.settings import load_settings

    machine = load_settings(config).to_machine()
    out = []
    for i, (name, req) in enumerate(cases):
        res = plan_case(name, req, machine, tmp / f"case{i:03d}", config)
        out.append(res)
    return out


def report(outcomes: list[Outcome], seconds: float) -> str:
    """Markdown summary: planned / refused (grouped by field and reason), worst deviation,
    worst limit ratio per quantity, waypoint misses, facing error, failed checks."""
    planned = [o for o in outcomes if o.planned]
    refused = [o for o in outcomes if not o.planned]
    lines = [f"cases: {len(outcomes)}, planned: {len(planned)}, refused: {len(refused)}, "
             f"failed independent checks: {sum(1 for o in planned if o.problems)}, "
             f"time: {seconds:.1f} s", ""]
    if refused:
        lines += ["| refused: field | reason | cases | example |", "|---|---|---|---|"]
        groups: dict[tuple, list] = {}
        for o in refused:
            key = (o.field, GEOMETRIC_FIELDS.get(o.field, "NOT GEOMETRIC"))
            groups.setdefault(key, []).append(o)
        for (fld, why), os_ in sorted(groups.items(), key=lambda kv: -len(kv[1])):
            ex = os_[0]
            short = ex.reason if len(ex.reason) <= 150 else ex.reason[:150].rsplit(" ", 1)[0] + " …"
            lines.append(f"| `{fld}` | {why} | {len(os_)} | {ex.name}: {short} |")
        lines.append("")
        for (fld, _), os_ in sorted(groups.items(), key=lambda kv: -len(kv[1])):
            lines.append(f"`{fld}`: " + ", ".join(o.name for o in os_))
        lines.append("")
    if planned:
        worst = max(planned, key=lambda o: o.deviation_mm / o.bound_mm)
        lines.append(f"worst deviation: {worst.deviation_mm:.4f} mm (bound {worst.bound_mm:g} mm,"
                     f" {worst.name}); largest: "
                     f"{max(o.deviation_mm for o in planned):.4f} mm")
        lines += ["", "| quantity | worst peak / limit | axis | case |", "|---|---|---|---|"]
        for qty in ("v", "a", "j"):
            o = max(planned, key=lambda o: float(np.max(o.ratios[qty])))
            k = int(np.argmax(o.ratios[qty]))
            lines.append(f"| {qty} | {o.ratios[qty][k]:.7f} | {AXES[k]} | {o.name} |")
        lines += ["", f"worst waypoint miss (interpolating methods): "
                  f"{max(o.waypoint_miss_mm for o in planned):.2e} mm; worst C facing error at "
                  f"a waypoint sample: {max(o.facing_err_deg for o in planned):.3f}°; "
                  f"on every contour sample (bound: the tolerance, at least 1°): "
                  f"{max(o.facing_all_deg for o in planned):.3f}° "
                  f"({max(planned, key=lambda o: o.facing_all_deg).name})"]
        slow = max(outcomes, key=lambda o: o.seconds)
        lines.append(f"slowest case: {slow.name} {slow.seconds:.2f} s")
    for o in planned:
        for p in o.problems:
            lines.append(f"CHECK FAILED {o.name}: {p}")
    return "\n".join(lines)
