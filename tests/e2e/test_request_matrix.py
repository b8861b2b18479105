"""The request matrix on configs/gantry.toml, and property tests over the same
space at smaller sizes.

Every request either plans — and what was written (summary.json, waypoints.csv,
trajectory.npz) passes the independent check of :mod:`tests.e2e.request_matrix` — or is
refused with an ``InfeasiblePlan`` whose field names a geometric limit. The cases are planned
in-process (the planner is the unit under test here; the CLI and service paths have their own
black-box tests) and written with ``save_plan(plan, out, fmt="npz")``.

Size: 216 base cases (3 shapes × 4 methods × 3 directions × taper −/0/+ × press 0/10) and 57
waypoints_per_layer / tolerance_mm variants. Every 5th case (56, covering every value of every
axis of the matrix) is unmarked; the rest is marked ``slow`` (``-m "not slow"`` leaves them
out). ``python3 bench/bench_matrix.py`` prints the outcome of all of them (docs/benchmarks.md).
"""
from __future__ import annotations

import json
import os
import re

import pytest
from hypothesis import HealthCheck, assume, example, given, note, settings
from hypothesis import strategies as st

from .request_matrix import (
    GANTRY,
    GEOMETRIC_FIELDS,
    METHODS,
    SHAPES,
    SIMULATOR,
    Machine,
    base_matrix,
    body,
    check_written,
    ci_subset,
    plan_case,
    variant_matrix,
)

CASES = base_matrix() + variant_matrix()
FAST = {name for name, _ in ci_subset(base_matrix()) + ci_subset(variant_matrix())}


@pytest.fixture(scope="module")
def gantry():
    from app.config.settings import load_settings

    return load_settings(GANTRY).to_machine()


def _assert_outcome(res) -> None:
    if res.planned:
        assert not res.problems, f"{res.name}: " + "; ".join(res.problems)
        return
    assert res.field in GEOMETRIC_FIELDS, f"{res.name}: refused for {res.field}: {res.reason}"
    assert re.search(r"\d", res.reason), res.reason          # the reason names the numbers


@pytest.mark.parametrize("name, req", [
    pytest.param(name, req, id=name, marks=() if name in FAST else pytest.mark.slow)
    for name, req in CASES])
def test_request_plans_and_checks_out_or_is_refused_for_geometry(name, req, gantry, tmp_path):
    _assert_outcome(plan_case(name, req, gantry, tmp_path / "plan"))


@pytest.mark.parametrize("name, req", [pytest.param(n, r, id=n)
                                       for n, r in ci_subset(base_matrix(), every=11)])
def test_the_embedded_default_plans_the_same_requests(name, req, tmp_path):
    """configs/simulator.toml (the embedded default: same axes, 4 ms cycle), every 11th case."""
    from app.config.settings import load_settings

    machine = load_settings(SIMULATOR).to_machine()
    _assert_outcome(plan_case(name, req, machine, tmp_path / "plan", SIMULATOR))


def test_rectangles_and_alternating_plums_plan(gantry, tmp_path):
    """The 800 × 600 rounded rectangle (corner 100) in every direction, and several alternating
    layers of c2_spline / bspline plums, plan and pass the independent check."""
    reqs = [body("rounded_rectangle", "improved_bspline", d) for d in ("alternate", "ccw", "cw")]
    reqs += [body("plum_blossom", m, "alternate", height=200) for m in ("c2_spline", "bspline")]
    for i, req in enumerate(reqs):
        res = plan_case(f"example-{i}", req, gantry, tmp_path / f"p{i}")
        assert res.planned and not res.problems, (res.reason, res.problems)


def test_a_wall_that_needs_more_than_the_c_range_is_refused_naming_need_and_range(gantry,
                                                                                   tmp_path):
    req = body("plum_blossom", "improved_bspline", "alternate", petals=8)
    req["mold"]["petals"] = 8
    res = plan_case("wavy", req, gantry, tmp_path / "p")
    assert not res.planned and res.field == "cleaning.max_facing_error_deg"
    assert "needs 373.29" in res.reason and "has 360 deg" in res.reason
    assert "max_facing_error_deg at least 6.7" in res.reason


def test_the_checker_catches_a_broken_stream(gantry, tmp_path):
    """The independent check is not vacuous: a written trajectory with one C sample pushed past
    its limit, or a jerk spike, fails it."""
    import numpy as np

    out = tmp_path / "p"
    res = plan_case("round", body("round", "c2_spline", "alternate"), gantry, out)
    assert res.planned and not res.problems
    path = out / "trajectory.npz"
    with np.load(path) as z:
        arrays = {k: z[k].copy() for k in z.files}
    k = len(arrays["q"]) // 2
    arrays["q"][k, 3] = 180.0 + 1e-6
    arrays["q"][k + 10, 0] += 1e-3
    np.savez(path, **arrays)
    bad = check_written("round", body("round", "c2_spline", "alternate"), out, Machine())
    text = " ".join(bad.problems)
    assert "axis c leaves its range" in text and "axis x |j|" in text


# --------------------------------------------------------------------------- properties

@st.composite
def requests(draw):
    shape = draw(st.sampled_from(SHAPES))
    kw = {}
    if shape == "round":
        kw["r0_mm"] = draw(st.floats(150, 500))
    elif shape == "plum_blossom":
        r0 = draw(st.floats(250, 500))
        petals = draw(st.integers(3, 8))
        kw.update(r0_mm=r0, petals=petals, amplitude_mm=draw(st.floats(0, 0.12)) * r0,
                  phase_deg=draw(st.floats(0, 360 / petals)))
    else:
        w, d = draw(st.floats(300, 1000)), draw(st.floats(300, 1000))
        kw.update(width_mm=w, depth_mm=d,
                  corner_radius_mm=draw(st.floats(45, min(w, d) / 2 - 30)))
    req = body(shape, draw(st.sampled_from(METHODS)),
               draw(st.sampled_from(["alternate", "ccw", "cw"])),
               taper=draw(st.floats(-30, 30)), press=draw(st.sampled_from([0.0, 5.0, 15.0])),
               height=draw(st.floats(60, 140)))
    req["mold"].update(kw)
    if draw(st.booleans()):
        req["cleaning"]["waypoints_per_layer"] = draw(st.integers(12, 200))
    else:
        req["cleaning"]["tolerance_mm"] = draw(st.floats(0.1, 1.0))
    return req


# reproducible in CI (the same examples every run); random elsewhere, to keep exploring
@settings(max_examples=12, deadline=None, derandomize=bool(os.environ.get("CI")),
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(requests())
# a tight corner (56 mm): the checker reads the wall normal along its segment (0.957°, as the
# planner); a vertex's own normal is 0.07° off there
@example(req={"mold": {"shape": "rounded_rectangle", "width_mm": 300.0, "depth_mm": 900.0,
                       "corner_radius_mm": 56.3891135078982, "height_mm": 60.0, "taper_mm": 0.0,
                       "center_mm": [1000, 900], "rim_z_mm": 500},
              "cleaning": {"brush_diameter_mm": 80.0, "press_mm": 0.0, "layer_pitch_mm": 60.0,
                           "interpolation": "c2_spline", "direction": "alternate",
                           "feed_mm_s": None, "tolerance_mm": 0.453125}})
def test_any_request_plans_and_checks_out_or_is_refused_for_geometry(gantry, tmp_path_factory,
                                                                     req):
    from pydantic import ValidationError

    from app.schemas import PlanRequest

    try:
        PlanRequest.model_validate(req)
    except ValidationError:
        assume(False)                         # malformed input is the schema's business
    note(json.dumps(req))
    _assert_outcome(plan_case("property", req, gantry, tmp_path_factory.mktemp("prop") / "p"))
