"""Per-layer joint waypoints: start point, unwrapped C, constant Z, tolerance-driven N."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.planning.errors import InfeasiblePlan, InvalidRequest
from app.planning.facing import facing_report
from app.planning.kinematics import PAPER_TABLE1, MDHRow, make_kinematics
from app.planning.mold import make_mold
from app.planning.offset import contour_deviation, make_offset_contour
from app.planning.spline import make_path
from app.planning.waypoints import (
    C_SNAP_DEG,
    choose_waypoints,
    layer_path,
    make_layer_waypoints,
    path_deviation,
    start_parameter,
    swing_excess,
)

FAST = settings(max_examples=25, deadline=None)
KIN = make_kinematics()


@st.composite
def contours(draw):
    shape = draw(st.sampled_from(["plum_blossom", "round", "rounded_rectangle"]))
    center = (draw(st.floats(600, 1400)), draw(st.floats(600, 1200)))
    kw = dict(height_mm=1500, center_mm=center, rim_z_mm=draw(st.floats(0, 600)))
    if shape == "plum_blossom":
        r0 = draw(st.floats(300, 550))
        mold = make_mold(shape, petals=draw(st.integers(3, 8)), r0_mm=r0,
                         amplitude_mm=draw(st.floats(0.01, 0.1)) * r0, phase_deg=draw(st.floats(0, 90)), **kw)
    elif shape == "round":
        mold = make_mold(shape, r0_mm=draw(st.floats(150, 550)), **kw)
    else:
        w, d = draw(st.floats(300, 1000)), draw(st.floats(300, 1000))
        mold = make_mold(shape, width_mm=w, depth_mm=d, corner_radius_mm=draw(st.floats(40, min(w, d) / 2 - 10)), **kw)
    depth = draw(st.floats(0, 1500))
    o = draw(st.floats(0, 0.9)) * mold.section(depth).min_concave_radius()
    return make_offset_contour(mold, depth, o)


@FAST
@given(contours(), st.integers(24, 300), st.sampled_from([1, -1]))
def test_waypoints_on_contour_with_continuous_c(c, n, direction):
    try:
        wp = make_layer_waypoints(c, KIN, direction, n)
    except InfeasiblePlan as e:       # a wavy wall whose normal needs more than C's ±180°
        assert e.field == "cleaning.max_facing_error_deg"
        assert "the sweep is wider than the range" in e.message
        assert swing_excess(c, start_parameter(c, KIN, -180.0 * direction)) > C_SNAP_DEG
        return
    assert wp.q.shape == (n, 4) and wp.n == n
    assert np.allclose(wp.p[:, 2], c.z_mm) and np.allclose(wp.q[:, 2], c.z_mm - 400)
    assert np.max(contour_deviation(c, wp.p[:, :2])) < 1e-9
    du = np.diff(wp.u)
    assert np.allclose(du, direction * c.period / n)
    # C: starts at ∓180, unwrapped steps < 180°, ends at ±180 after exactly ±360
    assert wp.q[0, 3] == -180.0 * direction
    assert wp.drift.tolist() == [0, 0, 0, 360.0 * direction]
    steps = np.diff(np.append(wp.q[:, 3], wp.q[0, 3] + wp.drift[3]))
    assert np.max(np.abs(steps)) < 180
    # C faces the outward wall normal (Table 1: facing = θ4)
    nrm = c.normal(wp.u)
    phi = np.rad2deg(np.arctan2(nrm[:, 1], nrm[:, 0]))
    assert np.allclose((wp.q[:, 3] - phi + 180) % 360 - 180, 0, atol=1e-9)
    # ccw = increasing polar angle about the mold centre
    rel = wp.p[:, :2] - c.section.center
    ang = np.unwrap(np.arctan2(rel[:, 1], rel[:, 0]))
    assert np.sign(ang[-1] - ang[0]) == direction


@FAST
@given(contours())
def test_start_is_the_min_x_support_point_with_table1(c):
    try:
        wp = make_layer_waypoints(c, KIN, 1, 64)
    except InfeasiblePlan as e:       # the normal swings back behind the start within the loop
        assert e.field == "cleaning.max_facing_error_deg"
        assert swing_excess(c, start_parameter(c, KIN)) > C_SNAP_DEG
        return
    dense = c.section.point(np.linspace(0, c.period, 20001))
    wall_start = c.section.point(wp.u[:1])[0]
    assert wall_start[0] <= dense[:, 0].min() + 1e-9
    assert np.allclose(c.normal(wp.u[:1])[0], [-1, 0], atol=1e-6)
    assert c.section.curvature(wp.u[:1])[0] >= -1e-12      # support point: κ ≥ 0
    cw = make_layer_waypoints(c, KIN, -1, 64)
    assert np.allclose(cw.p[0], wp.p[0]) and cw.q[0, 3] == 180.0


def test_paper_plum_start_is_petal_tip_at_theta_180():
    mold = make_mold("plum_blossom", height_mm=1800, petals=6, r0_mm=500, amplitude_mm=50,
                     center_mm=(1000, 900), rim_z_mm=500)
    c = make_offset_contour(mold, 40, 40)
    wp = make_layer_waypoints(c, KIN, 1, 120)
    assert wp.u[0] == pytest.approx(np.pi, abs=1e-9)
    assert np.allclose(wp.p[0], [1000 - 550 + 40, 900, 540])
    assert np.allclose(wp.q[0], [190, 700, 140, -180])


def test_rectangle_start_is_middle_of_minus_x_side():
    mold = make_mold("rounded_rectangle", height_mm=1000, width_mm=800, depth_mm=500,
                     corner_radius_mm=60, center_mm=(1000, 900))
    wp = make_layer_waypoints(make_offset_contour(mold, 100, 30), KIN, -1, 100)
    assert np.allclose(wp.p[0, :2], [1000 - 400 + 30, 900]) and wp.q[0, 3] == 180


def test_flipped_brush_axis_reverses_the_winding():
    kin = make_kinematics(PAPER_TABLE1[:3] + (MDHRow(180, 0, 0, 0, "revolute"),))
    c = make_offset_contour(make_mold("round", height_mm=100, r0_mm=300), 0, 20)
    wp = make_layer_waypoints(c, kin, 1, 50)
    assert wp.drift[3] == -360 and wp.q[0, 3] == 180
    p, facing = kin.fk(wp.q)
    nrm = c.normal(wp.u)
    assert np.allclose((facing - np.rad2deg(np.arctan2(nrm[:, 1], nrm[:, 0])) + 180) % 360 - 180, 0)


def test_c_follows_the_true_normal_even_with_few_waypoints():
    c = make_offset_contour(make_mold("plum_blossom", height_mm=100, petals=8, r0_mm=400,
                                      amplitude_mm=40), 0, 10)
    wide = (-360.0, 360.0)            # this wavy plum's normal sweeps more than 360° a loop
    few = make_layer_waypoints(c, KIN, 1, 8, wide)
    many = make_layer_waypoints(c, KIN, 1, 8 * 64, wide)
    assert np.allclose(few.q[:, 3], many.q[::64, 3], atol=1e-9)   # same unwrapped branch
    with pytest.raises(InvalidRequest) as e:
        make_layer_waypoints(c, KIN, 1, 2)
    assert e.value.field == "cleaning.waypoints_per_layer"


@pytest.mark.parametrize("method, tol", [("improved_bspline", 0.2), ("c2_spline", 0.005),
                                         ("linear", 0.3), ("bspline", 0.5)])
def test_choose_waypoints_is_smallest_within_tolerance(method, tol):
    mold = make_mold("plum_blossom", height_mm=1800, petals=6, r0_mm=500, amplitude_mm=50,
                     center_mm=(1000, 900))
    c = make_offset_contour(mold, 40, 40)
    wp, path, dev = choose_waypoints(c, KIN, 1, method, tol)
    assert dev <= tol and path.method == method
    assert path_deviation(path, c, KIN)[0] == pytest.approx(dev)
    fewer = make_layer_waypoints(c, KIN, 1, wp.n - 1)
    assert path_deviation(make_path(method, fewer.q, fewer.drift), c, KIN)[0] > tol


def test_the_tolerance_search_also_keeps_the_facing_within_its_bound():
    """A rectangle's side/corner junctions: the N that deviation alone would pick faces the
    wall 1.07° off there; the search goes on to an N that keeps both."""
    mold = make_mold("rounded_rectangle", height_mm=140, width_mm=800, depth_mm=600,
                     corner_radius_mm=100, center_mm=(1000, 900), rim_z_mm=500)
    c = make_offset_contour(mold, 40, 40)
    wp, path, dev = choose_waypoints(c, KIN, 1, "c2_spline", 0.5)
    assert dev <= 0.5
    s = np.linspace(0.0, path.s_end, 40_001)
    assert facing_report(c, KIN, path(s)).max_deg <= 1.0
    fewer = make_layer_waypoints(c, KIN, 1, wp.n - 1)
    short = layer_path("c2_spline", fewer, c, KIN)
    assert path_deviation(short, c, KIN)[0] <= 0.5          # deviation alone would stop here
    assert facing_report(c, KIN, short(s * short.s_end / path.s_end)).max_deg > 0.95


def test_choose_waypoints_refuses_unreachable_tolerance():
    c = make_offset_contour(make_mold("round", height_mm=100, r0_mm=300), 0, 20)
    with pytest.raises(InfeasiblePlan) as e:
        choose_waypoints(c, KIN, 1, "linear", 1e-6, n_max=300)
    assert e.value.field == "cleaning.tolerance_mm"
