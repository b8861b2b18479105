"""One plan type: a plan directory reads back as the planner's own ``Plan``, with everything
streaming, previewing and resuming need (the seam that broke ``moldclean plan`` → ``run``)."""
from __future__ import annotations

import numpy as np
import pytest

from app.jobs.motion import build_segment
from app.planning.plan import Plan, make_plan
from app.schemas import PlanRequest
from app.storage.planfiles import PlanFileError, load_plan, save_plan
from tests.planning.plan_fixtures import machine_settings, request_body


@pytest.fixture(scope="module")
def planned():
    machine = machine_settings().to_machine()
    body = request_body("plum_blossom")
    return machine, make_plan(PlanRequest.model_validate(body).to_job(), machine)


@pytest.mark.parametrize("fmt", ["csv", "npz"])
def test_a_plan_directory_loads_as_the_same_plan(planned, tmp_path, fmt):
    machine, plan = planned
    back = load_plan(save_plan(plan, tmp_path / "p", fmt=fmt), machine)
    assert type(back) is Plan
    assert np.array_equal(back.pulses, plan.pulses)
    assert np.array_equal(back.phase, plan.phase) and np.array_equal(back.layer, plan.layer)
    assert np.array_equal(back.layer_cycles, plan.layer_cycles)
    assert np.allclose(back.q, plan.q, atol=5e-7)             # csv keeps 6 decimals
    assert back.cycle_s == plan.cycle_s
    assert len(back.waypoints) == len(plan.waypoints)
    for a, b in zip(back.waypoints, plan.waypoints):
        assert np.allclose(a, b, atol=5e-7)
    assert np.allclose(back.travel.center_xy, plan.travel.center_xy)
    assert back.travel.safe_z_mm == plan.travel.safe_z_mm


@pytest.mark.parametrize("start_layer", [0, 1, 2])
def test_a_loaded_plan_streams_and_resumes_like_the_planned_one(planned, tmp_path,
                                                               start_layer):
    machine, plan = planned
    back = load_plan(save_plan(plan, tmp_path / "p", fmt="npz"), machine)
    actual = np.array([5000, 3000, 1000, 1000], dtype=np.int64)   # somewhere above the mold
    a = build_segment(plan, machine, actual, start_layer)
    b = build_segment(back, machine, actual, start_layer)
    assert np.array_equal(a.targets, b.targets)
    assert (a.prefix, a.first_cycle) == (b.prefix, b.first_cycle)


def test_a_plan_for_another_cycle_is_refused_by_name(planned, tmp_path):
    machine, plan = planned
    folder = save_plan(plan, tmp_path / "p")
    other = machine_settings(cycle_ms=2.0).to_machine()
    with pytest.raises(PlanFileError, match="4 ms cycle.*2 ms"):
        load_plan(folder, other)


def test_what_is_not_a_plan_is_refused_naming_the_file(tmp_path):
    (tmp_path / "summary.json").write_text('{"phases": []}')
    with pytest.raises(PlanFileError, match="summary.json"):
        load_plan(tmp_path, machine_settings().to_machine())
