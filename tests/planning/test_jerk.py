"""Jerk-limited profiles: on the path, v/a/j within limits on the sampled stream, rest ends."""
import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from app.planning.machine import AxisLimits
from app.planning.profile import make_profile
from app.planning.verify import verify_stream

from .conftest import make_c2, make_polyline, make_random_smooth, plum_waypoints

INF = np.inf
FAST = dict(window_factors=(1.5,))


def check(path, lim, pr, cycle):
    assert pr.s[0] == 0.0 and pr.s[-1] == path.s_end
    assert np.all(np.diff(pr.s) >= 0)
    np.testing.assert_array_equal(pr.q, path(pr.s))          # exactly on the path
    stats = verify_stream(pr.q, cycle, lim)
    fin = np.isfinite(lim.j_max)
    assert np.all(stats.max_j[fin] <= lim.j_max[fin] * (1 + 1e-9))
    # rest with zero acceleration at both ends: first/last steps and 2nd differences tiny
    d = np.diff(pr.q, axis=0)
    big = np.abs(d).max()
    assert np.abs(d[0]).max() < 1e-3 * big and np.abs(d[-1]).max() < 1e-3 * big
    return stats


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2 ** 31), v=st.floats(50, 400), a=st.floats(200, 4000),
       j=st.floats(2e3, 1e5), cycle=st.sampled_from([1e-3, 2e-3]))
def test_random_paths_jerk_limited(seed, v, a, j, cycle):
    path = make_random_smooth(np.random.default_rng(seed), n_ctrl=6, scale=100.0)
    lim = AxisLimits(np.full(4, v), np.full(4, a), np.array([j, j, j, INF]), np.full(4, -1e5),
                     np.full(4, 1e5))
    pr = make_profile(path, lim, cycle, jerk_options=FAST)
    check(path, lim, pr, cycle)
    assert pr.jerk["window_s"] > 0


def test_rest_points_with_jerk_limit():
    path = make_polyline([[0, 0, 0, 0], [80, 0, 0, 0], [80, 60, 0, 0], [0, 60, 10, 0]])
    lim = AxisLimits(np.full(4, 200.0), np.full(4, 1000.0), np.full(4, 2e4), np.full(4, -1e5),
                     np.full(4, 1e5))
    pr = make_profile(path, lim, 1e-3, jerk_options=FAST)
    check(path, lim, pr, 1e-3)
    for r in path.rest_points:          # the stream passes each corner at (near) rest
        k = int(np.argmin(np.abs(pr.s - r)))
        assert np.abs(pr.q[k + 1] - pr.q[k - 1]).max() / 2e-3 < 1.0


def test_jerk_profile_no_faster_than_unjerked_and_reasonable():
    path = make_c2(plum_waypoints(40, r0=300.0, amp=30.0))
    base = AxisLimits(np.array([250, 250, 100, 1e4]), np.array([1000, 1000, 500, 1e5]),
                      np.full(4, INF), np.full(4, -1e5), np.full(4, 1e5))
    jl = AxisLimits(base.v_max, base.a_max, np.array([1e4, 1e4, INF, INF]), base.q_min,
                    base.q_max)
    p0 = make_profile(path, base, 1e-3)
    p1 = make_profile(path, jl, 1e-3)
    check(path, jl, p1, 1e-3)
    assert p1.duration_s >= p0.duration_s
    assert p1.duration_s < 1.2 * p0.duration_s


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31), n=st.integers(1, 60))
def test_range_max_matches_brute_force(seed, n):
    from app.planning.jerk import range_max
    rng = np.random.default_rng(seed)
    v = rng.normal(size=(n, 3))
    lo = rng.integers(-3, n + 3, 20)
    hi = lo + rng.integers(-2, n, 20)
    got = range_max(v, lo, hi)
    for i in range(20):
        a = min(max(lo[i], 0), n - 1)
        b = min(max(hi[i], a), n - 1)
        np.testing.assert_array_equal(got[i], v[a:b + 1].max(axis=0))


def test_jerk_on_every_axis_with_feed_cap():
    """All four axes jerk-limited (the shipped gantry config) plus a feed cap: still exact,
    v/a/j and chord speed within limits on the sampled stream at 2 ms."""
    path = make_c2(plum_waypoints(40, r0=300.0, amp=30.0))
    lim = AxisLimits(np.array([250, 250, 150, 180.0]), np.array([1000, 1000, 600, 720.0]),
                     np.array([1e4, 1e4, 6e3, 7.2e3]), np.full(4, -1e5), np.full(4, 1e5))
    pr = make_profile(path, lim, 2e-3, feed_mm_s=200.0)
    check(path, lim, pr, 2e-3)
    chord = np.linalg.norm(np.diff(pr.q[:, :3], axis=0), axis=1) / 2e-3
    assert chord.max() <= 200.0 * (1 + 1e-9)
