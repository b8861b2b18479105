"""kill -9 of the service mid-job, restart → interrupted → resume runs exactly the remaining layers.

The embedded simulated drives live inside the service's motion process, which stops them along
the path and exits when the service dies: the restarted service starts fresh simulated drives
(not referenced, at the park position). What
stays meaningful and is tested: the job record survives with its last committed layer, is marked
interrupted, and a resume homes nothing by itself (409 until the operator homes), then makes a
limit-checked re-entry move from the drives' actual position and runs only the unfinished
layers. On real drives the drives' own heartbeat consumers quick-stop them when the host dies
(drive layer HIL tests).
"""
from __future__ import annotations

import json

from polling import until

from tests.api.support import OP, VW, Service, alive, children, is_state, service_settings, small_request


def test_kill9_mid_job_then_resume_runs_exactly_the_remaining_layers(tmp_path):
    settings_file = tmp_path / "settings.json"
    settings_file.write_text(json.dumps(service_settings().model_dump(mode="json")))
    data = tmp_path / "data"

    a = Service(settings_file, data)
    try:
        p = a.http.post("/api/v1/plans", headers=OP, json=small_request(layers=3)).json()
        assert a.http.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
        job = a.http.post("/api/v1/jobs", headers=OP, json={"plan_id": p["id"]}).json()
        a.events(job["id"], lambda e: e.get("event") == "layer_done" and e["data"]["layer"] == 0)
        kids = children(a.proc.pid)
        assert len(kids) >= 2, kids  # the motion process and the planner worker
    finally:
        a.kill9()  # mid-job: layer 0 committed, layer 1 under way
    # nothing of the dead service stays behind: motion process and planner worker exit too
    until(lambda: not any(alive(k) for k in kids), 15, "the killed service's child processes gone",
          every_s=0.1)

    b = Service(settings_file, data)
    try:
        rec = b.http.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
        assert rec["state"] == "interrupted", rec
        assert "(re)started" in rec["reason"]
        done = rec["last_completed_layer"]
        assert done in (0, 1)  # the kill landed after layer 0's checkpoint, before the end
        assert [c["layer"] for c in rec["checkpoints"]] == list(range(done + 1))
        # fresh simulated drives: not referenced → no motion until homed
        r = b.http.post(f"/api/v1/jobs/{job['id']}/resume", headers=OP)
        assert r.status_code == 409 and r.json()["error"] == "not_ready", r.text
        assert b.http.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
        r = b.http.post(f"/api/v1/jobs/{job['id']}/resume", headers=OP)
        assert r.status_code == 202, r.text
        events = b.events(job["id"], is_state("completed", "faulted"),
                          last_id=str(r.json()["last_event_id"]))
        assert events[-1]["data"]["state"] == "completed", events[-1]
        layers = [e["data"]["layer"] for e in events if e.get("event") == "layer_done"]
        assert layers == list(range(done + 1, 3))  # exactly the remaining layers
        rec = b.http.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
        assert [c["layer"] for c in rec["checkpoints"]] == [0, 1, 2]
        runs = rec["runs"]
        assert len(runs) == 2 and runs[1]["start_layer"] == done + 1
        # the killed process's run is closed too: an end time and the result "interrupted"
        assert runs[0]["ended_at"] is not None and runs[0]["result"] == "interrupted", runs[0]
        assert runs[0]["cycles_acked"] >= 0 and runs[0]["ended_at"] <= runs[1]["started_at"]
        plan = b.http.get(f"/api/v1/plans/{p['id']}", headers=VW).json()
        first = plan["summary"]["layers"][done + 1]["first_cycle"]
        assert runs[1]["plan_first_cycle"] == first and runs[1]["result"] == "completed"
        assert rec["last_cycle_acked"] == plan["summary"]["n_cycles"] - 1
        history = [h["state"] for h in rec["history"]]
        assert history[-4:] == ["starting", "running", "completing", "completed"]
        assert "interrupted" in history
    finally:
        assert b.stop() == 0  # SIGTERM: graceful shutdown, clean exit
