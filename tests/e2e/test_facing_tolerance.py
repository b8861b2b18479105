"""Wavy plums on the paper's machine (C exactly ±180°, one loop): with a facing tolerance C is
held inside its range where the wall normal would leave it, and the bound holds on every cycle
— checked from the written stream against the wall normal computed independently
(:mod:`tests.e2e.request_matrix`: a dense polyline of the wall from the mold's own formula).

The tolerance a plum needs is a property of the wall, not of the planner's choices: a layer
starts at C = −180° and ends at +180°, so every wall point whose normal, unwrapped along the
loop, lies beyond ±180° is faced from the range's end, and the least such overshoot over every
start point and whole turn is what must be allowed. For the 7-petal 450/30 plum that is
14.2°, also by the brute force below, which knows nothing of the planner.
"""
from __future__ import annotations

import numpy as np
import pytest

from .request_matrix import body, plan_case


@pytest.fixture(scope="module")
def gantry():
    from app.config.settings import load_settings

    from .request_matrix import GANTRY

    return load_settings(GANTRY).to_machine()


def _plum(petals: int, r0: float, amplitude: float, phase: float = 0.0,
          tolerance: float | None = None) -> dict:
    req = body("plum_blossom", "improved_bspline", "alternate", petals=petals)
    req["mold"].update(petals=petals, r0_mm=r0, amplitude_mm=amplitude, phase_deg=phase)
    if tolerance is not None:
        req["cleaning"]["max_facing_error_deg"] = tolerance
    return req


def least_overshoot_deg(petals: int, r0: float, amplitude: float, phase: float = 0.0) -> float:
    """Brute force, from the wall's formula alone: over every start point and whole turn, the
    least amount by which the unwrapped normal of one loop leaves [−180°, 180°]."""
    th = np.linspace(0.0, 2 * np.pi, 20_000, endpoint=False)
    r = r0 + amplitude * np.cos(petals * (th - np.radians(phase)))
    x, y = r * np.cos(th), r * np.sin(th)
    tx, ty = np.roll(x, -1) - np.roll(x, 1), np.roll(y, -1) - np.roll(y, 1)
    phi = np.degrees(np.unwrap(np.arctan2(-tx, ty)))
    loop = np.r_[phi, phi + 360.0, phi[:1] + 720.0]
    n, best = phi.size, np.inf
    for i in range(0, n, 4):
        w = loop[i:i + n + 1]
        for k in range(-3, 4):
            best = min(best, max(-180.0 - (w.min() + 360 * k), w.max() + 360 * k - 180.0, 0.0))
    return float(best)


@pytest.mark.parametrize("petals, r0, amplitude, phase, need", [
    (5, 450, 40, 0, 10.0), (5, 450, 20, 0, 0.6), (8, 500, 50, 0, 6.7),
    (6, 500, 50, 15, 3.8), (6, 500, 50, 45, 3.8)])
def test_a_wavy_plum_is_refused_exactly_then_plans_with_12_deg_within_the_bound(
        gantry, tmp_path, petals, r0, amplitude, phase, need):
    refused = plan_case("exact", _plum(petals, r0, amplitude, phase), gantry, tmp_path / "a")
    assert not refused.planned and refused.field == "cleaning.max_facing_error_deg"
    assert f"max_facing_error_deg at least {need:.1f} (now 0)" in refused.reason
    res = plan_case("tol12", _plum(petals, r0, amplitude, phase, 12.0), gantry, tmp_path / "b")
    assert res.planned, res.reason
    assert res.problems == []                       # every independent check, facing ≤ 12°
    assert need - 0.1 < res.facing_all_deg <= need + 0.02
    assert least_overshoot_deg(petals, r0, amplitude, phase) == pytest.approx(need, abs=0.06)


def test_the_7_petal_plum_needs_14_deg_and_the_refusal_says_so(gantry, tmp_path):
    assert least_overshoot_deg(7, 450, 30) == pytest.approx(14.23, abs=0.02)
    res = plan_case("tol12", _plum(7, 450, 30, tolerance=12.0), gantry, tmp_path / "a")
    assert not res.planned and res.field == "cleaning.max_facing_error_deg"
    assert "max_facing_error_deg at least 14.3 (now 12)" in res.reason
    res = plan_case("tol14.3", _plum(7, 450, 30, tolerance=14.3), gantry, tmp_path / "b")
    assert res.planned and res.problems == [], res.reason or res.problems
    assert 14.1 < res.facing_all_deg <= 14.3
