"""Fault injection → faulted with the decoded reason; SSE resume with Last-Event-ID; reset."""
from __future__ import annotations

import numpy as np

from .support import OP, VW, events_until, is_state, small_request
from .test_job_lifecycle import max_step_counts, plan, start


def running_past(cycle):
    return lambda e: (e.get("event") == "progress" and e["data"]["state"] == "running"
                      and e["data"]["cycle"] > cycle)


def test_emcy_fault_gives_faulted_with_decoded_reason(homed):
    client = homed
    p = plan(client)
    job = start(client, p["id"])
    events_until(client, job["id"], running_past(60))
    client.app.state.ctx.hardware.sim.raise_emcy(2, 0x2310)  # node 2 (Y): over-current
    events = events_until(client, job["id"], is_state("faulted", "completed"))
    assert events[-1]["data"]["state"] == "faulted"
    reason = events[-1]["data"]["reason"]
    assert "node 2" in reason and "0x2310" in reason, reason
    faults = [e for e in events if e.get("event") == "fault"]
    assert faults and faults[-1]["data"]["fault"]["emcy_code"] == 0x2310
    # the healthy axes stopped along the path: no jump in the applied targets
    rows = client.app.state.ctx.hardware.sim.trace()  # one copy: the simulator keeps recording
    steps = np.abs(np.diff(np.array([r[2:] for r in rows], dtype=np.int64), axis=0))
    limit = max_step_counts(client)
    healthy = [0, 2, 3]  # X, Z, C
    assert (steps[:, healthy] <= limit[healthy]).all()
    # Y (node 2) ramps down on its own from the EMCY on, in real time: between two SYNCs that a
    # loaded host sent late it moved for longer than a cycle, never faster than v_max
    cycle = client.app.state.ctx.machine.cycle_s
    dt = np.diff([r[1] for r in rows])
    assert (steps[:, 1] <= limit[1] * (np.maximum(dt, cycle) / cycle + 1)).all()

    drives = client.get("/api/v1/drives", headers=VW).json()
    assert drives["ready"] is False and "node 2" in drives["reason"]
    y = next(d for d in drives["drives"] if d["node_id"] == 2)
    assert y["last_fault"]["emcy_code"] == 0x2310
    # no motion while in fault: 409 with the reason
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": p["id"]})
    assert r.status_code == 409 and r.json()["error"] == "not_ready"
    assert client.app.state.ctx.storage.list_faults()[0]["job_id"] == job["id"]

    r = client.post("/api/v1/drives/reset", headers=OP)
    assert r.status_code == 200, r.text
    if client.get("/api/v1/drives", headers=VW).json()["reason"].startswith("axes"):
        assert client.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
    assert client.get("/api/v1/drives", headers=VW).json()["ready"] is True
    # the faulted job resumes from its next unfinished layer and completes
    before = client.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
    r = client.post(f"/api/v1/jobs/{job['id']}/resume", headers=OP)
    assert r.status_code == 202, r.text
    events = events_until(client, job["id"], is_state("completed", "faulted"),
                          last_id=str(before["last_event_id"]))
    assert events[-1]["data"]["state"] == "completed", events[-1]
    after = client.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
    assert after["runs"][1]["start_layer"] == before["last_completed_layer"] + 1
    assert [c["layer"] for c in after["checkpoints"]] == [0, 1]


def test_drive_command_fault_is_503_with_emcy(client):
    client.app.state.ctx.hardware.sim.raise_emcy(3, 0x8611)  # Z following error
    events_ok = client.app.state.ctx.hardware.sim.wait_for(
        lambda: client.app.state.ctx.hardware.readiness()[0] is False, 2.0)
    assert events_ok
    r = client.post("/api/v1/drives/home", headers=OP, json={})
    assert r.status_code in (409, 503), r.text
    body = r.json()
    assert "0x8611" in body["detail"] or "node 3" in body["detail"]


def test_events_resume_with_last_event_id(homed):
    client = homed
    p = plan(client)
    job = start(client, p["id"])
    first = events_until(client, job["id"], running_past(30))
    last_id = [e["id"] for e in first if "id" in e][-1]
    rest = events_until(client, job["id"], is_state("completed", "faulted"), last_id=last_id)
    assert rest[0]["event"] == "snapshot" and "id" not in rest[0]
    ids = [int(e["id"]) for e in rest if "id" in e]
    assert ids[0] == int(last_id) + 1 and ids == list(range(ids[0], ids[0] + len(ids)))
    # a finished job's stream replays and ends by itself
    again = events_until(client, job["id"], lambda e: False)
    assert again[-1]["event"] == "state" and again[-1]["data"]["state"] == "completed"


def test_plan_views_trajectory_waypoints_preview(client):
    p = plan(client)
    pid = p["id"]
    assert client.get("/api/v1/plans", headers=VW).json()["items"][0]["id"] == pid
    one = client.get(f"/api/v1/plans/{pid}", headers=VW).json()
    given = small_request()
    given["cleaning"].update(max_facing_error_deg=0.0,   # the request as planned: defaults filled
                             allow_uncleaned=False)
    assert one["request"] == given and one["matches_machine"] is True
    csv = client.get(f"/api/v1/plans/{pid}/trajectory?layer=1&every=5", headers=VW)
    assert csv.headers["content-type"].startswith("text/csv")
    lines = csv.text.strip().split("\n")
    assert lines[0] == ("cycle,t_s,phase,layer,x_mm,y_mm,z_mm,c_deg,"
                        "x_pulses,y_pulses,z_pulses,c_pulses")
    rows = [ln.split(",") for ln in lines[1:]]
    assert rows and all(r[3] == "1" for r in rows)
    assert "contour" in {r[2] for r in rows}
    assert np.all(np.diff([int(r[0]) for r in rows]) == 5)
    js = client.get(f"/api/v1/plans/{pid}/trajectory?every=10",
                    headers={**VW, "Accept": "application/json"}).json()
    assert js["columns"][0] == "cycle" and len(js["rows"]) == -(-one["summary"]["n_cycles"] // 10)
    r = client.get(f"/api/v1/plans/{pid}/trajectory?layer=9", headers=VW)
    assert r.status_code == 422 and r.json()["field"] == "layer"
    wp = client.get(f"/api/v1/plans/{pid}/waypoints", headers=VW).json()
    assert [len(layer["points"]) for layer in wp["layers"]] == [12, 12]
    svg = client.get(f"/api/v1/plans/{pid}/preview.svg", headers=VW)
    assert svg.headers["content-type"].startswith("image/svg+xml")
    # a straight mold: the second layer runs on the first one's path, named and not drawn again
    assert svg.text.startswith("<svg") and svg.text.count("<polyline") == 1 + 8 + 8
    assert "layer 2: " in svg.text and "path of layer 1" in svg.text and "layer 0" not in svg.text
    assert "limit 400" in svg.text and "<polygon" in svg.text  # limits and the wall contour
    zh = client.get(f"/api/v1/plans/{pid}/preview.svg?lang=zh-CN", headers=VW).text
    assert "限值 400" in zh and "第 2 层" in zh and "MoldcleanSC" in zh
    bad = client.get(f"/api/v1/plans/{pid}/preview.svg?lang=fr", headers=VW)
    assert bad.status_code == 422 and bad.json()["field"] == "lang"
    m = client.get("/api/v1/machine", headers=VW).json()
    assert m["cycle_ms"] == client.app.state.ctx.settings.machine.cycle_ms and 0 < m["bus_load_percent"] < 50


def test_motion_process_killed_mid_job_then_reset_restarts_it(homed):
    """The drive layer runs in its own process: its death faults the job and every axis with
    the reason; POST /drives/reset starts a new motion process (fresh drives, to be homed)."""
    import os
    import signal

    client = homed
    hw = client.app.state.ctx.hardware
    p = plan(client)
    job = start(client, p["id"])
    events_until(client, job["id"], running_past(30))
    old_pid = hw.system.pid
    os.kill(old_pid, signal.SIGKILL)
    events = events_until(client, job["id"], is_state("faulted", "completed"))
    assert events[-1]["data"]["state"] == "faulted"
    assert "motion process" in events[-1]["data"]["reason"]
    assert "SIGKILL" in events[-1]["data"]["reason"]
    drives = client.get("/api/v1/drives", headers=VW).json()
    assert drives["ready"] is False and "motion process" in drives["reason"]
    assert [d["state"] for d in drives["drives"]] == ["fault"] * 4
    assert all(d["last_fault"]["source"] == "motion-process" for d in drives["drives"])
    health = client.get("/healthz").json()
    assert health["status"] == "degraded" and "SIGKILL" in health["reason"]
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": p["id"]})
    assert r.status_code == 409 and r.json()["error"] == "not_ready"

    r = client.post("/api/v1/drives/reset", headers=OP)
    assert r.status_code == 200, r.text
    assert hw.system.pid != old_pid and hw.system.alive
    drives = client.get("/api/v1/drives", headers=VW).json()
    assert drives["ready"] is True and not any(d["referenced"] for d in drives["drives"])
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": p["id"]})  # fresh drives
    assert r.status_code == 409 and "not referenced" in r.json()["detail"], r.text
    assert client.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
    r = client.post(f"/api/v1/jobs/{job['id']}/resume", headers=OP)
    assert r.status_code == 202, r.text
    events = events_until(client, job["id"], is_state("completed", "faulted"),
                          last_id=str(r.json()["last_event_id"]))
    assert events[-1]["data"]["state"] == "completed", events[-1]
