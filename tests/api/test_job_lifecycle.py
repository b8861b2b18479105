"""Full job life cycle against the real app and the simulated drives on a virtual bus."""
from __future__ import annotations

import numpy as np

from .support import OP, VW, events_until, is_state, small_request


def plan(client, **kw) -> dict:
    r = client.post("/api/v1/plans", headers=OP, json=small_request(**kw))
    assert r.status_code == 201, r.text
    return r.json()


def start(client, plan_id, **body) -> dict:
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": plan_id, **body})
    assert r.status_code == 202, r.text
    return r.json()


def running_job(client, past_cycle: int, **plan_kw) -> dict:
    """A job on a new plan, once its progress says running beyond ``past_cycle``."""
    job = start(client, plan(client, **plan_kw)["id"])
    events_until(client, job["id"], lambda e: e.get("event") == "progress"
                 and e["data"]["state"] == "running" and e["data"]["cycle"] > past_cycle)
    return job


def trace_targets(client) -> np.ndarray:
    """The targets the simulated drives applied, one row per SYNC (node 1..4)."""
    sim = client.app.state.ctx.hardware.sim
    return np.array([row[2:] for row in sim.trace()], dtype=np.int64)


def max_step_counts(client) -> np.ndarray:
    m = client.app.state.ctx.machine
    return np.ceil(m.limits.v_max * m.cycle_s * m.pulses_per_unit) + 1


def test_full_life_cycle(homed):
    client = homed
    p = plan(client)
    job = start(client, p["id"])
    assert job["state"] in ("starting", "running")
    events = events_until(client, job["id"], is_state("completed", "faulted", "aborted"))
    states = [e["data"]["state"] for e in events if e.get("event") == "state"]
    assert states[-1] == "completed", events[-5:]
    assert states[-4:] == ["starting", "running", "completing", "completed"]
    seqs = [int(e["id"]) for e in events if "id" in e]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    layers = [e["data"]["layer"] for e in events if e.get("event") == "layer_done"]
    assert layers == [0, 1]
    # progress at >= 5 Hz while running
    prog = [e["data"] for e in events if e.get("event") == "progress"]
    t_run = [e["data"]["at"] for e in events if e.get("event") == "state"
             and e["data"]["state"] in ("running", "completing")]
    assert len(prog) >= 5 * (t_run[-1] - t_run[0]) * 0.9
    assert prog[-1]["percent"] <= 100.0

    r = client.get(f"/api/v1/jobs/{job['id']}", headers=VW)
    body = r.json()
    assert body["state"] == "completed" and body["percent"] == 100.0
    assert [c["layer"] for c in body["checkpoints"]] == [0, 1]
    assert body["last_completed_layer"] == 1
    assert body["last_cycle_acked"] == body["n_cycles"] - 1
    assert [h["state"] for h in body["history"]][:2] == ["queued", "starting"]
    assert body["timing"]["lateness_p99_us"] >= 0

    # the drives received the plan exactly as planned, cycle by cycle
    stored = client.app.state.ctx.library.load(p["id"])
    tr = trace_targets(client)
    planned = stored.pulses
    k = int(np.flatnonzero((tr == planned[1]).all(axis=1))[0]) - 1
    assert (tr[k:k + len(planned)] == planned).all()

    # the audit log recorded who started it
    audit = client.app.state.ctx.storage.list_audit()
    assert any(a["action"] == "job.start" and a["result"] == "ok" and a["role"] == "operator"
               for a in audit)


def test_hold_resume_keeps_the_trace_continuous(homed):
    client = homed
    job = running_job(client, 100)
    r = client.post(f"/api/v1/jobs/{job['id']}/hold", headers=OP)
    assert r.status_code == 202, r.text
    events_until(client, job["id"], is_state("held"))
    assert client.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()["state"] == "held"
    r = client.post(f"/api/v1/jobs/{job['id']}/resume", headers=OP)
    assert r.status_code == 202, r.text
    events = events_until(client, job["id"], is_state("completed", "faulted"))
    assert events[-1]["data"]["state"] == "completed", events[-1]
    tr = trace_targets(client)
    steps = np.abs(np.diff(tr, axis=0))
    assert (steps <= max_step_counts(client)).all(), steps.max(axis=0)
    # the hold really stopped: some consecutive SYNCs with the same target on every axis
    still = (steps == 0).all(axis=1)
    assert still.any()


def test_abort_stops_and_disables(homed):
    client = homed
    p = plan(client)
    job = start(client, p["id"])
    events_until(client, job["id"], lambda e: e.get("event") == "progress"
                 and e["data"]["cycle"] > 50)
    r = client.post(f"/api/v1/jobs/{job['id']}/abort", headers=OP)
    assert r.status_code == 202 and r.json()["state"] == "aborting"
    events = events_until(client, job["id"], is_state("aborted", "faulted"))
    assert events[-1]["data"]["state"] == "aborted"
    drives = client.get("/api/v1/drives", headers=VW).json()["drives"]
    assert all(d["state"] != "operation_enabled" for d in drives)
    steps = np.abs(np.diff(trace_targets(client), axis=0))
    assert (steps <= max_step_counts(client)).all()
    r = client.post(f"/api/v1/jobs/{job['id']}/resume", headers=OP)
    assert r.status_code == 409 and r.json()["error"] == "invalid_state"


def test_second_job_is_409_busy(homed):
    client = homed
    p = plan(client)
    job = start(client, p["id"])
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": p["id"]})
    assert r.status_code == 409 and r.json()["error"] == "busy"
    assert job["id"] in r.json()["detail"]
    r = client.post("/api/v1/drives/home", headers=OP, json={})
    assert r.status_code == 409 and r.json()["error"] == "busy"
    client.post(f"/api/v1/jobs/{job['id']}/abort", headers=OP)
    events_until(client, job["id"], is_state("aborted", "faulted"))


def test_job_refused_when_not_referenced(client):
    p = plan(client)
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": p["id"]})
    assert r.status_code == 409
    body = r.json()
    assert body["error"] == "not_ready" and "not referenced" in body["detail"]
    assert client.get("/api/v1/jobs", headers=VW).json()["items"] == []


def test_override_at_50_then_120_percent_keeps_the_path_and_the_limits(homed):
    """A job at 50 % then 120 %: the drives get the planned points at another rate (on the
    planned path within rounding and the Catmull–Rom bow), velocity and acceleration within
    the axis limits, and the job's record keeps both changes with what the path allowed."""
    from path_checks import hermite_bow, path_gaps

    from drivers.cycle.scaling import MIN_BUDGET

    client = homed
    job = running_job(client, 100, layers=2, waypoints=12)
    r = client.post(f"/api/v1/jobs/{job['id']}/override", headers=OP, json={"percent": 50})
    assert r.status_code == 202, r.text
    assert r.json()["override"]["percent"] == 50 and r.json()["override"]["effective_percent"] == 50
    events_until(client, job["id"], lambda e: e.get("event") == "progress"
                 and e["data"]["rate"] == 0.5)
    r = client.post(f"/api/v1/jobs/{job['id']}/override", headers=OP, json={"percent": 120})
    assert r.status_code == 202, r.text
    eff = r.json()["override"]["effective_percent"]
    assert 100.0 <= eff <= 120.0, r.json()["override"]
    events = events_until(client, job["id"], is_state("completed", "faulted"))
    assert events[-1]["data"]["state"] == "completed", events[-1]
    rates = [e["data"]["rate"] for e in events if e.get("event") == "progress"]
    assert max(rates) > 1.0, rates  # faster than planned where the limits allowed it
    body = client.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
    assert [c["percent"] for c in body["override"]["changes"]] == [50, 120]
    assert body["override"]["changes"][1]["effective_percent"] == eff
    assert client.post(f"/api/v1/jobs/{job['id']}/override", headers=OP,
                       json={"percent": 151}).status_code == 422

    stored = client.app.state.ctx.library.load(job["plan_id"])
    planned = stored.pulses
    tr = trace_targets(client)
    k = int(np.flatnonzero((tr == planned[1]).all(axis=1))[0]) - 1
    streamed = tr[k:]
    moving = np.flatnonzero((streamed != planned[-1]).any(axis=1))
    streamed = streamed[:int(moving[-1]) + 2]  # to the first row at the planned end
    assert len(streamed) != len(planned)  # another rate than planned
    gaps = path_gaps(streamed, planned)
    assert gaps.max() <= 1.0 + hermite_bow(planned), (gaps.max(), hermite_bow(planned))
    m = client.app.state.ctx.machine
    v = np.abs(np.diff(streamed, axis=0)).max(axis=0)
    a = np.abs(np.diff(streamed, 2, axis=0)).max(axis=0)
    assert (v <= m.limits.v_max * m.cycle_s * m.pulses_per_unit + 1).all()
    # a slow-down where the path already brakes at a_max may add MIN_BUDGET of it (a stop
    # always progresses); rounding adds 2 counts to a second difference
    assert (a <= m.limits.a_max * m.cycle_s ** 2 * m.pulses_per_unit * (1 + MIN_BUDGET) + 2).all()
    audit = client.app.state.ctx.storage.list_audit()
    assert sum(a["action"] == "job.override" and a["result"] == "ok" for a in audit) == 2


def test_override_zero_is_a_hold_and_a_percent_resumes(homed):
    client = homed
    job = running_job(client, 50)
    r = client.post(f"/api/v1/jobs/{job['id']}/override", headers=OP, json={"percent": 0})
    assert r.status_code == 202 and r.json()["state"] == "holding", r.text
    events_until(client, job["id"], is_state("held"))
    r = client.post(f"/api/v1/jobs/{job['id']}/override", headers=OP, json={"percent": 100})
    assert r.status_code == 202 and r.json()["state"] == "running", r.text
    events = events_until(client, job["id"], is_state("completed", "faulted"))
    assert events[-1]["data"]["state"] == "completed", events[-1]
