"""Corners a brush is too large for: the trimmed brush-centre contour against its closed form on
a rounded rectangle, its derivatives and continuity, the brush's clearance from the wall, the
refusals (which name ``cleaning.allow_uncleaned``), and a mold too narrow for the brush."""
from __future__ import annotations

import numpy as np
import pytest

from app.planning.corners import (
    TrimmedContour,
    check_clearance,
    check_reach,
    fillet_mm,
    find_trims,
    make_brush_contour,
)
from app.planning.errors import InfeasiblePlan
from app.planning.mold import make_mold
from app.planning.offset import OffsetContour

RECT = make_mold("rounded_rectangle", height_mm=500, width_mm=800, depth_mm=600,
                 corner_radius_mm=100, center_mm=(1000, 900))
PLUM = make_mold("plum_blossom", height_mm=500, petals=6, r0_mm=500, amplitude_mm=50)


def _wall_distance(contour, m: int = 1 << 15) -> np.ndarray:
    """Distance of 4096 contour points to a dense sampling of the wall [mm]."""
    from scipy.spatial import cKDTree

    s = contour.section
    wall = s.point(np.arange(m) * (s.period / m))
    return cKDTree(wall).query(contour.point(np.arange(4096) * (s.period / 4096)))[0]


def test_a_rectangle_corner_is_cut_where_the_circle_of_offset_plus_fillet_touches_both_sides():
    o = 130.0                                     # brush 260 in corners of radius 100
    c = make_brush_contour(RECT, 0.0, o, allow_uncleaned=True)
    assert isinstance(c, TrimmedContour)
    f = fillet_mm(o)
    r = o + f
    assert f == pytest.approx(13.0) and len(c.trims) == 4
    corners = {(sx, sy) for sx in (-1, 1) for sy in (-1, 1)}
    for t in c.trims:
        k = t.center_mm - RECT.center_mm              # circle of radius R touching both sides
        corners.discard((int(np.sign(k[0])), int(np.sign(k[1]))))
        assert np.abs(k) == pytest.approx([400 - r, 300 - r], abs=1e-9)
        assert t.turn_rad == pytest.approx(np.pi / 2, abs=1e-12)
        assert t.wall_mm == pytest.approx(2 * (r - 100) + np.pi / 2 * 100, abs=1e-6)
    assert corners == set()
    assert c.uncleaned_wall_mm == pytest.approx(4 * (2 * (r - 100) + np.pi * 50), abs=1e-5)


def test_the_trimmed_contour_is_smooth_and_its_derivatives_are_exact():
    c = make_brush_contour(RECT, 0.0, 130.0, allow_uncleaned=True)
    u = np.linspace(0.0, c.period, 40_001)
    q, d1, d2 = c.jet2(u)
    h = 1e-5
    assert np.allclose((c.point(u + h) - c.point(u - h)) / (2 * h), d1, atol=1e-6)
    # the arcs' ends: position and tangent direction continuous (G1), radius f on the arc
    for t in c.trims:
        for at in (t.u_from, t.u_to):
            a, b = c.point([at - 1e-9, at + 1e-9])
            ta, tb = c.tangent([at - 1e-9, at + 1e-9])
            assert np.linalg.norm(a - b) < 1e-6 and np.linalg.norm(ta - tb) < 1e-6
        mid = (t.u_from + t.u_to) / 2
        assert c.curvature([mid])[0] == pytest.approx(1 / c.fillet_mm)
        assert np.linalg.norm(c.point([mid])[0] - t.center_mm) == pytest.approx(c.fillet_mm)
        assert not c.cleaned([mid])[0] and c.cleaned([t.u_from - 1.0, t.u_to + 1.0]).all()
    # the facing turns by a smooth step: at the arc's ends it is the wall normal
    for t in c.trims:
        for at in (t.u_from + 1e-9, t.u_to - 1e-9):
            assert np.allclose(c.facing([at]), c.section.normal([at]), atol=1e-6)


def test_the_brush_on_a_trimmed_contour_is_nowhere_nearer_the_wall_than_its_offset():
    for mold, o in ((RECT, 130.0), (PLUM, 150.0)):
        c = make_brush_contour(mold, 0.0, o, allow_uncleaned=True)
        assert isinstance(c, TrimmedContour) and len(c.trims) == (4 if mold is RECT else 6)
        d = _wall_distance(c)
        assert d.min() > o - 1e-3 and d.min() < o + 0.05     # and it touches
        check_clearance(c)


def test_a_plum_loses_the_same_tip_of_every_petal():
    c = make_brush_contour(PLUM, 0.0, 150.0, allow_uncleaned=True)
    spans = np.array([t.u_to - t.u_from for t in c.trims])
    mids = np.mod(np.array([(t.u_from + t.u_to) / 2 for t in c.trims]), 2 * np.pi)
    assert np.ptp(spans) < 1e-9 and np.ptp([t.wall_mm for t in c.trims]) < 1e-6
    # petal tips of r = r0 + A cos(6θ): θ = k·60°
    off = (np.degrees(mids) + 30.0) % 60.0 - 30.0
    assert off == pytest.approx(np.zeros(6), abs=1e-6)


def test_a_brush_that_reaches_everywhere_keeps_the_plain_contour():
    c = make_brush_contour(RECT, 0.0, 60.0, allow_uncleaned=True)
    assert type(c) is OffsetContour and c.uncleaned_wall_mm == 0 and c.corners() == ()
    assert find_trims(RECT.section(0.0), 99.0) == ()


def test_the_refusal_of_a_brush_too_large_names_allow_uncleaned():
    with pytest.raises(InfeasiblePlan) as exc:
        check_reach(RECT, [130.0], 260.0)
    assert exc.value.field == "cleaning.brush_diameter_mm"
    assert "strictly less than 200.0000 mm" in exc.value.message
    assert "cleaning.allow_uncleaned = true" in exc.value.message
    assert check_reach(RECT, [130.0], 260.0, allow_uncleaned=True).min_radius_mm == 100.0


def test_a_brush_wider_than_the_mold_is_refused_even_leaving_corners():
    narrow = make_mold("rounded_rectangle", height_mm=300, width_mm=400, depth_mm=300,
                       corner_radius_mm=50)
    with pytest.raises(InfeasiblePlan) as exc:
        check_reach(narrow, [150.0], 292.0, allow_uncleaned=True)   # o + fillet > 150
    assert exc.value.field == "cleaning.brush_diameter_mm"
    assert "does not fit the mold" in exc.value.message


def test_a_plum_with_a_neck_narrower_than_the_brush_is_refused():
    # petal tips of radius 64 mm pass the reach check for a 100 mm brush, but the valleys are
    # only 40 mm from the axis: the brush centre would cross it
    neck = make_mold("plum_blossom", height_mm=300, petals=2, r0_mm=100, amplitude_mm=60)
    assert neck.section(0.0).min_concave_radius() > 50
    with pytest.raises(InfeasiblePlan) as exc:
        check_reach(neck, [50.0], 100.0)
    assert "does not fit the mold" in exc.value.message
    assert "a smaller brush_diameter_mm would fit" in exc.value.message


def test_a_corner_the_brush_reaches_is_not_cut_though_the_fillet_would_fold_it():
    # corner radius 100 under a 190 mm brush (offset 95): reachable, but 95 + fillet 9.5 > 100
    c = make_brush_contour(RECT, 0.0, 95.0, allow_uncleaned=True)
    assert type(c) is OffsetContour and c.uncleaned_wall_mm == 0
