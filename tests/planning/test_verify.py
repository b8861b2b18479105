"""verify_stream: catches planted violations with the right layer, axis, time and quantity."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.planning.errors import VerificationFailed
from app.planning.machine import AxisLimits
from app.planning.moves import make_move
from app.planning.verify import verify_stream

T = 1e-3
LIM = AxisLimits(np.array([250.0, 250, 100, 90]), np.array([1000.0, 1000, 500, 300]),
                 np.array([1e4, 1e4, np.inf, np.inf]), np.array([0.0, 0, 0, -180]),
                 np.array([2000.0, 1800, 2500, 180]))


def clean_stream():
    a = make_move(np.array([100.0, 100, 100, 0]), np.array([400.0, 300, 150, 30]), LIM, T)
    b = make_move(a[-1], np.array([200.0, 500, 150, -20]), LIM, T)
    q = np.vstack([a, b[1:]])
    layer = np.r_[np.zeros(len(a), int), np.ones(len(b) - 1, int)]
    return q, layer


def test_clean_stream_passes_and_reports_maxima():
    q, layer = clean_stream()
    st_ = verify_stream(q, T, LIM, layer=layer)
    assert st_.n_samples == len(q)
    assert np.all(st_.max_v <= LIM.v_max) and np.all(st_.max_a <= LIM.a_max)
    assert st_.max_v[0] > 0.5 * LIM.v_max[0]
    v = np.abs(np.diff(q, axis=0)).max(axis=0) / T
    np.testing.assert_allclose(st_.max_v, v)


@settings(max_examples=30, deadline=None)
@given(frac=st.floats(0.05, 0.95), axis=st.integers(0, 3), kind=st.sampled_from(["a", "v"]))
def test_planted_violation_is_named(frac, axis, kind):
    q, layer = clean_stream()
    m = int(frac * (len(q) - 10)) + 5
    q = q.copy()
    if kind == "a":      # a kink: +3·a_max jump in slope from sample m on
        q[m:, axis] += 3.0 * LIM.a_max[axis] * T * T * np.arange(1, len(q) - m + 1)
        q[:, axis] = np.clip(q[:, axis], -1e9, 1e9)
    else:                # a step of 2·v_max·T at sample m
        q[m:, axis] += 2.0 * LIM.v_max[axis] * T
    with pytest.raises(VerificationFailed) as e:
        verify_stream(q, T, LIM, layer=layer, t0_s=5.0)
    err = e.value
    assert err.axis == "xyzc"[axis]
    assert abs(err.t_s - (5.0 + m * T)) <= 2 * T
    assert err.layer == layer[m]
    assert err.quantity in ("v", "a", "j")
    assert err.value > err.limit
    assert f"layer {layer[m]}" in str(err) and f"axis {'xyzc'[axis]}" in str(err)


def test_jerk_only_checked_where_set():
    q, layer = clean_stream()
    lim = AxisLimits(LIM.v_max, LIM.a_max, np.array([1e4, 1e4, 1.0, np.inf]), LIM.q_min,
                     LIM.q_max)
    with pytest.raises(VerificationFailed) as e:
        verify_stream(q, T, lim)
    assert e.value.axis == "z" and e.value.quantity == "j"
    assert "|j|" in str(e.value) and "j_max 1" in str(e.value)


def test_joint_range():
    q, layer = clean_stream()
    q = q.copy()
    q[700:, 3] -= 200.0        # also a velocity step at 700: the range is the earlier report
    q[:700, 1] += 0.0
    lim = AxisLimits(LIM.v_max, LIM.a_max, LIM.j_max, LIM.q_min, LIM.q_max)
    with pytest.raises(VerificationFailed) as e:
        verify_stream(q, T, lim, layer=layer)
    assert e.value.axis == "c"
    assert e.value.t_s <= 700 * T + T


def test_message_format():
    q = np.zeros((50, 4))
    q[25, 1] = 1012.3e-6 * 1.0   # second difference 1012.3 mm/s² at sample 25
    lim = AxisLimits(np.full(4, 1e9), np.full(4, 1000.0), np.full(4, np.inf), np.full(4, -1e3),
                     np.full(4, 1e3))
    with pytest.raises(VerificationFailed) as e:
        verify_stream(q, T, lim, layer=np.full(50, 3), t0_s=12.320)
    msg = str(e.value)
    assert "layer 3 at t=12.344 s: axis y |a| = 1012.3 mm/s² exceeds a_max 1000" in msg
