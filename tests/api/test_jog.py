"""``/jog`` on the embedded default: a step lands exactly, hold-to-run moves while renewed and
stops on a lapsed lease or ``stop``, the soft limit stops it, and the refusals name their
reason (unreferenced, a job running, a viewer, a bad step)."""
from __future__ import annotations

import time

from .support import OP, VW
from .test_job_lifecycle import plan, start


def _position(client, axis: str) -> float:
    axes = client.get("/api/v1/jog", headers=VW).json()["axes"]
    return next(a for a in axes if a["axis"] == axis)["position"]


def _wait_jog_ended(client, timeout_s: float = 30.0) -> None:
    deadline = time.monotonic() + timeout_s
    while client.get("/api/v1/jog", headers=VW).json()["jog"] is not None:
        assert time.monotonic() < deadline, "the jog did not end"
        time.sleep(0.02)


def _settled(client, axis: str, timeout_s: float = 10.0) -> float:
    """The axis's position once two reads in a row agree (the drive has caught up)."""
    deadline = time.monotonic() + timeout_s
    last = None
    while True:
        p = _position(client, axis)
        if p == last:
            return p
        assert time.monotonic() < deadline
        last = p
        time.sleep(0.05)


def test_a_step_lands_exactly_and_is_audited(homed):
    x0 = _settled(homed, "x")
    r = homed.post("/api/v1/jog", headers=OP, json={"axis": "x", "distance": 10.0})
    assert r.status_code == 202, r.text
    body = r.json()
    assert body["mode"] == "step" and body["lease_ms"] is None  # a step needs no renewal
    _wait_jog_ended(homed)
    assert abs(_settled(homed, "x") - (x0 + 10.0)) <= 0.002
    r = homed.post("/api/v1/jog", headers=OP, json={"axis": "x", "distance": -1.0})
    _wait_jog_ended(homed)
    assert abs(_settled(homed, "x") - (x0 + 9.0)) <= 0.002
    audit = homed.get("/api/v1/audit", headers=VW).json()["items"]
    assert [a["target"] for a in audit if a["action"] == "jog.start"][:2] == ["x", "x"]


def test_hold_to_run_moves_while_renewed_and_stops_when_the_lease_lapses(homed):
    y0 = _settled(homed, "y")
    r = homed.post("/api/v1/jog", headers=OP, json={"axis": "y", "direction": 1})
    assert r.status_code == 202, r.text
    jog = r.json()
    for _ in range(10):  # renewed well within the lease: keeps moving
        assert homed.post(f"/api/v1/jog/{jog['id']}/renew", headers=OP).status_code == 200
        time.sleep(0.05)
    moving = _position(homed, "y")
    assert moving > y0
    _wait_jog_ended(homed)  # no more renewals: the lease lapses and the axis stops
    stopped = _settled(homed, "y")
    assert stopped > moving
    r = homed.post(f"/api/v1/jog/{jog['id']}/renew", headers=OP)
    assert r.status_code == 409 and "ended" in r.json()["detail"]


def test_stop_ends_a_hold_to_run_jog(homed):
    r = homed.post("/api/v1/jog", headers=OP, json={"axis": "z", "direction": 1})
    jog = r.json()
    homed.post(f"/api/v1/jog/{jog['id']}/renew", headers=OP)
    r = homed.post("/api/v1/jog/stop", headers=OP)
    assert r.status_code == 200, r.text
    assert r.json()["jog"]["state"] == "halted"
    assert homed.get("/api/v1/jog", headers=VW).json()["jog"] is None


def test_a_step_stops_at_the_soft_limit_and_the_limit_refuses_more(homed):
    # the embedded default parks at 0 on c's range [-180, 180]: step -10 deg until the limit
    c = _settled(homed, "c")
    steps = 0
    while True:
        r = homed.post("/api/v1/jog", headers=OP, json={"axis": "c", "distance": -10.0})
        if r.status_code == 409:
            assert "soft limit min -180 deg" in r.json()["detail"], r.text
            break
        assert r.status_code == 202, r.text
        _wait_jog_ended(homed)
        steps += 1
        assert steps < 40
    assert abs(_settled(homed, "c") - (-180.0)) <= 0.01
    assert c > -180.0


def test_refusals_name_their_reason(client):
    r = client.post("/api/v1/jog", headers=OP, json={"axis": "x", "direction": 1})
    assert r.status_code == 409 and "not referenced" in r.json()["detail"], r.text
    r = client.post("/api/v1/jog", headers=OP, json={"axis": "x", "distance": 0.5})
    assert r.status_code == 422 and r.json()["field"] == "distance", r.text
    r = client.post("/api/v1/jog", headers=OP, json={"axis": "w", "direction": 1})
    assert r.status_code == 422 and r.json()["field"] == "axis", r.text
    r = client.post("/api/v1/jog", headers=OP, json={"axis": "x"})
    assert r.status_code == 422, r.text
    assert client.post("/api/v1/jog", headers=VW, json={"axis": "x", "direction": 1}).status_code == 403


def test_no_jog_while_a_job_runs(homed):
    job = start(homed, plan(homed)["id"])
    r = homed.post("/api/v1/jog", headers=OP, json={"axis": "x", "distance": 1.0})
    assert r.status_code == 409 and job["id"] in r.json()["detail"], r.text
    homed.post(f"/api/v1/jobs/{job['id']}/abort", headers=OP)
