"""Controlled stops along the path: properties of the time-scaled target sequence."""
import numpy as np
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


def arc_position(points: np.ndarray, path: np.ndarray) -> np.ndarray:
    """Arc length [counts, L2] along the polyline of each point's closest polyline point."""
    a, d = path[:-1], np.diff(path, axis=0)
    dd = np.einsum("ij,ij->i", d, d)
    rel = points[:, None, :] - a[None, :, :]
    t = np.where(dd > 0, np.einsum("psk,sk->ps", rel, d) / np.where(dd > 0, dd, 1), 0.0)
    t = np.clip(t, 0.0, 1.0)
    gap = np.linalg.norm(a[None] + t[..., None] * d[None] - points[:, None, :], axis=2)
    k = gap.argmin(axis=1)
    seglen = np.sqrt(dd)
    start = np.concatenate([[0.0], np.cumsum(seglen)])[:-1]
    return start[k] + t[np.arange(len(points)), k] * seglen[k]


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
    while not sc.standstill and not sc.at_end:
        hold_part.append(sc.next())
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
    # on the planned polyline: rounding moves each axis by <= 0.5 count, so the L2 projection
    # is within 0.5·sqrt(4) = 1 count in every axis
    assert polyline_distance(out.astype(float), path.astype(float)) <= 1.0 + 1e-9
    # ends exactly on the planned end
    assert (out[-1] == path[-1]).all()
    # travel ALONG THE PATH per cycle never increases while holding (a chord across the corner
    # is shorter than the arc it stands for, so per-axis steps are not the measure; rounding
    # moves each point by ≤ 0.5 count per axis, i.e. ≤ 1 count of arc length each side)
    seg = np.array([out[hold_at - 1]] + hold_part) if hold_part else None
    if seg is not None and len(seg) > 2:
        steps = np.diff(arc_position(seg.astype(float), path.astype(float)))
        assert (steps >= -2.0).all()
        assert (np.diff(steps) <= 2.0 + 1e-9).all()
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
