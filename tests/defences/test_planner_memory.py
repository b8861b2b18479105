"""The planner worker's memory backstop: a plan that outgrows ``service.planner_memory_mb``
(here: a tiny cap, the estimate check switched off) is a 422 naming the key, the worker lives."""
from __future__ import annotations

from app.planning.errors import InfeasiblePlan
from app.schemas import PlanRequest
from app.service.planner_pool import PlannerPool
from tests.api.support import service_settings, small_request


def test_a_plan_above_the_memory_cap_is_refused_and_the_worker_survives():
    machine = service_settings().to_machine()
    heavy = small_request(layers=5)
    heavy["cleaning"]["feed_mm_s"] = 0.12  # ≈ 4 M cycles: ≈ 800 MB, above the 512 MB slack
    pool = PlannerPool(timeout_s=300, memory_bytes=1)  # the cap is the start-up size + slack
    try:
        try:
            pool(PlanRequest.model_validate(heavy).to_job(), machine)
        except InfeasiblePlan as exc:
            assert "service.planner_memory_mb" in str(exc)
        else:
            raise AssertionError("the plan fitted under the cap")
        [pid] = pool.worker_pids()
        ok = pool(PlanRequest.model_validate(small_request()).to_job(), machine)
        assert ok.summary["n_cycles"] > 0 and pool.worker_pids() == [pid]
    finally:
        pool.close()
