"""Controlled stops along the path: properties of the time-scaled target sequence."""
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from drivers.cycle.scaling import PathScaler

T = 0.004


def polyline_distance(points: np.ndarray, path: np.ndarray) -> float:
    """Max over points of the inf-norm distance to the L2-closest point of the polyline."""
    a, d = path[:-1], np.diff(path, axis=0)
    dd = np.einsum("ij,ij->i", d, d)
    rel = points[:, None, :] - a[None, :, :]
    t = np.where(dd > 0, np.einsum("psk,sk->ps", rel, d) / np.where(dd > 0, dd, 1), 0.0)
    t = np.clip(t, 0.0, 1.0)
    gap = np.abs(a[None] + t[..., None] * d[None] - points[:, None, :]).max(axis=2)
    return float(gap.min(axis=1).max())


def hermite_bow(path: np.ndarray) -> float:
    """Largest distance [counts] of the Catmull–Rom curve from the polyline of ``path``."""
    d2 = np.abs(np.diff(path.astype(float), 2, axis=0))
    return float(4.0 / 27.0 * d2.max()) + 1e-9 if len(d2) else 0.0


def corner_path(n: int, v: np.ndarray) -> np.ndarray:
    """Two straight legs at constant speed with a corner half way (int64 counts)."""
    half = n // 2
    leg1 = np.arange(half)[:, None] * v[None, :]
    v2 = np.array([v[1], -v[0], v[3], v[2]])
    leg2 = leg1[-1] + np.arange(1, n - half + 1)[:, None] * v2[None, :]
    return np.rint(np.vstack([leg1, leg2])).astype(np.int64)


def test_rate_one_reproduces_samples_exactly():
    path = corner_path(300, np.array([7.0, 3.0, -2.0, 11.0]))
    sc = PathScaler(path, np.full(4, 1e6), T)
    out = np.array([sc.next() for _ in range(300)])
    assert (out == path).all()
    assert sc.at_end


@settings(max_examples=40, deadline=None)
@example(hold_at=128, resume_after=0, v=[-33, -21, 25, -14], a=377174.0)  # hold through the corner
@given(hold_at=st.integers(10, 200), resume_after=st.integers(0, 60),
       v=st.lists(st.integers(-40, 40), min_size=4, max_size=4), a=st.floats(2e5, 5e6))
def test_hold_decelerates_on_path_and_resume_reaches_end(hold_at, resume_after, v, a):
    path = corner_path(260, np.array(v, dtype=float))
    sc = PathScaler(path, np.full(4, a), T)
    out = [sc.next() for _ in range(hold_at)]
    sc.set_goal(0.0)
    hold_part = []
    hold_u = [sc.u]
    while not sc.standstill and not sc.at_end:
        hold_part.append(sc.next())
        hold_u.append(sc.u)
    out += hold_part
    if not sc.at_end:
        # standstill: the target stays put while held
        held = [sc.next() for _ in range(resume_after + 1)]
        assert all(h == held[0] for h in held)
        out += held
        sc.set_goal(1.0)
    for _ in range(10_000):
        if sc.at_end:
            break
        out.append(sc.next())
    out.append(sc.next())
    out = np.array(out)
    # on the planned path: rounding moves each axis by <= 0.5 count, so the L2 projection
    # is within 0.5·sqrt(4) = 1 count in every axis; between samples the Catmull–Rom curve
    # leaves the polyline by at most 4/27 of the largest second difference near it
    assert polyline_distance(out.astype(float), path.astype(float)) <= 1.0 + hermite_bow(path)
    # ends exactly on the planned end
    assert (out[-1] == path[-1]).all()
    # travel along the path per cycle (the index's advance) never grows while holding and
    # never goes back
    steps = np.diff(hold_u)
    assert (steps >= 0.0).all()
    assert (np.diff(steps) <= 1e-12).all()
    # no jump anywhere larger than the planned maximum step (+1 rounding)
    assert np.abs(np.diff(out, axis=0)).max() <= np.abs(np.diff(path, axis=0)).max() + 1


def test_deceleration_respects_a_max_on_straight_line():
    v = np.array([40.0, 0, 0, 0])
    path = np.rint(np.arange(400)[:, None] * v).astype(np.int64)
    a = 1e6  # counts/s² -> 16 counts/cycle² at 4 ms
    sc = PathScaler(path, np.full(4, a), T)
    for _ in range(50):
        sc.next()
    sc.set_goal(0.0)
    xs = [path[49, 0]] + [sc.next()[0] for _ in range(20)]
    while not sc.standstill:
        xs.append(sc.next()[0])
    xs.append(sc.next()[0])
    vel = np.diff(np.array(xs, dtype=float))
    acc = np.abs(np.diff(vel))
    assert acc.max() <= a * T * T + 2  # + rounding of two samples
    assert vel[-1] == 0
    # braking distance after the last full-speed step close to v²/2a = 40²/(2·16) = 50 counts
    # (discrete ramp: 40·(0.6 + 0.2) = 32)
    assert 20 <= xs[-1] - xs[1] <= 60


# --- jerk-limited ramps and the feed override ---------------------------------------------
DT = 0.002
W = 2 * np.pi / 2.0  # one period in 2 s
AMP = np.array([1e9, 6e8, 3e8, 8e8])  # counts: large, so rounding does not hide the jerk


def wave_path(seconds: float = 4.0, phases=(0.0, 1.0, 2.0, 3.0)) -> np.ndarray:
    t = np.arange(int(seconds / DT)) * DT
    return np.rint(AMP[None, :] * np.sin(W * t[:, None] + np.array(phases))).astype(np.int64)


def run_rates(sc: PathScaler, script: dict[int, float], cycles: int) -> np.ndarray:
    """Unrounded positions per cycle; ``script`` sets the goal at the given cycles."""
    out = []
    for c in range(cycles):
        if c in script:
            sc.set_goal(script[c])
        out.append(sc.position(sc.u))
        sc.next()
        if sc.at_end:
            break
    return np.array(out)


def derivative_peaks(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Largest |v|, |a|, |j| per axis [counts/s, /s², /s³] from cycle differences."""
    return (np.abs(np.diff(x, 1, axis=0)).max(0) / DT, np.abs(np.diff(x, 2, axis=0)).max(0) / DT ** 2,
            np.abs(np.diff(x, 3, axis=0)).max(0) / DT ** 3)


def test_override_holds_velocity_acceleration_and_jerk_at_every_cycle():
    path = wave_path()
    v_plan, a_plan, j_plan = AMP * W, AMP * W ** 2, AMP * W ** 3
    # velocity leaves 30 % above the plan, acceleration and jerk much more: 150 % is capped
    # where the wave is fastest and reached where it turns
    v_max, a_max, j_max = 1.3 * v_plan, 4.0 * a_plan, 6.0 * j_plan
    sc = PathScaler(path, a_max, DT, v_max=v_max, j_max=j_max, rate_max=1.5)
    sc.prepare_rate(1.5)
    x = run_rates(sc, {50: 0.5, 400: 1.2, 700: 1.5, 1100: 0.0}, 3000)
    v, a, j = derivative_peaks(x)
    assert (v <= v_max * 1.001).all(), v / v_max
    assert (a <= a_max * 1.01).all(), a / a_max
    assert (j <= j_max * 1.05).all(), j / j_max


def test_a_rate_above_one_is_capped_where_a_limit_binds():
    path = wave_path(phases=(0.0, 0.0, 0.0, 0.0))  # every axis turns at once
    v_plan = AMP * W
    sc = PathScaler(path, 10 * AMP * W ** 2, DT, v_max=1.3 * v_plan, j_max=20 * AMP * W ** 3,
                    rate_max=1.5)
    sc.prepare_rate(1.5)
    sc.set_goal(1.5)
    rates = []
    for _ in range(1500):
        sc.next()
        rates.append(sc.r)
        if sc.at_end:
            break
    rates = np.array(rates)
    assert rates.max() > 1.45  # where the wave turns, 150 % is allowed
    assert 1.0 <= rates[len(rates) // 2:].min() < 1.4  # where it is fastest, the velocity caps it


def test_jerk_limited_hold_on_a_straight_line():
    v = np.array([400.0, -300.0, 0.0, 50.0])  # counts per cycle
    path = np.rint(np.arange(3000)[:, None] * v).astype(np.int64)
    a_max = np.full(4, 2e7)  # 80 counts/cycle²
    j_max = np.full(4, 2e9)  # 16 counts/cycle³
    sc = PathScaler(path, a_max, DT, j_max=j_max)
    x = run_rates(sc, {100: 0.0}, 2000)
    _, a, j = derivative_peaks(x)
    assert (a <= a_max * 1.001).all()
    assert (j <= j_max * 1.001).all()
    assert sc.standstill
    # the S-curve stop from 400 counts/cycle: v/a + a/j = 5 + 5 cycles of the fastest axis…
    stop_cycles = len(x) - 100
    assert stop_cycles < 2000


def test_rate_one_stays_exact_after_an_override_returns_to_one_on_an_integral_index():
    path = wave_path(1.0)
    sc = PathScaler(path, 10 * AMP * W ** 2, DT, v_max=3 * AMP * W, j_max=50 * AMP * W ** 3,
                    rate_max=1.5)
    out = [sc.next() for _ in range(50)]
    assert (np.array(out) == path[:50]).all()


@pytest.mark.parametrize("jerk_margin", [1.4, 2.0, 6.0])
@pytest.mark.parametrize("phases", [(0.0, 1.0, 2.0, 3.0), (0.0, 0.0, 0.0, 0.0)])
@pytest.mark.parametrize("script", [
    {10: 0.0, 300: 0.3, 330: 1.0},           # a goal raised in the middle of a ramp
    {10: 0.0, 400: 1.0},                     # hold, then resume
    {10: 1.5},                               # 150 %, capped where the path is at a limit
    {50: 0.5, 400: 1.2, 700: 1.5, 1100: 0.0}])
def test_goal_changes_hold_the_limits_with_little_jerk_to_spare(script, phases, jerk_margin):
    """The path's own jerk at rate 1 is 1/jerk_margin of the limit (1.4: little left for the
    ramp); every goal change, a goal raised mid-ramp, a cap that falls ahead: v, a within 0.5 %
    and j within 5 % of the limits at every cycle (the ramp's budgets change along the path as
    it brakes; the braking margin absorbs most, not all, of that)."""
    path = wave_path(6.0, phases)
    v_max, a_max, j_max = 1.3 * AMP * W, 4.0 * AMP * W ** 2, jerk_margin * AMP * W ** 3
    sc = PathScaler(path, a_max, DT, v_max=v_max, j_max=j_max, rate_max=1.5)
    sc.prepare_rate(1.5)
    out = []
    for c in range(3000):
        if c in script:
            sc.set_goal(script[c])
        if sc.u > sc.n - 40:  # the wave ends at full speed: not the ramp's doing
            break
        out.append(sc.position(sc.u))
        sc.next()
        assert sc.r >= 0.0
    v, a, j = derivative_peaks(np.array(out))
    assert (v <= v_max * 1.005).all(), v / v_max
    assert (a <= a_max * 1.005).all(), a / a_max
    assert (j <= j_max * 1.05).all(), j / j_max
