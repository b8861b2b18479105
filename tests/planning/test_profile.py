"""Time-optimal profile: limits hold on the sampled stream, ends at rest, optimality checks."""
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from app.planning.errors import InfeasiblePlan, InvalidRequest
from app.planning.machine import AxisLimits
from app.planning.profile import make_profile
from app.planning.reachability import grid_passes
from app.planning.topp import solve_schedule
from app.planning.verify import verify_stream

from .conftest import make_circle, make_improved_like, make_polyline, make_random_smooth, plum_waypoints

INF = np.inf


def lims(v, a, j=(INF,) * 4):
    return AxisLimits(np.asarray(v, float), np.asarray(a, float), np.asarray(j, float),
                      np.full(4, -1e5), np.full(4, 1e5))


def check_profile(path, limits, pr, cycle):
    assert pr.s[0] == 0.0 and pr.s[-1] == path.s_end
    assert np.all(np.diff(pr.s) >= 0)
    assert np.isclose(pr.duration_s, (len(pr.s) - 1) * cycle)
    np.testing.assert_array_equal(pr.q, path(pr.s))
    verify_stream(pr.q, cycle, limits)       # raises on any violation
    # at rest at both ends: the first and last steps are tiny compared with cruise steps
    step = np.abs(np.diff(pr.q, axis=0)).max(axis=1)
    assert step[0] < 0.05 * step.max() and step[-1] < 0.05 * step.max()


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 31), v=st.lists(st.floats(20, 500), min_size=4, max_size=4),
       a=st.lists(st.floats(50, 5000), min_size=4, max_size=4),
       cycle=st.sampled_from([1e-3, 2e-3, 4e-3]), per=st.sampled_from([None, 3, 8]))
@example(seed=264369531, v=[62.0, 23.0, 20.0, 20.0], a=[50.0] * 4, cycle=1e-3, per=3)
@example(seed=4557, v=[46.0, 20.0, 184.0, 38.0], a=[52.0, 50.0, 129.0, 50.0], cycle=1e-3, per=8)
def test_random_paths_never_violate_limits(seed, v, a, cycle, per):
    path = make_random_smooth(np.random.default_rng(seed), n_ctrl=7)
    limits = lims(v, a)
    pr = make_profile(path, limits, cycle, intervals_per_segment=per)
    check_profile(path, limits, pr, cycle)


@pytest.mark.parametrize("seed,v,a,per", [
    (264369531, [62.0, 23.0, 20.0, 20.0], [50.0] * 4, 3),
    (4557, [46.0, 20.0, 184.0, 38.0], [52.0, 50.0, 129.0, 50.0], 8)])
def test_low_mid_interval_cap_before_the_end_keeps_time_finite(seed, v, a, per):
    """Regression (found by the property test; was InfeasiblePlan "needs inf s"): on the
    refined grid the passes took, two gridpoints before s_end, the largest controllable speed,
    at which the mid-interval velocity cap of the next interval (x_i + x_{i+1} ≤ 2·cap_mid)
    left only x = 0 one gridpoint before the stop at s_end: two adjacent zero speeds. (Seed
    4557: braking from the gridpoint before also pinned the speed there to that value.)"""
    path = make_random_smooth(np.random.default_rng(seed), n_ctrl=7)
    limits = lims(v, a)
    sched, _, _ = solve_schedule(path, limits, per_segment=per)
    assert np.isfinite(sched.duration_s)
    assert not np.any((sched.x[:-1] == 0) & (sched.x[1:] == 0))     # never two zeros in a row
    pr = make_profile(path, limits, 1e-3, intervals_per_segment=per)
    check_profile(path, limits, pr, 1e-3)
    fine = make_profile(path, limits, 1e-3, intervals_per_segment=64)
    assert fine.optimal_s <= pr.optimal_s < 1.25 * fine.optimal_s   # coarse grid, still sane


def test_forced_zero_one_gridpoint_before_a_rest_point_is_avoided():
    """Solver level: a line with fb < 0 (x_2 ≤ 2 − x_1, a mid-interval cap) makes the largest
    x_1 = 2 force x_2 = 0 next to the rest point at gridpoint 3; the backward pass must cap x_1
    at the value of least time instead (here 1: x = 1, 1 then the stop), and the motion goes
    on after the stop."""
    n = 6
    fa = np.array([[5, INF], [1, 2], [1, INF], [1, INF], [1, INF], [1, INF]], float)
    fb = np.array([[1, 0], [1, -1], [1, 0], [1, 0], [1, 0], [1, 0]], float)
    bc, bd = np.ones((n, 1)), np.ones((n, 1))     # x_i ≤ x_{i+1} + 1 (braking)
    X = np.full(n + 1, 10.0)
    X[1], X[-1] = 2.0, 0.0
    x = grid_passes(X, fa, fb, bc, bd, np.array([3]), np.ones(n))
    np.testing.assert_allclose(x, [0, 1, 1, 0, 1, 1, 0], atol=1e-9)


@settings(max_examples=15, deadline=None)
@given(feed=st.floats(5, 300), seed=st.integers(0, 1000))
def test_feed_cap_holds(feed, seed):
    path = make_random_smooth(np.random.default_rng(seed), n_ctrl=6)
    limits = lims([400] * 4, [3000] * 4)
    pr = make_profile(path, limits, 1e-3, feed_mm_s=feed)
    check_profile(path, limits, pr, 1e-3)
    speed = np.linalg.norm(np.diff(pr.q[:, :3], axis=0), axis=1) / 1e-3
    assert speed.max() <= feed * (1 + 1e-9)


def test_rest_points_are_stops():
    pts = [[0, 0, 0, 0], [100, 0, 0, 0], [100, 80, 0, 0], [0, 80, 20, 30]]
    path = make_polyline(pts)
    limits = lims([200] * 4, [1000] * 4)
    pr = make_profile(path, limits, 1e-3)
    check_profile(path, limits, pr, 1e-3)
    for r in path.rest_points:           # the sample nearest each corner moves by ~nothing
        k = int(np.argmin(np.abs(pr.s - r)))
        assert np.abs(pr.q[k + 1] - pr.q[k - 1]).max() / 2e-3 < 2.0   # mm/s, a_max·T
    # velocity limit respected at the corner without any acceleration spike
    verify_stream(pr.q, 1e-3, limits)


def test_no_slower_than_uniformly_scaled_schedule():
    """Independent check: ṡ = const scaled until v/a hold is a feasible schedule; TOPP is faster."""
    path = make_circle(200.0, n_seg=16)
    limits = lims([150, 120, 100, 100], [600, 800, 100, 100])
    pr = make_profile(path, limits, 1e-3)
    # constant path speed c: |q'| c ≤ v, |q''| c² ≤ a  plus rest-to-rest ramps ≥ that time
    s = np.linspace(0, path.s_end, 20001)
    d1, d2 = np.abs(path(s, 1)).max(axis=0), np.abs(path(s, 2)).max(axis=0)
    c = min(np.min(limits.v_max / np.maximum(d1, 1e-12)),
            np.min(np.sqrt(limits.a_max / np.maximum(d2, 1e-12))))
    assert pr.duration_s < path.s_end / c


def test_plum_layer_close_to_converged_optimum():
    path = make_improved_like(plum_waypoints(60))
    limits = lims([250, 250, 100, 1e4], [1000, 1000, 500, 1e5])
    coarse = make_profile(path, limits, 1e-3, intervals_per_segment=4)
    fine = make_profile(path, limits, 1e-3, intervals_per_segment=24)
    check_profile(path, limits, coarse, 1e-3)
    assert fine.optimal_s <= coarse.optimal_s              # finer grid: never slower
    assert coarse.optimal_s <= fine.optimal_s * 1.002
    assert coarse.binding_axis in ("x.v", "y.v")
    assert coarse.binding["x.v"] + coarse.binding["y.v"] > 0.8


def test_matches_toppra_within_0p3_percent():
    toppra = pytest.importorskip("toppra")
    import toppra.algorithm as algo
    import toppra.constraint as constraint
    path = make_improved_like(plum_waypoints(24, r0=200.0, amp=20.0))
    vmax, amax = np.array([250, 250, 100, 1e4]), np.array([1000, 1000, 500, 1e5])
    limits = lims(vmax, amax)
    ours = make_profile(path, limits, 1e-3, intervals_per_segment=16)
    grid = np.linspace(0, path.s_end, 72 * 64 + 1)   # converged: 64 per segment

    class TP(toppra.interpolator.AbstractGeometricPath):
        def __call__(self, s, order=0):
            return path(np.atleast_1d(s), order)

        @property
        def dof(self):
            return 4

        @property
        def path_interval(self):
            return np.array([0.0, path.s_end])

    pc_v = constraint.JointVelocityConstraint(np.column_stack([-vmax, vmax]))
    pc_a = constraint.JointAccelerationConstraint(np.column_stack([-amax, amax]),
                                                 discretization_scheme=constraint.DiscretizationType.Interpolation)
    inst = algo.TOPPRA([pc_v, pc_a], TP(), gridpoints=grid, parametrizer="ParametrizeConstAccel")
    traj = inst.compute_trajectory(0, 0)
    assert traj is not None
    ratio = ours.optimal_s / traj.duration
    assert 0.997 < ratio < 1.003


def test_infeasible_limit_names_axis():
    path = make_circle(200.0, n_seg=8)
    limits = lims([1e-7, 100, 100, 100], [100] * 4)
    with pytest.raises(InfeasiblePlan) as e:
        make_profile(path, limits, 1e-3, max_duration_s=600)
    assert "axis x" in str(e.value)


@pytest.mark.parametrize("kw,field", [(dict(cycle_s=0.0), "machine.cycle_ms"),
                                      (dict(feed_mm_s=-1.0), "cleaning.feed_mm_s")])
def test_malformed_input_raises_before_work(kw, field):
    path = make_circle(100.0)
    args = dict(cycle_s=1e-3)
    args.update(kw)
    cyc = args.pop("cycle_s")
    with pytest.raises(InvalidRequest) as e:
        make_profile(path, lims([100] * 4, [100] * 4), cyc, **args)
    assert e.value.field == field


def test_nonpositive_limit_names_axis():
    with pytest.raises(InvalidRequest) as e:
        make_profile(make_circle(100.0), lims([100, 0, 100, 100], [100] * 4), 1e-3)
    assert e.value.field == "axes.y.v_max"
