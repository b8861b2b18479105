"""make_plan end to end: the stream is continuous, verified, quantized by absolute rounding,
the layers are where the request says, travel never crosses the wall, and every refusal names
its field."""
from __future__ import annotations

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.planning.errors import InfeasiblePlan, InvalidRequest, VerificationFailed
from app.planning.offset import contour_deviation, make_offset_contour
from app.planning.plan import APPROACH, CONTOUR, PHASES, RETRACT, STEP, make_plan
from app.planning.verify import verify_stream

from .plan_fixtures import job, machine_settings


@pytest.fixture(scope="module")
def machine():
    return machine_settings(cycle_ms=4.0).to_machine()


@pytest.fixture(scope="module")
def plum_plan(machine):
    return make_plan(job("plum_blossom", waypoints_per_layer=96), machine)


def test_stream_starts_and_ends_at_park_and_phases_are_in_order(plum_plan, machine):
    p = plum_plan
    assert np.array_equal(p.q[0], machine.park_q) and np.array_equal(p.q[-1], machine.park_q)
    changes = [int(p.phase[0])] + [int(b) for a, b in zip(p.phase[:-1], p.phase[1:]) if a != b]
    n = len(p.layer_cycles)
    assert changes == [APPROACH] + [CONTOUR, STEP] * (n - 1) + [CONTOUR, RETRACT]
    assert p.summary["n_cycles"] == len(p.q) == len(p.pulses) == len(p.phase) == len(p.layer)


def test_layers_follow_the_request(plum_plan, machine):
    # height 200, brush 80, pitch ≤ 60: first at 40, last at 160 → 3 layers at 40, 100, 160
    s = plum_plan.summary
    assert [lay["depth_mm"] for lay in s["layers"]] == pytest.approx([40, 100, 160])
    assert [lay["direction"] for lay in s["layers"]] == ["ccw", "cw", "ccw"]
    z = machine.kinematics.fk(plum_plan.q)[0][:, 2]
    for lay, (a, b) in zip(s["layers"], plum_plan.layer_cycles):
        assert np.allclose(z[a:b], 500 + lay["depth_mm"], atol=1e-9)
        assert lay["waypoint_error_mm"] < 1e-9          # the improved B-spline interpolates


def test_each_layer_winds_c_once_and_alternation_never_unwinds(plum_plan):
    p = plum_plan
    for i, (a, b) in enumerate(p.layer_cycles):
        c0, c1 = p.q[a, 3], p.q[b - 1, 3]
        assert (c0, c1) == pytest.approx((-180, 180) if i % 2 == 0 else (180, -180))
    for i in range(1, len(p.layer_cycles)):
        step = (p.phase == STEP) & (p.layer == i)
        assert step.sum() > 1 and np.ptp(p.q[step, 3]) == pytest.approx(0.0, abs=1e-9)


def test_contour_starts_and_ends_at_rest(plum_plan, machine):
    T = machine.cycle_s
    for a, b in plum_plan.layer_cycles:
        for k in (a, b - 1):
            lo, hi = max(k - 1, 0), min(k + 1, len(plum_plan.q) - 1)
            v = np.abs(plum_plan.q[hi] - plum_plan.q[lo]) / ((hi - lo) * T)
            assert v.max() < 0.05 * machine.limits.v_max.min()


def test_pulses_are_rounded_absolute_positions(plum_plan, machine):
    exact = plum_plan.q * machine.pulses_per_unit
    assert np.array_equal(plum_plan.pulses, np.rint(exact).astype(np.int64))
    assert np.abs(plum_plan.pulses - exact).max() <= 0.5


def test_independent_check_of_the_whole_stream(plum_plan, machine):
    stats = verify_stream(plum_plan.q, machine.cycle_s, machine.limits, layer=plum_plan.layer)
    lim = machine.limits
    assert np.all(stats.max_v <= lim.v_max * (1 + 1e-9))
    assert np.all(stats.max_a <= lim.a_max * (1 + 1e-9))
    assert np.all(stats.max_j <= lim.j_max * (1 + 1e-9))
    s = plum_plan.summary
    assert s["max_v"]["x"] == pytest.approx(stats.max_v[0])
    assert s["duration_s"] == pytest.approx((len(plum_plan.q) - 1) * machine.cycle_s)


def _wall_clearance_ok(plan, j, machine, offset):
    """Every non-contour sample below the rim is inside the wall, at least `offset` from it."""
    xyz = machine.kinematics.fk(plan.q)[0]
    inside = (xyz[:, 2] > j.mold.rim_z_mm) & (plan.phase != CONTOUR)
    worst = np.inf
    for k in np.flatnonzero(inside)[::3]:
        depth = xyz[k, 2] - j.mold.rim_z_mm
        wall = make_offset_contour(j.mold, depth, 0.0)
        sec = j.mold.section(depth)
        d = float(contour_deviation(wall, xyz[k:k + 1, :2])[0])
        r = np.hypot(*(xyz[k, :2] - j.mold.center_mm))
        theta = np.arctan2(*(xyz[k, 1::-1] - j.mold.center_mm[::-1]))
        assert r <= np.hypot(*(sec.point(np.array([theta]))[0] - j.mold.center_mm)) + 1e-9
        worst = min(worst, d)
    return worst


def test_travel_never_crosses_the_wall(machine):
    for taper in (0.0, 30.0, -30.0):
        j = job("plum_blossom", mold={"taper_mm": taper}, waypoints_per_layer=48,
                layer_pitch_mm=80)
        plan = make_plan(j, machine)
        assert _wall_clearance_ok(plan, j, machine, 40.0) >= 40.0 - 1e-3


def test_brush_that_cannot_reach_the_petal_tip_is_refused(machine):
    with pytest.raises(InfeasiblePlan) as info:
        make_plan(job("plum_blossom", brush_diameter_mm=260), machine)
    assert info.value.field == "cleaning.brush_diameter_mm"
    assert "128.7" in str(info.value) and "257.4" in str(info.value)


def test_mold_outside_the_workspace_names_the_axis(machine):
    with pytest.raises(InfeasiblePlan) as info:
        make_plan(job("round", mold={"center_mm": [100, 900]}), machine)
    assert info.value.field == "mold.center_mm" and "axis x" in str(info.value)
    with pytest.raises(InfeasiblePlan) as info:
        make_plan(job("round", mold={"rim_z_mm": 2800}), machine)   # bottom layer too deep
    assert info.value.field == "mold.rim_z_mm" and "axis z" in str(info.value)
    with pytest.raises(InfeasiblePlan) as info:
        make_plan(job("round", mold={"rim_z_mm": 420}), machine)    # no travel height above
    assert info.value.field == "mold.rim_z_mm" and "travel height" in str(info.value)


def test_traditional_bspline_misses_the_contour_and_is_refused_with_the_reason(machine):
    with pytest.raises(VerificationFailed) as info:
        make_plan(job("plum_blossom", interpolation="bspline", waypoints_per_layer=24), machine)
    e = info.value
    assert e.quantity == "deviation" and e.layer == 0 and e.value > 1.0
    assert e.field == "cleaning.waypoints_per_layer"


def test_tolerance_drives_the_number_of_waypoints(machine):
    plan = make_plan(job("plum_blossom", waypoints_per_layer=None, tolerance_mm=0.3,
                         depths_mm=[40.0], layer_pitch_mm=None), machine)
    lay = plan.summary["layers"][0]
    assert lay["max_deviation_mm"] <= 0.3
    coarser = make_plan(job("plum_blossom", waypoints_per_layer=lay["waypoints"] - 8,
                            depths_mm=[40.0], layer_pitch_mm=None), machine)
    assert coarser.summary["layers"][0]["max_deviation_mm"] > 0.3


def test_pitch_larger_than_the_brush_is_refused(machine):
    with pytest.raises(InvalidRequest) as info:
        make_plan(job("round", layer_pitch_mm=100), machine)
    assert info.value.field == "cleaning.layer_pitch_mm"


def test_feed_cap_is_respected_on_the_contour(machine):
    plan = make_plan(job("round", feed_mm_s=120), machine)
    xyz = machine.kinematics.fk(plan.q)[0]
    on = plan.phase == CONTOUR
    speed = np.linalg.norm(np.diff(xyz, axis=0), axis=1) / machine.cycle_s
    assert speed[on[1:] & on[:-1]].max() <= 120 * (1 + 1e-6)


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(shape=st.sampled_from(["round", "plum_blossom", "rounded_rectangle"]),
       brush=st.floats(40, 120), method=st.sampled_from(["improved_bspline", "c2_spline",
                                                          "linear"]),
       vx=st.floats(80, 300), ax=st.floats(300, 2000), jerk=st.booleans(),
       direction=st.sampled_from(["alternate", "ccw", "cw"]))
def test_any_plan_is_verified_or_refused_with_a_field(shape, brush, method, vx, ax, jerk,
                                                      direction):
    ms = machine_settings(cycle_ms=4.0, jerk=jerk, x={"v_max": vx, "a_max": ax},
                          y={"v_max": vx, "a_max": ax})
    m = ms.to_machine()
    j = job(shape, brush_diameter_mm=brush, interpolation=method, direction=direction,
            waypoints_per_layer=64, layer_pitch_mm=brush)
    try:
        plan = make_plan(j, m)
    except InfeasiblePlan as exc:
        assert exc.field, exc
        return
    stats = verify_stream(plan.q, m.cycle_s, m.limits)
    assert np.all(stats.max_v <= m.limits.v_max * (1 + 1e-9))
    assert np.all(stats.max_a <= m.limits.a_max * (1 + 1e-9))
    assert np.all(plan.q >= m.limits.q_min - 1e-9) and np.all(plan.q <= m.limits.q_max + 1e-9)
    assert plan.summary["max_deviation_mm"] <= 1.0
    assert np.abs(plan.pulses - plan.q * m.pulses_per_unit).max() <= 0.5
    assert set(np.unique(plan.phase)) <= set(range(len(PHASES)))
