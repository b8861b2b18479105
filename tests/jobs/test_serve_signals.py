"""SIGTERM / SIGINT to the service: a graceful shutdown and exit code 0, never death by the
signal (uvicorn >= 0.29 re-raises the signal it handled after its shutdown) — with a running job
and an open event stream too: the job is stopped along the path by the lifespan as
``interrupted``, the stream ends, and the data directory's SQLite is closed consistently."""
from __future__ import annotations

import contextlib
import json
import os
import signal
import sqlite3
import subprocess
import sys
from pathlib import Path

import httpx
import pytest
from polling import quietly, until

from tests.api.support import (
    OP,
    OPERATOR,
    ROOT,
    VW,
    Service,
    free_port,
    parse_sse,
    service_settings,
    small_request,
)
from tests.planning.plan_fixtures import request_body

DB = "moldclean.sqlite3"


def _wait_healthy(proc: subprocess.Popen, url: str, log: Path, timeout_s: float = 60.0) -> None:
    def alive() -> None:
        assert proc.poll() is None, log.read_text()

    until(lambda: quietly(lambda: httpx.get(f"{url}/healthz", timeout=5.0).status_code == 200,
                          httpx.TransportError),
          timeout_s, "the service up", every_s=0.05, alive=alive)


@contextlib.contextmanager
def _serving(tmp_path: Path, **env_extra: str):
    """The real ``moldclean serve`` on a fresh data directory and a free port, up and healthy;
    yields (process, url, data directory, log file) and kills it on the way out if it still
    runs. ``env_extra``: environment beside the caller's (every MOLDCLEAN_* variable removed)."""
    data, port = tmp_path / "data", free_port()
    url = f"http://127.0.0.1:{port}"
    env = {k: v for k, v in os.environ.items() if not k.startswith("MOLDCLEAN_")}
    env.update(PYTHONPATH=str(ROOT), **env_extra)
    log = tmp_path / "serve.log"
    with open(log, "wb") as out:
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--data-dir",
                                 str(data), "--port", str(port)], cwd=ROOT, env=env,
                                stdout=out, stderr=subprocess.STDOUT)
        try:
            _wait_healthy(proc, url, log)
            yield proc, url, data, log
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(10)


def _consistent(data: Path) -> sqlite3.Connection:
    """The SQLite of a cleanly closed service: intact, no dangling references, WAL folded in."""
    wal = data / f"{DB}-wal"
    assert not wal.exists() or wal.stat().st_size == 0, "WAL not checkpointed: not closed"
    db = sqlite3.connect(data / DB)
    assert db.execute("PRAGMA integrity_check").fetchall() == [("ok",)]
    assert db.execute("PRAGMA foreign_key_check").fetchall() == []
    return db


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGINT], ids=["SIGTERM", "SIGINT"])
def test_moldclean_serve_exits_0_on_signal(tmp_path, sig):
    with _serving(tmp_path, MOLDCLEAN_OPERATOR_TOKEN=OPERATOR) as (proc, url, data, log):
        # something stored and the planner worker started: both must be closed cleanly
        r = httpx.post(f"{url}/api/v1/plans", headers=OP, json=request_body("round"),
                       timeout=60.0)
        assert r.status_code == 201, r.text
        plan_id = r.json()["id"]
        proc.send_signal(sig)
        code = proc.wait(30)
    text = log.read_text()
    assert code == 0, text
    assert "Application shutdown complete" in text, text
    assert "moldclean: error" not in text and "Traceback" not in text, text
    db = _consistent(data)
    try:
        assert db.execute("SELECT id FROM plans").fetchall() == [(plan_id,)]
    finally:
        db.close()
    assert (data / "plans" / plan_id).is_dir()


def test_sigterm_during_a_job_with_an_open_event_stream_interrupts_it_and_exits_0(tmp_path):
    settings_file = tmp_path / "settings.json"
    settings_file.write_text(json.dumps(service_settings().model_dump(mode="json")))
    data = tmp_path / "data"
    svc = Service(settings_file, data)
    stopped = False
    try:
        plan = svc.http.post("/api/v1/plans", headers=OP,
                             json=small_request(layers=6, waypoints=24))
        assert plan.status_code == 201, plan.text
        n_layers = plan.json()["summary"]["n_layers"]
        assert svc.http.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
        job = svc.http.post("/api/v1/jobs", headers=OP, json={"plan_id": plan.json()["id"]})
        assert job.status_code == 202, job.text
        job_id = job.json()["id"]
        seen = []
        with svc.http.stream("GET", f"/api/v1/jobs/{job_id}/events", headers=VW) as r:
            assert r.status_code == 200
            for ev in parse_sse(r.iter_lines()):  # ends when the server ends the stream
                seen.append(ev)
                if not stopped and ev.get("event") == "state" and \
                        ev["data"]["state"] == "running":
                    svc.proc.send_signal(signal.SIGTERM)  # the job streams for ~10 s
                    stopped = True
        assert stopped, seen
        assert not any(e.get("event") == "state" and e["data"]["state"] == "completed"
                       for e in seen)
        code = svc.wait(timeout_s=30)
    finally:
        if svc.proc.poll() is None:
            svc.stop(signal.SIGKILL)
    assert code == 0, svc.log.read_text()
    db = _consistent(data)
    try:
        state, reason, last = db.execute(
            "SELECT state, reason, last_completed_layer FROM jobs WHERE id = ?",
            (job_id,)).fetchone()
        assert state == "interrupted" and "service shut down" in reason, (state, reason)
        assert last < n_layers - 1  # stopped, not run to the end
        runs = db.execute("SELECT ended_at, result FROM job_runs WHERE job_id = ?",
                          (job_id,)).fetchall()
        assert len(runs) == 1 and runs[0][0] is not None and runs[0][1], runs
    finally:
        db.close()


def test_serve_resolves_the_tokens_once(tmp_path):
    """No token configured: ``serve`` generates the operator token before the server starts and
    the lifespan uses that same store, so the start says so once and never reads it back."""
    with _serving(tmp_path) as (proc, url, data, log):
        token = (data / "operator.token").read_text().strip()
        assert httpx.get(f"{url}/api/v1/machine", timeout=10.0,
                         headers={"Authorization": f"Bearer {token}"}).status_code == 200
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(30) == 0, log.read_text()
    text = log.read_text()
    assert text.count("generated one and stored it") == 1, text
    assert text.count("operator token is in") == 1, text
    assert "operator token: using" not in text, text
