"""``POST /drives/{axis}/home`` on the embedded default: one axis is referenced and the others
keep what they had; the command is audited; an unknown axis, a viewer and a running job are
refused with their reasons."""
from __future__ import annotations

from .support import OP, VW
from .test_job_lifecycle import plan, start


def _referenced(client) -> dict[str, bool]:
    drives = client.get("/api/v1/drives", headers=VW).json()["drives"]
    return {d["axis"]: d["referenced"] for d in drives}


def test_one_axis_is_homed_and_the_others_keep_their_reference(client):
    assert _referenced(client) == {"x": False, "y": False, "z": False, "c": False}
    r = client.post("/api/v1/drives/z/home", headers=OP)
    assert r.status_code == 200, r.text
    assert {d["axis"]: d["referenced"] for d in r.json()["drives"]} == \
        {"x": False, "y": False, "z": True, "c": False}
    assert client.post("/api/v1/drives/x/home", headers=OP, json={"force": False}).status_code == 200
    assert _referenced(client) == {"x": True, "y": False, "z": True, "c": False}
    audit = client.get("/api/v1/audit", headers=VW).json()["items"]
    homes = [(a["action"], a["target"], a["result"]) for a in audit if a["action"] == "drives.home"]
    assert ("drives.home", "z", "ok") in homes and ("drives.home", "x", "ok") in homes


def test_an_unknown_axis_and_a_viewer_are_refused(client):
    r = client.post("/api/v1/drives/w/home", headers=OP)
    assert r.status_code == 422 and r.json()["field"] == "axis", r.text
    assert "expected one of ['x', 'y', 'z', 'c']" in r.json()["detail"]
    assert client.post("/api/v1/drives/z/home", headers=VW).status_code == 403
    assert _referenced(client)["z"] is False


def test_an_axis_is_not_homed_while_a_job_runs(homed):
    job = start(homed, plan(homed)["id"])
    r = homed.post("/api/v1/drives/c/home", headers=OP)
    assert r.status_code == 409, r.text
    assert job["id"] in r.json()["detail"] or "job" in r.json()["detail"]
    homed.post(f"/api/v1/jobs/{job['id']}/abort", headers=OP)
