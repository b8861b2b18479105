"""Optimality benchmark of the time parameterization on one plum-blossom layer.

Layer: r = 500 + 50 cos 6θ mm around (1000, 900), N = 120 waypoints evenly in θ, joint path from
app.planning.spline (improved B-spline, and c2_spline for the jerk runs), v_max 250 mm/s and
a_max 1000 mm/s² on X and Y (Z, C not binding), 1 ms cycle, feed cap off.

Compares make_profile with toppra (same path, knot-aligned grid, constant-acceleration
parametrizer), the paper's equal-time-per-segment schedule (uniformly scaled) and a constant
tangential feed; every schedule is sampled at 1 ms and its limit violations counted from finite
differences. Then the jerk-limited runs (j_max 10 000 mm/s³ on X, Y).

Run:  python3 bench/bench_optimality.py
"""
from __future__ import annotations

import sys
import time
from pathlib import Path as FsPath

import numpy as np

sys.path.insert(0, str(FsPath(__file__).resolve().parents[1]))

from app.planning.machine import AxisLimits  # noqa: E402
from app.planning.profile import make_profile  # noqa: E402
from app.planning.spline import make_path  # noqa: E402
from app.planning.verify import verify_stream  # noqa: E402

T = 1e-3
N = 120
V = np.array([250.0, 250.0, 100.0, 1e4])
A = np.array([1000.0, 1000.0, 500.0, 1e5])
BIG = np.full(4, 1e6)
LIM = AxisLimits(V, A, np.full(4, np.inf), -BIG, BIG)
LIM_J = AxisLimits(V, A, np.array([1e4, 1e4, np.inf, np.inf]), -BIG, BIG)


def waypoints():
    th = np.arange(N) * 2 * np.pi / N
    r = 500 + 50 * np.cos(6 * th)
    return np.column_stack([1000 + r * np.cos(th), 900 + r * np.sin(th), np.full(N, 300.0),
                            np.rad2deg(th)])


def violations(q, lim):
    """Number of sampled v/a(/j) values above their limit (same tolerance as verify_stream)."""
    n, d = 0, q
    for order, attr in ((1, "v_max"), (2, "a_max"), (3, "j_max")):
        d = np.diff(d, axis=0)
        L = np.asarray(getattr(lim, attr))
        fin = np.isfinite(L)
        tol = 2 ** order * 4 * np.finfo(float).eps * np.abs(q).max() / T ** order
        n += int((np.abs(d[:, fin]) / T ** order > L[fin] * (1 + 1e-9) + tol).sum())
    return n


def peak_a(q):
    return float(np.abs(np.diff(q[:, :2], 2, axis=0)).max() / T ** 2)


def deviation(q):
    """Max distance of the sampled xy points from the true contour r(θ) (Newton on θ)."""
    x, y = q[:, 0] - 1000, q[:, 1] - 900
    th = np.arctan2(y, x)
    for _ in range(30):   # minimise |p(θ) − x|² over θ
        r = 500 + 50 * np.cos(6 * th)
        dr = -300 * np.sin(6 * th)
        d2r = -1800 * np.cos(6 * th)
        px, py = r * np.cos(th), r * np.sin(th)
        tx, ty = dr * np.cos(th) - r * np.sin(th), dr * np.sin(th) + r * np.cos(th)
        ax_ = d2r * np.cos(th) - 2 * dr * np.sin(th) - r * np.cos(th)
        ay_ = d2r * np.sin(th) + 2 * dr * np.cos(th) - r * np.sin(th)
        g1 = (px - x) * tx + (py - y) * ty
        g2 = tx * tx + ty * ty + (px - x) * ax_ + (py - y) * ay_
        th = th - g1 / g2
    r = 500 + 50 * np.cos(6 * th)
    return float(np.hypot(r * np.cos(th) - x, r * np.sin(th) - y).max())


def sample_const_sdot(path, c):
    K = int(np.ceil(path.s_end / c / T))
    s = np.linspace(0.0, path.s_end, K + 1)
    return path(s)


def baseline_equal_time(path):
    """Paper: equal time per B-spline segment (ṡ constant), uniformly scaled until v/a hold."""
    s = np.linspace(0, path.s_end, 200001)
    d1, d2 = np.abs(path(s, 1)).max(axis=0), np.abs(path(s, 2)).max(axis=0)
    with np.errstate(divide="ignore"):
        c = min(np.min(V / d1), np.min(np.sqrt(A / d2)))
    q = sample_const_sdot(path, c)
    return (len(q) - 1) * T, q


def baseline_const_feed(path, feed=250.0):
    """CNC style: constant tangential xy speed along arc length, capped so v/a hold."""
    s = np.linspace(0, path.s_end, 400001)
    d1 = path(s, 1)
    sp = np.linalg.norm(d1[:, :2], axis=1)
    length = np.r_[0, np.cumsum((sp[1:] + sp[:-1]) / 2 * np.diff(s))]
    # per-axis derivatives w.r.t. arc length: q_l = q'/|p'|, q_ll = (q'' − q_l (q_l·q''))/|p'|²
    d2 = path(s, 2)
    ql = d1 / sp[:, None]
    qll = (d2 - ql * np.sum(ql[:, :2] * d2[:, :2], axis=1)[:, None]) / sp[:, None] ** 2
    f = min(feed, np.min(V[:2] / np.abs(ql[:, :2]).max(axis=0)),
            np.min(np.sqrt(A[:2] / np.abs(qll[:, :2]).max(axis=0))))
    K = int(np.ceil(length[-1] / f / T))
    l_k = np.linspace(0, length[-1], K + 1)
    q = path(np.interp(l_k, length, s))
    return (len(q) - 1) * T, q, f


def toppra_run(path, per_segment=64):
    import toppra
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    toppra.setup_logging("WARNING")

    class TP(toppra.interpolator.AbstractGeometricPath):
        def __call__(self, s, order=0):
            return path(np.atleast_1d(s), order)

        @property
        def dof(self):
            return 4

        @property
        def path_interval(self):
            return np.array([0.0, path.s_end])

    grid = np.linspace(0, path.s_end, len(path.breakpoints) * 0 + int(path.s_end) * per_segment
                       + 1)
    cv = constraint.JointVelocityConstraint(np.column_stack([-V, V]))
    ca = constraint.JointAccelerationConstraint(np.column_stack([-A, A]))
    inst = algo.TOPPRA([cv, ca], TP(), gridpoints=grid, parametrizer="ParametrizeConstAccel")
    t0 = time.perf_counter()
    traj = inst.compute_trajectory(0, 0)
    el = time.perf_counter() - t0
    q = traj(np.arange(0, traj.duration, T))
    return traj.duration, q, el, len(grid)


def timed(f, reps=5):
    best, out = np.inf, None
    for _ in range(reps):
        t0 = time.perf_counter()
        out = f()
        best = min(best, time.perf_counter() - t0)
    return out, best


def main():
    qw = waypoints()
    drift = np.array([0.0, 0.0, 0.0, 360.0])
    imp = make_path("improved_bspline", qw, drift)
    c2 = make_path("c2_spline", qw, drift)

    ref_T, ref_q, ref_el, ref_n = toppra_run(imp, 64)
    k16_T, k16_q, k16_el, k16_n = toppra_run(imp, 16)
    pr, el = timed(lambda: make_profile(imp, LIM, T))
    verify_stream(pr.q, T, LIM)                         # raises on any violation
    eq_T, eq_q = baseline_equal_time(imp)
    cf_T, cf_q, cf_f = baseline_const_feed(imp)

    print("## v/a only: one plum layer, improved B-spline, N = 120, 1 ms\n")
    print("| schedule | duration [s] | vs toppra 64/seg | sampled violations | peak xy a [mm/s²] "
          "| planning [ms] | gridpoints |")
    print("|---|---|---|---|---|---|---|")
    rows = [
        ("toppra, 64 per segment (converged), const-accel parametrizer", ref_T, ref_q,
         ref_el * 1e3, ref_n),
        ("toppra, 16 per segment (knot-aligned)", k16_T, k16_q, k16_el * 1e3, k16_n),
        (f"**make_profile** ({pr.grid.intervals_per_segment} per segment + refinement), "
         "whole cycles", pr.duration_s, pr.q, el * 1e3, pr.grid.n_intervals + 1),
        ("make_profile, continuous optimum before rounding to cycles", pr.optimal_s, None,
         None, None),
        ("paper: equal time per segment, uniformly scaled", eq_T, eq_q, None, None),
        (f"constant tangential feed {cf_f:.1f} mm/s (CNC style)", cf_T, cf_q, None, None),
    ]
    for name, dur, q, ms, n in rows:
        viol = "–" if q is None else str(violations(q, LIM))
        pa = "–" if q is None else f"{peak_a(q):.4f}"
        print(f"| {name} | {dur:.4f} | {dur / ref_T:.5f} | {viol} | {pa} | "
              f"{'–' if ms is None else f'{ms:.1f}'} | {'–' if n is None else n} |")
    print("\nbinding shares (make_profile): "
          + ", ".join(f"{k} {v:.1%}" for k, v in sorted(pr.binding.items())))

    print("\n## with j_max = 10 000 mm/s³ on X and Y (stays on the path)\n")
    print("| path | duration [s] | vs toppra v/a optimum | sampled violations (v/a/j) | "
          "max \\|j\\| x, y [mm/s³] | contour deviation [mm] | planning [ms] | chosen α, W |")
    print("|---|---|---|---|---|---|---|---|")
    for name, path in (("c2_spline", c2), ("improved_bspline", imp)):
        pj, elj = timed(lambda path=path: make_profile(path, LIM_J, T), reps=3)
        st = verify_stream(pj.q, T, LIM_J)
        dev = deviation(pj.q)
        print(f"| {name} | {pj.duration_s:.3f} | {pj.duration_s / ref_T:.4f} | "
              f"{violations(pj.q, LIM_J)} | {st.max_j[0]:.0f}, {st.max_j[1]:.0f} | {dev:.4f} | "
              f"{elj * 1e3:.0f} | {pj.jerk['acc_scale']:g}, {pj.jerk['window_s'] * 1e3:.0f} ms |")


if __name__ == "__main__":
    main()
