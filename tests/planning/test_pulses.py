"""Absolute rounding to pulses: ≤ ½ pulse error, no drift, int32 and per-cycle step checks."""
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from app.planning.errors import InfeasiblePlan
from app.planning.pulses import to_pulses

PPU = np.array([1000.0, 1000.0, 1000.0, 100.0])
MPC = np.array([500, 500, 500, 500])


def smooth_layer(rng, n=3000):
    t = np.linspace(0, 2 * np.pi, n)
    amp = rng.uniform(50, 200, 4)
    # closed loop: every axis ends where it started (c sweeps ±amp deg)
    return 1000 + amp * np.column_stack([np.cos(t) - 1, np.sin(t), 0 * t, np.sin(2 * t)])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31))
def test_absolute_rounding_error_at_most_half_pulse(seed):
    q = smooth_layer(np.random.default_rng(seed))
    p = to_pulses(q, PPU, MPC)
    assert p.dtype == np.int64
    assert np.all(np.abs(p - q * PPU) <= 0.5 + 1e-9)


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2 ** 31), layers=st.integers(2, 100))
def test_no_drift_over_identical_layers_unlike_accumulation(seed, layers):
    q1 = smooth_layer(np.random.default_rng(seed), 1500)
    q = np.vstack([q1] * layers)                      # layer ends where it started
    p = to_pulses(q, PPU, MPC * 10)
    n = len(q1)
    # every layer gets identical pulses: no drift at all
    assert np.array_equal(p[-n:], p[:n])
    assert np.all(np.abs(p - q * PPU) <= 0.5 + 1e-9)
    # the rejected method (round each increment, accumulate) drifts: the reference fact
    inc = np.rint(np.diff(q * PPU, axis=0))
    acc = np.rint(q[0] * PPU) + np.r_[np.zeros((1, 4)), np.cumsum(inc, axis=0)]
    err_acc = np.abs(acc - q * PPU).max()
    assert err_acc > 0.5       # accumulated rounding leaves the ½-pulse band


def test_int32_overflow_names_axis_and_cycle():
    q = np.zeros((5, 4))
    q[3, 2] = 2.2e6           # mm · 1000 pulses/mm > 2^31
    with pytest.raises(InfeasiblePlan) as e:
        to_pulses(q, PPU, np.full(4, 1e12), t0_cycle=100)
    assert "axis z" in str(e.value) and "cycle 103" in str(e.value) and "int32" in str(e.value)


def test_step_limit_names_axis_cycle_value():
    q = np.zeros((6, 4))
    q[4:, 1] = 0.6            # 600 pulses in one cycle, max 500
    with pytest.raises(InfeasiblePlan) as e:
        to_pulses(q, PPU, MPC)
    msg = str(e.value)
    assert "axis y" in msg and "cycle 4" in msg and "600" in msg and "500" in msg
    assert e.value.field == "axes.y"


def test_exact_step_limit_is_allowed():
    q = np.zeros((3, 4))
    q[1:, 0] = 0.5
    assert to_pulses(q, PPU, MPC)[1, 0] == 500
