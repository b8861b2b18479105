"""The response models describe the answers, they do not reshape them: each validated route
answers exactly what its producer (runner, hardware, storage, library) built — the same keys,
and the same JSON types (an integer stays an integer)."""
from __future__ import annotations

import json

from app.reasons import said

from .support import OP, VW, events_until, is_state, small_request


def _plain(obj):
    """What the producer's dict is as JSON (no model in between)."""
    return json.loads(json.dumps(obj))


#: live values that move between two reads (compared by JSON type only)
LIVE = ("heartbeat_age_ms", "tpdo_age_cycles")


def _same(a, b, where="$") -> list[str]:
    """Differences in keys, values or JSON types (int vs float, list vs object)."""
    if a is None or b is None:
        return [] if a is b else [f"{where}: {a!r} != {b!r}"]
    if type(a) is not type(b):
        return [f"{where}: {type(a).__name__} {a!r} != {type(b).__name__} {b!r}"]
    if isinstance(a, dict):
        out = [f"{where}: keys {sorted(set(a) ^ set(b))}"] if set(a) != set(b) else []
        for k in set(a) & set(b):
            out += _same(a[k], b[k], f"{where}.{k}")
        return out
    if isinstance(a, list):
        if len(a) != len(b):
            return [f"{where}: {len(a)} != {len(b)} items"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in _same(x, y, f"{where}[{i}]")]
    return [] if a == b or where.endswith(LIVE) else [f"{where}: {a!r} != {b!r}"]


def test_answers_are_what_the_producers_built(homed):
    client = homed
    ctx = client.app.state.ctx
    r = client.post("/api/v1/plans", headers=OP, json=small_request())
    assert r.status_code == 201, r.text
    plan_id = r.json()["id"]
    job = client.post("/api/v1/jobs", headers=OP, json={"plan_id": plan_id})
    assert job.status_code == 202, job.text
    job_id = job.json()["id"]
    events_until(client, job_id, is_state("completed", "faulted", "aborted"))
    refused = client.post(f"/api/v1/jobs/{job_id}/hold", headers=OP)
    assert refused.status_code == 409  # an audit entry with a refusal
    ctx.storage.add_fault("job_fault", "a recorded fault", job_id, None)

    record = ctx.library.record(plan_id)
    record.pop("files_dir", None)
    record["matches_machine"] = True
    ready, reason = ctx.hardware.readiness()
    expected = {
        f"/api/v1/jobs/{job_id}": ctx.runner.status(job_id),
        "/api/v1/jobs": {"items": ctx.storage.list_jobs(50, 0)},
        f"/api/v1/plans/{plan_id}": record,
        "/api/v1/drives": {"ready": ready, **said(reason), "drives": ctx.hardware.drives()},
        "/api/v1/faults": {"items": ctx.storage.list_faults(100),
                           "counts": ctx.storage.alarm_counts()},
        "/api/v1/audit": {"items": ctx.storage.list_audit(100)},
    }
    for path, raw in expected.items():
        got = client.get(path, headers=VW)
        assert got.status_code == 200, (path, got.text)
        assert _same(got.json(), _plain(raw), path) == []

    brief = client.get("/api/v1/plans", headers=VW).json()["items"][0]
    s = record["summary"]
    assert _same(brief["summary"], _plain({k: s[k] for k in (
        "n_layers", "n_cycles", "duration_s", "cycle_s", "interpolation")})) == []
    health = client.get("/healthz").json()
    assert set(health) == {"status", "drives_ready", "reason", "reason_code", "reason_args",
                           "storage", "active_job",
                           "alarms_unacknowledged", "uptime_s"}
    trouble, waiting, dropped = ctx.storage.trouble()
    assert health["storage"] == {"writable": trouble is None, "waiting": waiting,
                                 "dropped": dropped, "reason": "writable",
                                 "reason_code": "storage.ok", "reason_args": {}}
    assert health["active_job"] is None and isinstance(health["uptime_s"], float)
    machine = client.get("/api/v1/machine", headers=VW).json()
    assert set(machine["service"]) == set(ctx.settings.service.model_dump()) | {"host", "port",
                                                                                "data_dir"}
    quick = client.post("/api/v1/quick-stop", headers=OP).json()
    assert quick == {"stopped_job": None, "detail": "no job active: drives stopped and disabled"}


def test_an_active_job_keeps_its_live_keys_and_an_idle_one_has_none_of_them(homed):
    client = homed
    plan_id = client.post("/api/v1/plans", headers=OP, json=small_request()).json()["id"]
    job = client.post("/api/v1/jobs", headers=OP, json={"plan_id": plan_id}).json()
    assert {"layer", "stream", "drives"} <= set(job)  # started: live
    events_until(client, job["id"], is_state("completed", "faulted", "aborted"))
    done = client.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
    assert not {"layer", "stream", "drives"} & set(done)
    assert done["eta_s"] is None
