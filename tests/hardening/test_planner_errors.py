"""A valid request the planner refuses is a 422 with field and rule, not a 503, and the planner
worker survives it (issue 9)."""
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
        assert set(children(svc.proc.pid)) == kids  # same worker: not killed, not replaced
    again = svc.http.post("/api/v1/plans", headers=OP, json=small_request())
    assert again.status_code == 201, again.text
    assert "planner worker process died" not in svc.log.read_text()
