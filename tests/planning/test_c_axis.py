"""The C axis follows the wall normal without ever refusing a plan by rounding.

Checked against the construction (docs/planning-geometry.md, "The C axis"): the bounded C
channel never leaves its bounds and is the method's own curve where that fits, a layer's C sweep
is placed by whole turns in the joint range, the start point is one the normal sweeps exactly one
loop from, and a sweep that does not fit is refused naming the axis, what it needs and what it has.
"""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.config.settings import CONFIG_DIR, load_settings
from app.planning.errors import InfeasiblePlan
from app.planning.facing import facing_errors
from app.planning.kinematics import make_kinematics
from app.planning.mold import make_mold
from app.planning.offset import make_offset_contour
from app.planning.plan import make_plan
from app.planning.spline import (
    H_AUX,
    METHODS,
    bounded_channel,
    bounded_handles,
    channel_extremes,
    make_improved_bspline,
    make_path,
)
from app.planning.verify import distinct, verify_stream
from app.planning.waypoints import layer_path, make_layer_waypoints, start_parameter, swing_excess

from .plan_fixtures import job, machine_settings

KIN = make_kinematics()
FAST = settings(max_examples=30, deadline=None)


def _dense(step: float, n: int, per: int = 60) -> np.ndarray:
    """Parameters covering n waypoint intervals of length ``step``, ``per`` per interval,
    including every waypoint and every 1/3 knot."""
    return np.arange(n * per + 1) * (step / per)


# ------------------------------------------------------------ the bounded channel

@st.composite
def channel_data(draw):
    """Waypoint values inside [-180, 180] with flats on the bounds, monotone runs of uneven
    steps and turning points, continuing with drift 0 or ±360 (then the loop ends on the
    bounds, as a layer's C does)."""
    n = draw(st.integers(4, 40))
    drift = draw(st.sampled_from([0.0, 360.0, -360.0]))
    inner = draw(st.lists(st.one_of(st.just(-180.0), st.just(180.0), st.floats(-180, 180)),
                          min_size=n - 1, max_size=n - 1))
    if drift:
        inner = sorted(inner, reverse=drift < 0)
        return np.array([-180.0 * np.sign(drift)] + inner), drift
    return np.array([0.0] + inner), drift


@FAST
@given(channel_data(), st.sampled_from([1.0, 3.0]))
def test_bounded_channel_stays_inside_its_bounds_and_passes_every_waypoint(data, step):
    p, drift = data
    n = p.size
    curve = bounded_channel(p, drift, step, -180.0, 180.0)
    c = curve(_dense(step, n))
    assert c.min() >= -180 - 1e-9 and c.max() <= 180 + 1e-9
    ext = np.r_[p, p[0] + drift]
    assert np.allclose(curve(np.arange(n + 1) * step), ext, atol=1e-9)   # through every P_i
    assert np.allclose(curve(np.arange(n) * step, 2), 0.0, atol=1e-9)    # q'' = 0 there


@FAST
@given(channel_data())
def test_bounded_channel_is_c2_and_closes_with_the_drift(data):
    p, drift = data
    n = p.size
    curve = bounded_channel(p, drift, 1.0, -180.0, 180.0)
    knots = np.arange(3 * n + 1) / 3.0
    for order in (0, 1, 2):
        d = curve.derivative(order) if order else curve
        assert np.allclose(d(knots - 1e-9), d(knots + 1e-9), atol=1e-4)
    assert curve(float(n)) == pytest.approx(p[0] + drift, abs=1e-9)


def test_handles_are_the_papers_away_from_the_bounds():
    p = np.cumsum(np.r_[0.0, 10 + 5 * np.sin(np.arange(1, 30))]) - 170.0
    drift = 2 * p[-1] - p[-2] - p[0]      # continues with the same step
    wide = bounded_handles(p, drift, -1e6, 1e6)
    ext = np.r_[p[-1] - drift, p, p[0] + drift]
    assert np.allclose(wide, H_AUX * (ext[2:] - ext[:-2]))
    ref = make_improved_bspline(p[:, None], [drift])
    ours = bounded_channel(p, drift, 3.0, -1e6, 1e6)
    s = _dense(3.0, p.size)
    assert np.allclose(ours(s), ref(s)[:, 0], atol=1e-9)
    tight = bounded_handles(p, drift, -170.0, 1e6)          # P_0 on the bound: its handle 0
    assert tight[0] == 0.0 and np.allclose(tight[1:], wide[1:])


@FAST
@given(channel_data(), st.sampled_from(METHODS))
def test_channel_extremes_are_exact(data, method):
    p, drift = data
    q = np.column_stack([p, p[::-1]])
    path = make_path(method, q, [drift, 0.0])
    s = np.union1d(np.linspace(0, path.s_end, 20001), path.breakpoints)   # corners included
    dense = path(s)
    for axis in (0, 1):
        lo, hi = channel_extremes(path, axis)
        assert lo <= dense[:, axis].min() + 1e-9 and hi >= dense[:, axis].max() - 1e-9
        assert lo >= dense[:, axis].min() - 1e-3 and hi <= dense[:, axis].max() + 1e-3


def test_x_y_z_are_the_methods_own_and_c_faces_the_normal_where_the_brush_is():
    c = _contour("plum_blossom")                # the paper's plum: its own C fits ±180°
    wp = make_layer_waypoints(c, KIN, 1, 120)
    for method in METHODS:
        own, ours = make_path(method, wp.q, wp.drift), layer_path(method, wp, c, KIN)
        s = np.linspace(0, own.s_end, 5001)
        assert np.allclose(own(s)[:, :3], ours(s)[:, :3], atol=1e-12), method
        if method != "bspline":                 # through every waypoint, C included
            assert np.allclose(ours(ours.waypoint_s), wp.q, atol=1e-9), method
        err = np.abs(facing_errors(c, KIN, ours(s)))
        assert err.max() < 0.2, method


def test_a_channel_that_overshoots_is_replaced_and_then_fits():
    c = _contour("rounded_rectangle")           # starts on the -X side: C flat on -180°
    wp = make_layer_waypoints(c, KIN, 1, 120)
    for method in ("improved_bspline", "c2_spline"):
        own = make_path(method, wp.q, wp.drift)
        assert channel_extremes(own, 3)[0] < -180.5            # the paper's curve overshoots
        ours = layer_path(method, wp, c, KIN)
        lo, hi = channel_extremes(ours, 3)
        assert lo >= -180 - 1e-9 and hi <= 180 + 1e-9
        s = np.linspace(0, own.s_end, 5001)
        assert np.allclose(own(s)[:, :3], ours(s)[:, :3])      # x, y, z: the method's own


# ------------------------------------------------------------ layers on a ±180° C axis

def _contour(shape: str, taper: float = 0.0, depth: float = 40.0, offset: float = 40.0, **kw):
    params = {"round": dict(r0_mm=300),
              "plum_blossom": dict(petals=6, r0_mm=500, amplitude_mm=50),
              "rounded_rectangle": dict(width_mm=800, depth_mm=600, corner_radius_mm=100)}[shape]
    params.update(kw)
    mold = make_mold(shape, height_mm=200, center_mm=(1000, 900), rim_z_mm=500,
                     taper_mm=taper, **params)
    return make_offset_contour(mold, depth, offset)


@pytest.mark.parametrize("shape", ["round", "plum_blossom", "rounded_rectangle"])
@pytest.mark.parametrize("method", METHODS)
@pytest.mark.parametrize("direction", [1, -1])
@pytest.mark.parametrize("n", [6, 37, 120])
def test_every_methods_c_stays_inside_the_joint_range(shape, method, direction, n):
    c = _contour(shape)
    wp = make_layer_waypoints(c, KIN, direction, n)
    path = layer_path(method, wp, c, KIN)
    s = _dense(path.s_end / n, n)
    c_deg = path(s)[:, 3]
    assert c_deg.min() >= -180 - 1e-9 and c_deg.max() <= 180 + 1e-9
    assert c_deg[0] == pytest.approx(-180 * direction)
    assert c_deg[-1] == pytest.approx(180 * direction)
    if method != "bspline":
        assert np.allclose(path(path.waypoint_s)[:, :3], wp.q[:, :3], atol=1e-9)
    if n >= 120:                                  # C faces the normal where the brush is
        assert np.abs(facing_errors(c, KIN, path(s))).max() < 1.0


@pytest.mark.parametrize("c_range, start", [((-200, 200), -180), ((0, 360), 0),
                                            ((-90, 630), 90)])
def test_the_sweep_is_centred_in_a_wider_range_and_alternating_layers_meet(c_range, start):
    c = _contour("rounded_rectangle")
    ccw = make_layer_waypoints(c, KIN, 1, 60, c_range)
    cw = make_layer_waypoints(c, KIN, -1, 60, c_range)
    assert ccw.q[0, 3] == pytest.approx(start) and cw.q[0, 3] == pytest.approx(start + 360)
    assert np.allclose(ccw.p[0], cw.p[0])                  # same wall point: a step moves no C
    facing = np.deg2rad(start)
    assert np.allclose(c.normal(ccw.u[:1])[0], [np.cos(facing), np.sin(facing)], atol=1e-9)


def test_a_c_range_under_one_loop_is_refused_naming_need_and_range():
    with pytest.raises(InfeasiblePlan) as e:
        make_layer_waypoints(_contour("round"), KIN, 1, 60, (-150.0, 150.0))
    assert e.value.field == "axes.c"
    assert "axis c needs 360 deg" in e.value.message and "has 300 deg" in e.value.message
    assert "less than one loop" in e.value.message


def test_a_range_a_hair_short_of_one_loop_prints_digits_that_differ():
    with pytest.raises(InfeasiblePlan) as e:
        make_layer_waypoints(_contour("round"), KIN, 1, 60, (-179.9999999, 180.0))
    assert "needs 360 deg" in e.value.message and "has 359.9999999 deg" in e.value.message


def test_a_wall_whose_normal_swings_back_needs_more_than_one_loop():
    wavy = _contour("plum_blossom", petals=8, amplitude_mm=50)
    assert swing_excess(wavy, start_parameter(wavy, KIN)) == pytest.approx(13.294, abs=1e-2)
    with pytest.raises(InfeasiblePlan) as e:
        make_layer_waypoints(wavy, KIN, 1, 64)
    assert e.value.field == "cleaning.max_facing_error_deg" and "needs 373.29" in e.value.message
    assert "has 360 deg" in e.value.message
    assert "max_facing_error_deg at least 6.7 (now 0)" in e.value.message
    wp = make_layer_waypoints(wavy, KIN, 1, 64, (-200.0, 200.0))  # fits a wider axis
    path = layer_path("c2_spline", wp, wavy, KIN)
    c = path(_dense(1.0, 64))[:, 3]
    assert c.min() >= -200 and c.max() <= 200


# ---------------------------------------------- whole plans: rectangles and alternating plums

@pytest.fixture(scope="module")
def gantry():
    return load_settings(CONFIG_DIR / "gantry.toml").to_machine()


def _rect_job(**cleaning):
    from app.schemas import PlanRequest
    body = {"mold": {"shape": "rounded_rectangle", "width_mm": 800, "depth_mm": 600,
                     "corner_radius_mm": 100, "height_mm": 200, "taper_mm": 0,
                     "center_mm": [1000, 900], "rim_z_mm": 500},
            "cleaning": dict({"brush_diameter_mm": 80, "layer_pitch_mm": 60}, **cleaning)}
    return PlanRequest.model_validate(body).to_job()


@pytest.mark.parametrize("direction", ["alternate", "ccw", "cw"])
@pytest.mark.parametrize("method", ["improved_bspline", "c2_spline"])
def test_rounded_rectangle_800x600_plans_on_the_gantry(gantry, direction, method):
    plan = make_plan(_rect_job(direction=direction, interpolation=method), gantry)
    assert plan.q[:, 3].min() >= -180.0 and plan.q[:, 3].max() <= 180.0
    assert plan.q[:, 3].min() == -180.0 and plan.q[:, 3].max() == 180.0   # the whole loop
    verify_stream(plan.q, gantry.cycle_s, gantry.limits)


@pytest.mark.parametrize("method", ["c2_spline", "bspline"])
def test_alternating_plum_layers_plan_on_the_gantry(gantry, method):
    j = job("plum_blossom", interpolation=method, waypoints_per_layer=240, direction="alternate")
    plan = make_plan(j, gantry)
    assert plan.summary["n_layers"] == 3
    assert plan.q[:, 3].min() >= -180.0 and plan.q[:, 3].max() <= 180.0


def test_a_wavy_plum_plans_on_a_wider_c_axis_and_is_refused_on_180():
    j = job("plum_blossom", waypoints_per_layer=96)
    j = j.__class__(**{**j.__dict__, "mold": make_mold(
        "plum_blossom", height_mm=200, center_mm=(1000, 900), rim_z_mm=500, petals=8,
        r0_mm=500, amplitude_mm=50)})
    with pytest.raises(InfeasiblePlan) as e:
        make_plan(j, machine_settings().to_machine())
    assert e.value.field == "cleaning.max_facing_error_deg" and "needs 373.29" in e.value.message
    wide = machine_settings(c={"min": -200.0, "max": 200.0}).to_machine()
    plan = make_plan(j, wide)
    assert plan.q[:, 3].min() >= -200 and plan.q[:, 3].max() <= 200
    assert plan.summary["max_facing_error_deg"] < 1.0


def test_a_wavy_plum_plans_on_180_with_a_facing_tolerance_held_on_every_cycle():
    """C held at ±180° where the normal would pass it: the facing error is the normal's
    overshoot there (6.65°), within the tolerance on every cycle, and C never leaves ±180°."""
    j = job("plum_blossom", waypoints_per_layer=96)
    mold = make_mold("plum_blossom", height_mm=200, center_mm=(1000, 900), rim_z_mm=500,
                     petals=8, r0_mm=500, amplitude_mm=50)
    j = j.__class__(**{**j.__dict__, "mold": mold, "max_facing_error_deg": 6.6})
    with pytest.raises(InfeasiblePlan) as e:
        make_plan(j, machine_settings().to_machine())
    assert "at least 6.7 (now 6.6)" in e.value.message
    plan = make_plan(j.__class__(**{**j.__dict__, "max_facing_error_deg": 6.7}),
                     machine_settings().to_machine())
    assert plan.q[:, 3].min() >= -180 and plan.q[:, 3].max() <= 180
    assert 6.6 < plan.summary["max_facing_error_deg"] <= 6.7
    for li, (a, b) in enumerate(plan.layer_cycles):
        wall = make_offset_contour(mold, plan.summary["layers"][li]["depth_mm"],
                                   plan.summary["brush_offset_mm"])
        assert np.abs(facing_errors(wall, KIN, plan.q[a:b])).max() <= 6.7
        assert plan.summary["layers"][li]["facing"]["max_deg"] <= 6.7


def test_a_position_past_its_limit_never_prints_as_the_limit():
    assert distinct(-180.00000000000003, -180.0) == ("-180.00000000000003", "-180")
    assert distinct(-180.0001, -180.0) == ("-180.0001", "-180")
    assert distinct(360.0, 359.9999999) == ("360", "359.9999999")


@pytest.mark.parametrize("offset_deg", [0.0, 37.0, 90.0, 180.0])
def test_the_start_with_a_tolerance_is_the_best_for_any_facing_offset(offset_deg):
    """C is (facing − offset)·sign: the search for the start whose sweep leaves the range least
    works in C, so a brush mounted at another angle gets the start an exact plan would have
    had, never a worse one because a tolerance was allowed."""
    import dataclasses

    from app.planning.waypoints import least_overshoot_start

    kin = dataclasses.replace(KIN, facing_offset_deg=offset_deg)
    wavy = _contour("plum_blossom", r0_mm=450, petals=7, amplitude_mm=30)
    u0 = start_parameter(wavy, kin, -180.0)
    _, best, _ = least_overshoot_start(wavy, kin, (-180.0, 180.0), u0)
    wp = make_layer_waypoints(wavy, kin, 1, 120, max_facing_error_deg=45.0)
    facing = kin.facing_offset_deg + kin.facing_sign * wp.q[:, 3]
    normal = np.degrees(np.arctan2(*wavy.normal(wp.u)[:, ::-1].T))
    err = np.abs((facing - normal + 180.0) % 360.0 - 180.0)
    assert err.max() <= best + 1e-6                  # the overshoot there, no more
    try:
        exact = make_layer_waypoints(wavy, kin, 1, 120)
    except InfeasiblePlan:
        return
    assert best < 1e-6 and np.allclose(exact.q, wp.q)   # fits exactly: the tolerance changes nothing


def test_c_held_at_its_range_end_keeps_close_to_the_normal_with_few_waypoints():
    """The rounded rectangle starts on a side where C rests on −180°; the interpolant of the
    normal dips past it at the first corner, and its control points are held inside by least
    squares rather than cut: 48 and 64 waypoints plan within the 1° bound."""
    machine = machine_settings().to_machine()
    for n in (48, 64):
        plan = make_plan(job("rounded_rectangle", waypoints_per_layer=n), machine)
        assert plan.summary["max_facing_error_deg"] < 1.0
        assert plan.q[:, 3].min() >= -180.0 and plan.q[:, 3].max() <= 180.0
