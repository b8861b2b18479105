"""A valid request the planner refuses is a 422 with field and rule, not a 503, and the planner
worker survives it."""
from __future__ import annotations

from tests.api.support import OP, children, small_request

from .conftest import failing_rectangle


def test_verification_failure_is_422_and_the_worker_survives(start_service):
    svc = start_service()
    ok = svc.http.post("/api/v1/plans", headers=OP, json=small_request())
    assert ok.status_code == 201, ok.text
    kids = set(children(svc.proc.pid))  # the motion process and the planner worker
    for _ in range(3):
        r = svc.http.post("/api/v1/plans", headers=OP, json=failing_rectangle())
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["error"] == "verification_failed", body
        assert body["field"] == "cleaning.waypoints_per_layer", body
        assert "deviates" in body["detail"] and "limit" in body["detail"], body
        v = body["verification"]
        assert v["layer"] == 0 and v["quantity"] == "deviation" and v["value"] > v["limit"], v
        assert set(children(svc.proc.pid)) == kids  # same worker: not killed, not replaced
    again = svc.http.post("/api/v1/plans", headers=OP, json=small_request())
    assert again.status_code == 201, again.text
    assert "planner worker process died" not in svc.log.read_text()


def test_planner_timeout_counts_from_the_start_of_work_not_the_queue(start_service):
    """Three plans of ≈ 4.4 s each (idle machine) sent at once, timeout 10 s: the third waits
    ≈ 9 s in the queue, so a timeout counted from the queue would give it 503."""
    import concurrent.futures

    import httpx

    svc = start_service(planner_timeout_s=10.0)
    heavy = small_request(layers=2, waypoints=1000)

    def post(_):
        with httpx.Client(base_url=svc.url, timeout=120) as c:
            return c.post("/api/v1/plans", headers=OP, json=heavy)

    with concurrent.futures.ThreadPoolExecutor(3) as pool:
        answers = list(pool.map(post, range(3)))
    assert [r.status_code for r in answers] == [201, 201, 201], [r.text for r in answers]
