"""Point-to-point moves: exact end points, synchronized axes, v/a/j within limits."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.planning.errors import InfeasiblePlan
from app.planning.machine import AxisLimits
from app.planning.moves import DEFAULT_RAMP_S, make_move
from app.planning.verify import verify_stream

pos = st.lists(st.floats(0, 1000), min_size=4, max_size=4)


def limits(v, a, j):
    return AxisLimits(np.asarray(v, float), np.asarray(a, float), np.asarray(j, float),
                      np.zeros(4), np.full(4, 1000.0))


@settings(max_examples=60, deadline=None)
@given(q0=pos, q1=pos, v=st.lists(st.floats(5, 500), min_size=4, max_size=4),
       a=st.lists(st.floats(20, 5000), min_size=4, max_size=4),
       j=st.lists(st.one_of(st.just(np.inf), st.floats(100, 1e5)), min_size=4, max_size=4),
       cycle=st.sampled_from([1e-3, 2e-3, 4e-3]))
def test_moves_hit_end_points_and_respect_limits(q0, q1, v, a, j, cycle):
    lim = limits(v, a, j)
    q0, q1 = np.array(q0), np.array(q1)
    q = make_move(q0, q1, lim, cycle)
    assert np.array_equal(q[0], q0) and np.array_equal(q[-1], q1)
    jdef = np.where(np.isfinite(lim.j_max), lim.j_max, lim.a_max / DEFAULT_RAMP_S)
    verify_stream(q, cycle, AxisLimits(lim.v_max, lim.a_max, jdef, lim.q_min, lim.q_max))
    # straight line, all axes together: progress fraction is the same on every moving axis
    d = q1 - q0
    mov = np.abs(d) > 1e-6
    if mov.sum() >= 2 and len(q) > 2:
        frac = (q[:, mov] - q0[mov]) / d[mov]
        assert np.allclose(frac, frac[:, :1], atol=1e-9)
        assert np.all(np.diff(frac[:, 0]) >= -1e-12)


def test_zero_length_move_is_one_row():
    lim = limits([100] * 4, [100] * 4, [np.inf] * 4)
    q = make_move(np.full(4, 5.0), np.full(4, 5.0), lim, 1e-3)
    assert q.shape == (1, 4)


def test_long_move_reaches_cruise_speed():
    lim = limits([100, 100, 100, 100], [500] * 4, [5000] * 4)
    q = make_move(np.zeros(4), np.array([800.0, 0, 0, 0]), lim, 1e-3)
    v = np.abs(np.diff(q[:, 0])) / 1e-3
    assert v.max() > 99.0
    assert v[0] < 1.0 and v[-1] < 1.0        # starts and ends at rest


def test_outside_workspace_refused():
    lim = limits([100] * 4, [100] * 4, [np.inf] * 4)
    with pytest.raises(InfeasiblePlan) as e:
        make_move(np.zeros(4), np.array([0, 1200.0, 0, 0]), lim, 1e-3)
    assert e.value.field == "axes.y"
