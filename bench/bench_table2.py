"""Reproduce the paper's Table 2 (fitting error of the interpolation methods) and show what
each method's curvature does at a constant tangential feed.

Contour: the wall itself, r = 500 + 50·cos 6θ mm (offset 0), N waypoints evenly spaced in θ
(through the project's own pipeline: make_mold → make_offset_contour → make_layer_waypoints →
make_path, Table 1 kinematics, ccw layer). Deviation = distance of the brush centre (x, y) to
the true contour (contour_deviation), sampled at 64 points per polynomial segment; max and
arc-length-weighted RMS. Peak curvature and the per-axis (X, Y) max |a| and |j| at a constant
250 mm/s tangential feed are computed analytically from the path derivatives q', q'', q'''
(arc-length reparameterization: a = v²·d²x/dσ², j = v³·d³x/dσ³).

Run:  python3 bench/bench_table2.py
"""
from __future__ import annotations

import sys
from pathlib import Path as FsPath

import numpy as np

sys.path.insert(0, str(FsPath(__file__).resolve().parents[1]))

from app.planning.kinematics import make_kinematics  # noqa: E402
from app.planning.mold import make_mold  # noqa: E402
from app.planning.offset import contour_deviation, make_offset_contour  # noqa: E402
from app.planning.spline import make_path  # noqa: E402
from app.planning.waypoints import make_layer_waypoints  # noqa: E402

NS = (36, 72, 92, 120, 200, 360)
METHODS = ("linear", "bspline", "improved_bspline", "c2_spline")
LABEL = {"linear": "linear", "bspline": "traditional B-spline",
         "improved_bspline": "improved B-spline", "c2_spline": "C2 spline"}
PAPER = {"linear": 0.992, "bspline": 1.727, "improved_bspline": 0.329}
REFERENCE_120 = {"linear": 0.80, "bspline": 1.07, "improved_bspline": 0.205, "c2_spline": 0.0042}
FEED = 250.0
SPS = 64


def feed_kinematics(d1, d2, d3, v=FEED):
    """Curvature and per-axis a, j along a planar curve traversed at constant speed v.
    d1, d2, d3 : shape (n, 2), derivatives w.r.t. any parameter -> (κ (n,), a (n,2), j (n,2))."""
    g2 = np.einsum("ij,ij->i", d1, d1)
    g = np.sqrt(g2)
    d12 = np.einsum("ij,ij->i", d1, d2)
    kap = np.abs(d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]) / g ** 3
    num = d2 * g2[:, None] - d1 * d12[:, None]
    x_ss = num / g2[:, None] ** 2
    dnum = (d3 * g2[:, None] + d2 * d12[:, None]
            - d1 * (np.einsum("ij,ij->i", d2, d2) + np.einsum("ij,ij->i", d1, d3))[:, None])
    x_sss = (dnum / g2[:, None] ** 2 - 4 * num * (d12 / g2 ** 3)[:, None]) / g[:, None]
    return kap, v ** 2 * x_ss, v ** 3 * x_sss


def setup():
    kin = make_kinematics()
    mold = make_mold("plum_blossom", height_mm=1800, petals=6, r0_mm=500, amplitude_mm=50,
                     center_mm=(1000, 900), rim_z_mm=500)
    return kin, make_offset_contour(mold, 0.0, 0.0)


def measure(method, n, kin, contour):
    wp = make_layer_waypoints(contour, kin, 1, n)
    path = make_path(method, wp.q, wp.drift)
    m = int(path.s_end)
    t = (np.arange(SPS) + 0.5) / SPS
    s = (np.arange(m)[:, None] + t[None, :]).ravel()
    p, _ = kin.fk(path(s))
    d = contour_deviation(contour, p[:, :2])
    d1 = path(s, 1)[:, :2]
    w = np.linalg.norm(d1, axis=1)
    out = {"max": d.max(), "rms": np.sqrt(np.sum(w * d ** 2) / np.sum(w))}
    if method == "linear":
        out.update(kmax=np.inf, a=np.inf, j=np.inf)
    else:
        kap, a, j = feed_kinematics(d1, path(s, 2)[:, :2], path(s, 3)[:, :2])
        out.update(kmax=kap.max(), a=np.abs(a).max(), j=np.abs(j).max())
    return out


def exact_contour(contour):
    th = np.linspace(0, 2 * np.pi, 200_000, endpoint=False)
    _, d1, d2, d3 = contour.section.jet(th, 3)
    kap, a, j = feed_kinematics(d1, d2, d3)
    return kap.max(), np.abs(a).max(), np.abs(j).max()


def implied_n(method, target, kin, contour):
    """Smallest N whose max deviation is ≤ the paper's value (what N the paper may have used)."""
    lo, hi = 8, 2000
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if measure(method, mid, kin, contour)["max"] <= target:
            hi = mid
        else:
            lo = mid
    return hi


def fmt(x, digits=3):
    if not np.isfinite(x):
        return "∞ (corners)"
    return f"{x:.{digits}g}" if x < 1e-2 else f"{x:.{digits}f}" if x < 100 else f"{x:,.0f}".replace(",", " ")


def main():
    kin, contour = setup()
    k_true, a_true, j_true = exact_contour(contour)
    print("### Max / RMS deviation from r = 500 + 50·cos 6θ [mm]\n")
    print("| N | " + " | ".join(f"{LABEL[m]} max / rms" for m in METHODS) + " |")
    print("|---|" + "---|" * len(METHODS))
    res = {}
    for n in NS:
        row = []
        for m in METHODS:
            r = res[(m, n)] = measure(m, n, kin, contour)
            row.append(f"{fmt(r['max'], 4)} / {fmt(r['rms'], 3)}")
        print(f"| {n} | " + " | ".join(row) + " |")
    print("| paper (N not stated) | " + " | ".join(
        f"{PAPER[m]:.3f}" if m in PAPER else "–" for m in METHODS) + " |")
    print("| reference, N = 120 | " + " | ".join(f"{REFERENCE_120[m]}" for m in METHODS) + " |")
    print("| N at which this method first gets ≤ the paper's value | " + " | ".join(
        str(implied_n(m, PAPER[m], kin, contour)) if m in PAPER else "–" for m in METHODS) + " |")

    print(f"\n### Peak curvature [1/mm] (true contour: 1/{1 / k_true:.2f}) and per-axis max |a| [mm/s²] / "
          f"|j| [mm/s³] at a constant {FEED:g} mm/s feed (true contour: {a_true:.0f} / {j_true:.0f})\n")
    print("| N | " + " | ".join(f"{LABEL[m]} κ_max · \\|a\\| / \\|j\\|" for m in METHODS) + " |")
    print("|---|" + "---|" * len(METHODS))
    for n in NS:
        row = []
        for m in METHODS:
            r = res[(m, n)]
            if not np.isfinite(r["kmax"]):
                row.append("∞ (corners)")
            else:
                row.append(f"1/{1 / r['kmax']:.1f} · {r['a']:.0f} / {r['j']:.0f}")
        print(f"| {n} | " + " | ".join(row) + " |")


if __name__ == "__main__":
    main()
