"""The planner's worker process: a dead worker is a 503 for that request, never a 500, nothing is
stored, and the next request plans again in a new worker; the lifespan ends the worker."""
from __future__ import annotations

import os
import signal
import time

from fastapi.testclient import TestClient
from polling import until

from app.main import create_app

from .support import OP, VW, service_settings, small_request


def _gone(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return True
    return False


def _wait_gone(pid: int, timeout_s: float = 10.0) -> None:
    until(lambda: _gone(pid), timeout_s, f"process {pid} gone")


def _plan_dirs(data_dir) -> list[str]:
    root = data_dir / "plans"
    return sorted(p.name for p in root.iterdir()) if root.exists() else []


def test_killed_planner_worker_is_503_then_the_next_plan_succeeds(tmp_path):
    data = tmp_path / "data"
    with TestClient(create_app(service_settings(), data)) as client:
        planner = client.app.state.ctx.planner
        first = client.post("/api/v1/plans", headers=OP, json=small_request())
        assert first.status_code == 201, first.text
        [pid] = planner.worker_pids()

        os.kill(pid, signal.SIGKILL)
        r = client.post("/api/v1/plans", headers=OP, json=small_request())
        assert r.status_code == 503, r.text
        body = r.json()
        assert body["error"] == "planner_unavailable", body
        assert f"pid {pid}" in body["detail"] and "SIGKILL" in body["detail"], body
        assert set(body) <= {"error", "detail", "field"}
        assert r.headers["retry-after"] == "1"
        # nothing half-done: no plan record, no plan directory
        listed = client.get("/api/v1/plans", headers=VW).json()["items"]
        assert [p["id"] for p in listed] == [first.json()["id"]]
        assert _plan_dirs(data) == [first.json()["id"]]
        _wait_gone(pid)  # the broken pool was shut down: the dead worker is reaped

        again = client.post("/api/v1/plans", headers=OP, json=small_request())
        assert again.status_code == 201, again.text
        assert again.json()["summary"] == first.json()["summary"]
        [new_pid] = planner.worker_pids()
        assert new_pid != pid
        listed = client.get("/api/v1/plans", headers=VW).json()["items"]
        assert len(listed) == 2
        assert _plan_dirs(data) == sorted([first.json()["id"], again.json()["id"]])
    _wait_gone(new_pid)  # the lifespan shut the planner's worker down
    assert planner.worker_pids() == []


def test_hung_planner_worker_is_killed_after_the_timeout_then_the_next_plan_succeeds(tmp_path):
    """A worker that stops answering (SIGSTOP here; a hang in practice) would hold every later
    request: after ``service.planner_timeout_s`` it is killed, the request is a 503 and the next
    one plans in a new worker."""
    data = tmp_path / "data"
    timeout_s = 5.0
    with TestClient(create_app(service_settings(planner_timeout_s=timeout_s), data)) as client:
        planner = client.app.state.ctx.planner
        first = client.post("/api/v1/plans", headers=OP, json=small_request())
        assert first.status_code == 201, first.text
        [pid] = planner.worker_pids()

        os.kill(pid, signal.SIGSTOP)
        t0 = time.monotonic()
        r = client.post("/api/v1/plans", headers=OP, json=small_request())
        waited = time.monotonic() - t0
        assert r.status_code == 503, r.text
        assert r.json()["error"] == "planner_unavailable"
        assert "planner_timeout_s" in r.json()["detail"]
        assert timeout_s <= waited < timeout_s + 10
        _wait_gone(pid)  # killed (SIGKILL reaches a stopped process) and reaped
        assert _plan_dirs(data) == [first.json()["id"]]

        again = client.post("/api/v1/plans", headers=OP, json=small_request())
        assert again.status_code == 201, again.text
        assert planner.worker_pids() != [pid]


def test_a_new_workers_start_up_is_not_counted_into_the_planner_timeout(tmp_path, monkeypatch):
    """A new worker starts (spawn, numpy/scipy) before it takes a request: a start-up longer
    than ``planner_timeout_s`` (made so here by a ``sitecustomize`` that sleeps in every new
    interpreter: the motion process's start is slowed too) still plans, since the time-out
    bounds the request's own work. The worker is spawned by the request (none before)."""
    site = tmp_path / "site"
    site.mkdir()
    (site / "sitecustomize.py").write_text(
        "import os, time\n"
        "if os.environ.get('SLOW_START_S'):\n"
        "    time.sleep(float(os.environ['SLOW_START_S']))\n")
    timeout_s = 2.0
    monkeypatch.setenv("PYTHONPATH", os.pathsep.join([str(site), os.environ.get("PYTHONPATH", "")]))
    monkeypatch.setenv("SLOW_START_S", str(2 * timeout_s))
    with TestClient(create_app(service_settings(planner_timeout_s=timeout_s),
                               tmp_path / "data")) as client:
        assert client.app.state.ctx.planner.worker_pids() == []
        t0 = time.monotonic()
        r = client.post("/api/v1/plans", headers=OP, json=small_request())
        assert r.status_code == 201, r.text
        assert time.monotonic() - t0 >= 2 * timeout_s  # the worker's start-up was waited for
