"""Brush-centre offset contour, deviation measure and brush-reach refusal."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.planning.corners import check_reach
from app.planning.errors import InfeasiblePlan, InvalidRequest
from app.planning.mold import make_mold
from app.planning.offset import brush_offset_mm, contour_deviation, make_offset_contour

FAST = settings(max_examples=25, deadline=None)


@st.composite
def molds(draw):
    shape = draw(st.sampled_from(["plum_blossom", "round", "rounded_rectangle"]))
    center = (draw(st.floats(0, 1500)), draw(st.floats(0, 1500)))
    if shape == "plum_blossom":
        r0 = draw(st.floats(250, 800))
        return make_mold(shape, height_mm=1000, center_mm=center, petals=draw(st.integers(3, 8)),
                         r0_mm=r0, amplitude_mm=draw(st.floats(0.01, 0.1)) * r0,
                         phase_deg=draw(st.floats(0, 90)))
    if shape == "round":
        return make_mold(shape, height_mm=1000, center_mm=center, r0_mm=draw(st.floats(150, 800)))
    w, d = draw(st.floats(300, 1200)), draw(st.floats(300, 1200))
    return make_mold(shape, height_mm=1000, center_mm=center, width_mm=w, depth_mm=d,
                     corner_radius_mm=draw(st.floats(40, min(w, d) / 2 - 10)))


def _contour(mold, frac):
    """An offset contour with offset = frac × (smallest concave radius)."""
    sec = mold.section(0.0)
    o = frac / sec.max_curvature()[0]
    return make_offset_contour(mold, 0.0, o)


@FAST
@given(molds(), st.floats(0.0, 0.9))
def test_offset_points_lie_exactly_offset_from_the_wall(mold, frac):
    c = _contour(mold, frac)
    wall = make_offset_contour(mold, 0.0, 0.0)
    u = np.random.default_rng(1).uniform(0, c.period, 500)
    for exact in (True, False):
        d = contour_deviation(wall, c.point(u), exact=exact)
        assert np.max(np.abs(d - c.offset_mm)) < 1e-7
    assert np.max(contour_deviation(c, c.point(u), exact=False)) < 1e-7


@FAST
@given(molds(), st.floats(0.0, 0.8))
def test_deviation_of_normally_displaced_points(mold, frac):
    c = _contour(mold, frac)
    rng = np.random.default_rng(2)
    u = rng.uniform(0, c.period, 2000)
    rq = 1 / np.max(np.abs(c.curvature(np.linspace(0, c.period, 4000))))
    e = rng.uniform(-0.3, 0.3, u.size) * min(rq, 20.0)
    pts = c.point(u) + e[:, None] * c.normal(u)
    for exact in (True, False):
        assert np.max(np.abs(contour_deviation(c, pts, exact=exact) - np.abs(e))) < 1e-6


@FAST
@given(molds(), st.floats(0.0, 0.8))
def test_generic_projection_matches_closed_form(mold, frac):
    c = _contour(mold, frac)
    rng = np.random.default_rng(3)
    pts = c.point(rng.uniform(0, c.period, 3000)) + rng.normal(0, 5, (3000, 2))
    assert np.max(np.abs(contour_deviation(c, pts) - contour_deviation(c, pts, exact=False))) < 1e-6


def test_deviation_against_brute_force_on_plum():
    mold = make_mold("plum_blossom", height_mm=1800, petals=6, r0_mm=500, amplitude_mm=50)
    c = make_offset_contour(mold, 0.0, 40.0)
    rng = np.random.default_rng(4)
    u0 = rng.uniform(0, 2 * np.pi, 40)
    pts = c.point(u0) + rng.normal(0, 3, (40, 2))
    win = np.linspace(-0.05, 0.05, 200_001)          # 5e-7 rad ≈ 2.5e-4 mm spacing
    brute = np.array([np.min(np.linalg.norm(c.point(a + win) - p, axis=1)) for a, p in zip(u0, pts)])
    d = contour_deviation(c, pts)
    assert np.all(d <= brute + 1e-9)                 # never above a true distance
    assert np.max(brute - d) < 1e-5                  # brute force is the coarser one


def test_offset_contour_curvature_and_tangent():
    mold = make_mold("plum_blossom", height_mm=1800, petals=6, r0_mm=500, amplitude_mm=50)
    c = make_offset_contour(mold, 0.0, 40.0)
    u = np.linspace(0, 2 * np.pi, 997)
    h = 1e-5
    d1 = (c.point(u + h) - c.point(u - h)) / (2 * h)
    assert np.allclose(d1, c.derivative1(u), atol=1e-5)
    q, q1, q2 = c.jet2(u)
    d2 = (c.derivative1(u + h) - c.derivative1(u - h)) / (2 * h)
    assert np.allclose(q2, d2, atol=1e-4)
    k = (q1[:, 0] * q2[:, 1] - q1[:, 1] * q2[:, 0]) / np.linalg.norm(q1, axis=1) ** 3
    assert np.allclose(k, c.curvature(u), rtol=1e-9, atol=1e-12)
    rnd = make_offset_contour(make_mold("round", height_mm=10, r0_mm=300), 0.0, 40.0)
    assert rnd.curvature([0.3])[0] == pytest.approx(1 / 260)


def test_reach_refusal_paper_plum():
    mold = make_mold("plum_blossom", height_mm=1800, petals=6, r0_mm=500, amplitude_mm=50)
    r_min = 550 ** 2 / 2350
    rep = check_reach(mold, [40, 900], 257.4, 0.0)
    assert rep.min_radius_mm == pytest.approx(r_min, rel=1e-9)
    assert rep.largest_brush_mm == pytest.approx(2 * r_min, rel=1e-9)
    with pytest.raises(InfeasiblePlan) as e:
        check_reach(mold, [40, 900], 257.5, 0.0)
    assert e.value.field == "cleaning.brush_diameter_mm"
    assert "128.72" in str(e.value) and "257.44" in str(e.value) and "strictly less" in str(e.value)
    # pressing into the wall moves the centre out: the largest brush grows by 2·press
    assert check_reach(mold, [40], 267.0, 5.0).largest_brush_mm == pytest.approx(2 * (r_min + 5))
    with pytest.raises(InfeasiblePlan):
        check_reach(mold, [40], 267.5, 5.0)


@given(st.floats(5, 40))
@settings(max_examples=20, deadline=None)
def test_reach_with_taper_names_the_bottom(taper):
    mold = make_mold("plum_blossom", height_mm=1800, taper_mm=taper, petals=6, r0_mm=500, amplitude_mm=50)
    depths = np.linspace(40, 1760, 10)
    r = 500 - taper * 1760 / 1800 + 50
    r_min = r ** 2 / (r + 50 * 36)
    with pytest.raises(InfeasiblePlan) as e:
        check_reach(mold, depths, 2 * r_min + 1e-3)
    assert "depth 1760 mm" in str(e.value)
    assert check_reach(mold, depths, 2 * r_min - 1e-3).depth_mm == 1760


@given(st.floats(20, 200))
@settings(max_examples=20, deadline=None)
def test_reach_rounded_rectangle_is_corner_radius(rc):
    mold = make_mold("rounded_rectangle", height_mm=1000, width_mm=800, depth_mm=600, corner_radius_mm=rc)
    assert check_reach(mold, [100], 2 * rc - 1e-6).min_radius_mm == pytest.approx(rc)
    with pytest.raises(InfeasiblePlan):
        check_reach(mold, [100], 2 * rc)


def test_press_larger_than_brush_radius_is_invalid():
    with pytest.raises(InvalidRequest) as e:
        brush_offset_mm(80, 41)
    assert e.value.field == "cleaning.press_mm"
    assert brush_offset_mm(80, 5) == 35
