"""A data directory that cannot take writes (a full disk) never ends the supervision of a job:
the records of what happened wait in memory and are written once there is room, the job stops
along the path, every motion command still answers, and what would add something new (a plan,
a job) is refused with 507 naming the directory."""
from __future__ import annotations

import json
import signal
import uuid

import pytest
from disks import fill_disk, small_disk_at
from polling import until

from app.storage.database import Storage, StorageFull
from tests.api.support import OP, VIEWER, VW, Service, is_state, service_settings, small_request


def _fill(db: Storage) -> None:
    """No new page for the database from now (what a full disk does to SQLite)."""
    pages = db._db.execute("PRAGMA page_count").fetchone()[0]
    db._db.execute(f"PRAGMA max_page_count = {pages}")


def _unfill(db: Storage) -> None:
    db._db.execute("PRAGMA max_page_count = 1073741823")


def test_records_wait_in_order_and_anything_new_is_refused(tmp_path):
    db = Storage(tmp_path / "moldclean.db")
    db.add_plan("p-1", {}, "h", {}, str(tmp_path))
    db.add_job("j-1", "p-1", "op", "running", 0)
    _fill(db)
    big = "x" * 20_000  # a row larger than a page: it needs a new one
    db.audit("op", "operator", "hold", "j-1", {"note": big}, "ok")
    db.set_job_state("j-1", "faulted", "stopped along the path", stats={"cause": "storage"})
    db.add_fault("job_fault", "the disk is full", "j-1", {"note": big}, active=False)
    trouble, waiting, dropped = db.trouble()
    assert trouble is not None and trouble.cause == "full" and waiting == 3 and dropped == 0
    # read back as it happened, although not on disk yet
    job = db.get_job("j-1")
    assert job["state"] == "faulted" and job["stats"] == {"cause": "storage"}
    with pytest.raises(StorageFull, match=str(tmp_path)):
        db.add_job("j-2", "p-1", "op", "queued", 0)
    with pytest.raises(StorageFull):
        db.require_writable()
    _unfill(db)
    assert db.trouble() == (None, 0, 0)  # the health check wrote them, in order
    assert [h["state"] for h in db.job_history("j-1")] == ["running", "faulted"]
    assert [a["action"] for a in db.list_audit()] == ["hold"]
    assert len(db.list_faults()) == 1
    db.add_job("j-2", "p-1", "op", "queued", 0)
    db.close()
    again = Storage(tmp_path / "moldclean.db")  # and they are on disk
    assert again.get_job("j-1")["state"] == "faulted" and again.get_job("j-2") is not None
    again.close()


@pytest.fixture
def small_disk(tmp_path):
    """A 24 MiB file system of its own (tmpfs; needs the right to mount, as CI has)."""
    with small_disk_at(tmp_path / "disk") as mnt:
        yield mnt


def test_a_full_disk_during_a_job_stops_it_along_the_path_and_every_command_answers(small_disk,
                                                                                     tmp_path):
    settings = service_settings(min_free_mb=0)
    settings_file = tmp_path / "settings.json"
    settings_file.write_text(json.dumps(settings.model_dump(mode="json")))
    svc = Service(settings_file, small_disk)  # its log is beside the disk, not on it
    try:
        assert svc.http.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
        plan = svc.http.post("/api/v1/plans", headers=OP, json=small_request(layers=8)).json()
        job = svc.http.post("/api/v1/jobs", headers=OP, json={"plan_id": plan["id"]}).json()
        svc.events(job["id"], lambda e: e.get("event") == "layer_done")  # a checkpoint on disk
        fill_disk(small_disk / f"filler-{uuid.uuid4().hex[:6]}")
        # the next checkpoint cannot be written: the job stops along the path and ends faulted
        svc.events(job["id"], is_state("faulted", "completed"))
        got = svc.http.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
        assert got["state"] == "faulted", got
        assert got["reason_code"] == "fault.storage" and str(small_disk) in got["reason"], got
        health = svc.http.get("/healthz").json()
        assert health["status"] == "degraded" and health["active_job"] is None
        assert health["storage"]["writable"] is False and health["storage"]["waiting"] > 0
        assert health["storage"]["reason_code"] == "storage.unwritable"
        # nothing new
        refused = svc.http.post("/api/v1/jobs", headers=OP, json={"plan_id": plan["id"]})
        assert refused.status_code == 507, refused.text
        assert refused.json()["error"] == "insufficient_storage"
        assert str(small_disk) in refused.json()["detail"]
        assert svc.http.post("/api/v1/plans", headers=OP,
                             json=small_request()).status_code == 507
        # every motion command answers, its audit row waits
        assert svc.http.post("/api/v1/quick-stop", headers=OP).status_code == 202
        assert svc.http.post("/api/v1/drives/reset", headers=OP).status_code == 200
        assert svc.http.post(f"/api/v1/jobs/{job['id']}/hold",
                             headers=OP).status_code == 409  # not running: refused, not 500
        # room again: the waiting records are written and everything works
        for f in small_disk.glob("filler-*"):
            f.unlink()
        until(lambda: svc.http.get("/healthz").json()["storage"]["writable"], 10,
              "the storage writable again")
        assert svc.http.get("/healthz").json()["storage"]["waiting"] == 0
        audit = svc.http.get("/api/v1/audit?limit=10", headers=VW).json()["items"]
        assert [a["action"] for a in audit[:3]] == ["job.hold", "drives.reset", "quick_stop"], audit
        got = svc.http.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
        assert got["history"][-1]["state"] == "faulted" and got["state"] == "faulted"
    finally:
        if svc.proc.poll() is None:
            assert svc.stop(signal.SIGTERM) == 0, svc.log.read_text()[-3000:]
    assert "Traceback" not in svc.log.read_text()


def test_planning_is_refused_before_it_starts_below_the_free_space_floor(start_service):
    svc = start_service(min_free_mb=1_000_000)  # more than this machine has
    r = svc.http.post("/api/v1/plans", headers=OP, json=small_request())
    assert r.status_code == 507, r.text
    assert r.json()["error"] == "insufficient_storage" and "min_free_mb" in r.json()["detail"]
    assert svc.http.get("/api/v1/plans", headers=VW).json()["items"] == []


def test_the_plans_stay_within_their_disk_budget_oldest_first(start_service):
    svc = start_service(max_plans_mb=1)
    ids = []
    for _ in range(6):  # ≈ 220 KiB each
        r = svc.http.post("/api/v1/plans", headers=OP, json=small_request(layers=8))
        assert r.status_code == 201, r.text
        ids.append(r.json()["id"])
    kept = [p["id"] for p in svc.http.get("/api/v1/plans", headers=VW).json()["items"]]
    assert ids[-1] in kept and ids[0] not in kept, (ids, kept)
    assert sorted(kept) == sorted(p.name for p in (svc.data / "plans").iterdir())
    on_disk = sum(f.stat().st_size for f in (svc.data / "plans").rglob("*") if f.is_file())
    assert on_disk <= 2**20


def test_sessions_survive_a_save_on_a_nearly_full_disk(small_disk, tmp_path):
    settings_file = tmp_path / "settings.json"
    settings_file.write_text(json.dumps(service_settings(min_free_mb=0).model_dump(mode="json")))
    svc = Service(settings_file, small_disk)
    try:
        cookies = []
        for _ in range(100):  # a sessions file of some 25 KiB
            r = svc.http.post("/api/v1/session", json={"token": VIEWER})
            assert r.status_code == 200, r.text
            cookies.append(r.cookies["moldclean_session"])
            svc.http.cookies.clear()
        filler = small_disk / "filler"
        fill_disk(filler)
        with open(filler, "r+b") as fh:  # 8 KiB free: less than the file needs
            fh.truncate(filler.stat().st_size - 8192)
        r = svc.http.post("/api/v1/session", json={"token": VIEWER})
        assert r.status_code == 200, r.text  # this session lives in memory until a restart
        svc.http.cookies.clear()
        filler.unlink()
    finally:
        assert svc.stop(signal.SIGTERM) == 0, svc.log.read_text()[-3000:]
    again = Service(settings_file, small_disk)
    try:
        for sid in (cookies[0], cookies[-1]):
            r = again.http.get("/api/v1/session", cookies={"moldclean_session": sid})
            assert r.status_code == 200, r.text
        assert not list(small_disk.glob("*.tmp"))
    finally:
        assert again.stop(signal.SIGTERM) == 0
    assert "sessions not saved" in svc.log.read_text()


def test_a_plan_cut_short_by_a_kill_is_removed_at_start(start_service, tmp_path):
    svc = start_service()
    assert svc.stop(signal.SIGTERM) == 0
    left = svc.data / "plans" / ".p-0123456789ab.tmp-k9x2"
    left.mkdir(parents=True)
    (left / "trajectory.npz").write_bytes(b"\0" * 100_000)
    again = start_service()  # the same data directory
    try:
        assert not left.exists()
        assert ".p-0123456789ab.tmp-k9x2" in again.log.read_text()
    finally:
        assert again.stop(signal.SIGTERM) == 0
