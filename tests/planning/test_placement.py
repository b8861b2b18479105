"""The placement fit against molds whose true placement is known: touches made from the true
wall (the brush centre one radius inside it) give back the centre and the plum's rotation, with
the residuals saying how well each touch fits; a shape without a rotation fits its centre; a
fit with too few touches is refused."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.planning.errors import InvalidRequest
from app.planning.mold import make_mold
from app.planning.placement import fit_placement, wall_distances

R = 40.0     # brush radius [mm]


def _touches(mold, us, depths):
    pts = []
    for u, d in zip(us, depths):
        s = mold.section(d)
        p, n = s.point([u])[0], s.normal([u])[0]
        pts.append([*(p - R * n), mold.rim_z_mm + d])
    return np.array(pts)


def test_a_plum_off_by_a_few_mm_and_degrees_is_found():
    nominal = make_mold("plum_blossom", height_mm=600, petals=6, r0_mm=500, amplitude_mm=50,
                        center_mm=(1000, 900), rim_z_mm=500)
    true = replace(nominal, center_mm=np.array([1003.5, 897.2]),
                   params={**nominal.params, "phase_deg": 4.0})
    pts = _touches(true, np.radians([10, 95, 170, 250, 320]), [50, 120, 300, 80, 200])
    fit = fit_placement(nominal, R, pts)
    assert fit.center_mm == pytest.approx([1003.5, 897.2], abs=1e-4)
    assert fit.rotation_deg == pytest.approx(4.0, abs=1e-4)
    assert np.abs(fit.residuals_mm).max() < 1e-4 and fit.rim_z_mm is None
    # a touch 1.5 mm into the steel shows as that residual's sign and size, about
    bumped = pts.copy()
    bumped[2, :2] += 1.5 * (bumped[2, :2] - fit.center_mm) / np.linalg.norm(bumped[2, :2] - fit.center_mm)
    worse = fit_placement(nominal, R, bumped)
    kind, i, worst = worse.worst
    assert (kind, i) == ("wall", 2) and 0.5 < worst < 1.5


def test_a_turned_rectangle_and_a_round_mold_are_found_and_the_rim_its_height():
    rect = make_mold("rounded_rectangle", height_mm=400, width_mm=800, depth_mm=600,
                     corner_radius_mm=100, center_mm=(1000, 900), rim_z_mm=500)
    true = replace(rect, center_mm=np.array([997.0, 902.5]),
                   params={**rect.params, "rotation_deg": -2.0})
    pts = _touches(true, [0.0, 350.0, 700.0, 1400.0, 2100.0, 2500.0], [40, 60, 100, 200, 300, 80])
    rim = np.array([[600.0, 900.0, 499.2], [1400.0, 900.0, 499.4]])
    fit = fit_placement(rect, R, pts, rim)
    assert fit.center_mm == pytest.approx([997.0, 902.5], abs=1e-4)
    assert fit.rotation_deg == pytest.approx(-2.0, abs=1e-4)
    assert fit.rim_z_mm == pytest.approx(499.3) and fit.rim_residuals_mm == pytest.approx([-0.1, 0.1])
    rnd = make_mold("round", height_mm=300, r0_mm=450, center_mm=(1000, 900), rim_z_mm=500)
    pts = _touches(replace(rnd, center_mm=np.array([1002.0, 899.0])),
                   np.radians([0, 120, 240]), [50, 50, 50])
    round_fit = fit_placement(rnd, R, pts)
    assert round_fit.center_mm == pytest.approx([1002.0, 899.0], abs=1e-4)
    assert round_fit.rotation_deg is None


def test_the_distance_is_signed_and_too_few_touches_are_refused():
    rnd = make_mold("round", height_mm=300, r0_mm=450, center_mm=(0, 0), rim_z_mm=0)
    d = wall_distances(rnd, R, np.array([[410.0, 0, 10], [400.0, 0, 10], [0, 415.0, 10]]), 0.0)
    assert d == pytest.approx([0.0, -10.0, 5.0])
    with pytest.raises(InvalidRequest) as exc:
        fit_placement(rnd, R, np.zeros((2, 3)))
    assert exc.value.field == "points" and "at least 3 wall touches" in exc.value.message
