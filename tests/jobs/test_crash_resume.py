"""kill -9 of the service mid-job, restart → interrupted → resume runs exactly the remaining layers.

The embedded simulated drives live inside the service process, so they die with it: the
restarted service starts fresh simulated drives (not referenced, at the park position). What
stays meaningful and is tested: the job record survives with its last committed layer, is marked
interrupted, and a resume homes nothing by itself (409 until the operator homes), then makes a
limit-checked re-entry move from the drives' actual position and runs only the unfinished
layers. On real drives the drives' own heartbeat consumers quick-stop them when the host dies
(drive layer HIL tests).
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import httpx

from tests.api.support import OP, VW, is_state, parse_sse, service_settings, small_request

ROOT = Path(__file__).resolve().parents[2]
CHILD = Path(__file__).with_name("serve_child.py")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Service:
    def __init__(self, settings_file: Path, data: Path):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.proc = subprocess.Popen([sys.executable, str(CHILD), str(settings_file), str(data),
                                      str(self.port)], cwd=ROOT, env=env,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self.http = httpx.Client(base_url=self.url, timeout=30.0)
        deadline = time.monotonic() + 30
        while True:  # wait for the listening socket (connection refused until then)
            try:
                if self.http.get("/healthz").status_code == 200:
                    break
            except httpx.TransportError:
                pass
            assert self.proc.poll() is None, self.proc.stdout.read().decode()
            assert time.monotonic() < deadline, "service did not come up"
            time.sleep(0.05)

    def events(self, job_id: str, stop, last_id: str | None = None) -> list[dict]:
        h = dict(VW, **({"Last-Event-ID": last_id} if last_id else {}))
        out = []
        with self.http.stream("GET", f"/api/v1/jobs/{job_id}/events", headers=h) as r:
            for ev in parse_sse(r.iter_lines()):
                out.append(ev)
                if stop(ev):
                    break
        return out

    def kill9(self) -> None:
        self.http.close()
        self.proc.send_signal(signal.SIGKILL)
        assert self.proc.wait(10) == -signal.SIGKILL

    def stop(self) -> int:
        self.http.close()
        self.proc.send_signal(signal.SIGTERM)
        return self.proc.wait(20)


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
    finally:
        a.kill9()  # mid-job: layer 0 committed, layer 1 under way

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
        plan = b.http.get(f"/api/v1/plans/{p['id']}", headers=VW).json()
        first = plan["summary"]["layers"][done + 1]["first_cycle"]
        assert runs[1]["plan_first_cycle"] == first and runs[1]["result"] == "completed"
        assert rec["last_cycle_acked"] == plan["summary"]["n_cycles"] - 1
        history = [h["state"] for h in rec["history"]]
        assert history[-4:] == ["starting", "running", "completing", "completed"]
        assert "interrupted" in history
    finally:
        assert b.stop() in (0, -signal.SIGTERM)  # uvicorn re-raises the signal it handled
