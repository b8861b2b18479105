"""Alarms as ISA-18.2 has them: a drive fault is active until the drives are reset, a job the
service stopped is cleared when recorded; an operator acknowledges (audited, over REST); the
count of unacknowledged alarms is in /healthz; the log comes in pages and filters by state."""
from __future__ import annotations

import sqlite3

from app.api.responses import AlarmState
from app.storage.database import Storage
from app.storage.schema import ALARM_STATES

from .support import OP, VW, events_until, is_state
from .test_faults_and_events import running_past
from .test_job_lifecycle import plan, start


def _states(client) -> list[str]:
    return [f["state"] for f in client.get("/api/v1/faults", headers=VW).json()["items"]]


def test_one_vocabulary_of_alarm_states():
    assert set(ALARM_STATES.values()) == set(AlarmState.__args__)


def test_a_drive_fault_is_active_until_reset_and_normal_once_acknowledged(homed):
    client = homed
    job = start(client, plan(client)["id"])
    events_until(client, job["id"], running_past(30))
    client.app.state.ctx.hardware.sim.raise_emcy(2, 0x2310)
    events_until(client, job["id"], is_state("faulted", "completed"))
    assert _states(client) == ["active_unacknowledged"]
    assert client.get("/healthz").json()["alarms_unacknowledged"] == 1
    # acknowledged while the condition is still there: active-acknowledged, gone from the count
    r = client.post("/api/v1/faults/acknowledge", headers=OP, json={"ids": None})
    assert r.status_code == 200, r.text
    assert r.json()["counts"] == {"unacknowledged": 0, "active": 1, "total": 1}
    assert _states(client) == ["active_acknowledged"]
    assert client.post("/api/v1/drives/reset", headers=OP).status_code == 200
    entry = client.get("/api/v1/faults", headers=VW).json()["items"][0]
    assert entry["state"] == "normal" and entry["acked_by"] == "operator"
    assert entry["cleared_at"] >= entry["acked_at"] >= entry["at"]


def test_acknowledge_by_id_audited_viewer_refused_paged_and_filtered(client):
    st = client.app.state.ctx.storage
    for i in range(5):
        st.add_fault("job_fault", f"stopped {i}", None, None, active=False)
    st.add_fault("drive_fault", "node 1: EMCY 0x8130", None, None)
    assert _states(client) == ["active_unacknowledged"] + ["cleared_unacknowledged"] * 5
    assert client.get("/healthz").json()["alarms_unacknowledged"] == 6

    r = client.post("/api/v1/faults/acknowledge", headers=VW, json={"ids": [1]})
    assert r.status_code == 403
    r = client.post("/api/v1/faults/acknowledge", headers=OP, json={"ids": [1, 2, 99]})
    assert r.status_code == 200 and r.json()["acknowledged"] == [1, 2]
    again = client.post("/api/v1/faults/acknowledge", headers=OP, json={"ids": [1]})
    assert again.json()["acknowledged"] == []  # already acknowledged: left as it was
    audit = client.get("/api/v1/audit", headers=VW).json()["items"]
    assert [(a["action"], a["target"], a["result"]) for a in audit[:2]] == [
        ("acknowledge_alarms", "1", "ok"), ("acknowledge_alarms", "1,2,99", "ok")]

    page = client.get("/api/v1/faults?limit=2&offset=4", headers=VW).json()
    assert [f["id"] for f in page["items"]] == [2, 1]
    assert page["counts"] == {"unacknowledged": 4, "active": 1, "total": 6}
    normal = client.get("/api/v1/faults?state=normal", headers=VW).json()["items"]
    assert [f["id"] for f in normal] == [2, 1]
    open_ = client.get("/api/v1/faults?state=active_unacknowledged&state=cleared_unacknowledged",
                       headers=VW).json()["items"]
    assert [f["id"] for f in open_] == [6, 5, 4, 3]
    assert client.get("/api/v1/faults?state=gone", headers=VW).status_code == 422
    assert client.post("/api/v1/faults/acknowledge", headers=OP,
                       json={"ids": ["x"]}).status_code == 422


def test_a_database_from_before_alarm_states_opens_with_its_faults_unacknowledged(tmp_path):
    db = tmp_path / "moldclean.db"
    con = sqlite3.connect(db)
    con.executescript("CREATE TABLE faults (id INTEGER PRIMARY KEY AUTOINCREMENT, at REAL NOT NULL,"
                      " job_id TEXT, code TEXT NOT NULL, message TEXT NOT NULL,"
                      " detail_json TEXT NOT NULL DEFAULT '{}');"
                      "INSERT INTO faults (at, code, message) VALUES (1.0, 'drive_fault', 'old');")
    con.close()
    st = Storage(db)
    try:
        assert [f["state"] for f in st.list_faults()] == ["active_unacknowledged"]
        assert st.clear_faults(["drive_fault"]) == 1 and st.acknowledge_faults("op") == [1]
        assert st.list_faults()[0]["state"] == "normal"
    finally:
        st.close()
