"""Commands that race each other through the API get one of their answers, never a 500."""
from __future__ import annotations

import threading

from tests.api.support import OP, VW, small_request


def test_starting_a_job_while_its_plan_is_deleted_is_404_or_409(start_service):
    svc = start_service()
    assert svc.http.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
    outcomes = set()
    for _ in range(8):
        plan = svc.http.post("/api/v1/plans", headers=OP, json=small_request(layers=1)).json()
        go = threading.Barrier(2)
        got: dict[str, int] = {}

        def start(plan_id: str = plan["id"], go: threading.Barrier = go,
                  got: dict[str, int] = got) -> None:
            go.wait()
            got["start"] = svc.http.post("/api/v1/jobs", headers=OP,
                                         json={"plan_id": plan_id}).status_code

        def delete(plan_id: str = plan["id"], go: threading.Barrier = go,
                   got: dict[str, int] = got) -> None:
            go.wait()
            got["delete"] = svc.http.delete(f"/api/v1/plans/{plan_id}", headers=OP).status_code

        threads = [threading.Thread(target=start), threading.Thread(target=delete)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(60)
        outcome = (got["start"], got["delete"])
        assert outcome in {(202, 409), (404, 204)}, outcome
        outcomes.add(outcome)
        if got["start"] == 202:  # the job runs its plan to the end; the plan stays
            jobs = svc.http.get("/api/v1/jobs?limit=1", headers=VW).json()["items"]
            svc.events(jobs[0]["id"], lambda e: e.get("event") == "state" and
                       e["data"]["state"] in ("completed", "faulted", "aborted"))
            assert svc.http.get(f"/api/v1/plans/{plan['id']}", headers=VW).status_code == 200
    assert "Traceback" not in svc.log.read_text()
