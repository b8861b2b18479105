"""Shared helpers of the service tests: fast test settings, a small plan, SSE reading.

Every service gets its own data directory and its own python-can ``virtual`` channel, so tests
never see each other's frames. Waiting is always on events (SSE, thread joins), never on sleeps.
"""
from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import uuid
from collections.abc import Iterator
from pathlib import Path

import httpx
from polling import quietly, until

from app.config.settings import load_settings, parse_settings

ROOT = Path(__file__).resolve().parents[2]
CHILD = ROOT / "tests" / "jobs" / "serve_child.py"

OPERATOR = "test-operator-token-0123456789"
VIEWER = "test-viewer-token-9876543210"
OP = {"Authorization": f"Bearer {OPERATOR}"}
VW = {"Authorization": f"Bearer {VIEWER}"}

# a round mold right below the park position: short approach, few waypoints, the embedded
# default's 4 ms cycle and its tolerance of missed cycles (configs/simulator.toml). Until that
# tolerance existed the suite ran at 10 ms: with the real-bus rules, 4 ms failed 3 of 7 runs on
# the shared 2-vCPU host (VM stalls of 12-190 ms, docs/benchmarks.md).
CYCLE_MS = float(os.environ.get("MOLDCLEAN_TEST_SERVICE_CYCLE_MS", "4"))
SCHED_FIFO = os.environ.get("MOLDCLEAN_TEST_SCHED_FIFO", "1") != "0"
PARK = [0.0, 0.0, 0.0, 0.0]       # joint; brush tip at machine (300, 200, 400)
CENTER = [420.0, 320.0]


def service_settings(cycle_ms: float = CYCLE_MS, **service):
    """The embedded default, on a fresh virtual channel, with a fast machine (``CYCLE_MS``)."""
    data = load_settings(None).model_dump(mode="python")
    data["bus"]["channel"] = f"moldclean-test-{uuid.uuid4().hex[:10]}"
    data["machine"]["cycle_ms"] = cycle_ms
    data["machine"]["park"] = list(PARK)
    data["machine"]["clearance_mm"] = 20.0
    for name in ("x", "y", "z"):
        ax = data["axes"][name]
        ax.update(v_max=400.0, a_max=4000.0, j_max=None, max_pulse_rate_hz=1_000_000)
    data["axes"]["c"].update(v_max=720.0, a_max=7200.0, j_max=None)
    data["service"].update(operator_token=OPERATOR, viewer_token=VIEWER, **service)
    # The motion process's cycle thread (and simulator thread) in SCHED_FIFO where permitted:
    # the suite shares 2 vCPUs with other suites, and a 12 ms stall of a CFS process already
    # trips the production rules at 4 ms (3 misses, SYNC loss after 3 periods). Without the
    # permission it is the normal policy, as in production by default.
    data["bus"]["sched_fifo"] = SCHED_FIFO
    # the embedded default's tolerance of missed cycles, as many as the heartbeat timeout allows
    hb = data["bus"]["heartbeat_timeout_ms"]
    for key in ("max_consecutive_misses", "tpdo_timeout_cycles"):
        data["bus"][key] = min(data["bus"][key], int(hb // cycle_ms) - 2)
    return parse_settings(data)


def small_request(layers: int = 2, waypoints: int = 12) -> dict:
    depths = [40.0 + 50.0 * i for i in range(layers)]
    return {"mold": {"shape": "round", "r0_mm": 90, "height_mm": 40 + 50 * layers,
                     "taper_mm": 0, "center_mm": CENTER, "rim_z_mm": 420},
            "cleaning": {"brush_diameter_mm": 60, "press_mm": 0, "layer_pitch_mm": None,
                         "depths_mm": depths, "interpolation": "improved_bspline",
                         "waypoints_per_layer": waypoints, "tolerance_mm": None,
                         "feed_mm_s": 400, "direction": "alternate"}}


def parse_sse(lines: Iterator[str]) -> Iterator[dict]:
    """Yield ``{"id", "event", "data"}`` per server-sent event from response text lines."""
    ev: dict = {}
    for line in lines:
        if line == "":
            if "event" in ev or "data" in ev:
                ev["data"] = json.loads(ev.get("data", "null"))
                yield ev
            ev = {}
        elif line.startswith(":"):
            continue
        else:
            key, _, value = line.partition(":")
            value = value[1:] if value.startswith(" ") else value
            if key == "data":
                ev["data"] = ev.get("data", "") + value
            elif key in ("id", "event", "retry"):
                ev[key] = value


def events_until(client, job_id: str, stop, headers=VW, last_id: str | None = None) -> list[dict]:
    """Read the job's event stream until ``stop(event)`` is true or the stream ends."""
    h = dict(headers)
    if last_id is not None:
        h["Last-Event-ID"] = last_id
    out = []
    with client.stream("GET", f"/api/v1/jobs/{job_id}/events", headers=h) as r:
        assert r.status_code == 200, r.read()
        for ev in parse_sse(r.iter_lines()):
            out.append(ev)
            if stop(ev):
                break
    return out


def is_state(*states):
    return lambda ev: ev.get("event") == "state" and ev["data"]["state"] in states


def children(pid: int) -> list[int]:
    """Pids of the live child processes of ``pid`` (from /proc; zombies excluded)."""
    out = []
    for stat in Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid and fields[0] != "Z":
            out.append(int(stat.parent.name))
    return out


def alive(pid: int) -> bool:
    """Whether ``pid`` exists and is not a zombie."""
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0] != "Z"
    except OSError:
        return False


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Service:
    def __init__(self, settings_file: Path, data: Path):
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        env = dict(os.environ, PYTHONPATH=str(ROOT))
        self.log = Path(data).parent / f"service-{self.port}.log"  # a file: a pipe would fill
        self._log = open(self.log, "wb")
        self.proc = subprocess.Popen([sys.executable, str(CHILD), str(settings_file), str(data),
                                      str(self.port)], cwd=ROOT, env=env,
                                     stdout=self._log, stderr=subprocess.STDOUT)
        self.http = httpx.Client(base_url=self.url, timeout=30.0)
        try:
            self._wait_up(30.0)
        except BaseException:  # a service that did not come up must not be left running
            if self.proc.poll() is None:
                self.stop(signal.SIGKILL)
            raise

    def _wait_up(self, timeout_s: float) -> None:
        def alive() -> None:
            assert self.proc.poll() is None, self.log.read_text()

        # the listening socket refuses connections until then
        until(lambda: quietly(lambda: self.http.get("/healthz").status_code == 200,
                              httpx.TransportError),
              timeout_s, "the service up", every_s=0.05, alive=alive)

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
        self._log.close()

    def stop(self, sig: int = signal.SIGTERM, timeout_s: float = 20.0) -> int:
        """Send ``sig`` and return the exit code (a graceful shutdown gives 0)."""
        self.proc.send_signal(sig)
        return self.wait(timeout_s)

    def wait(self, timeout_s: float = 20.0) -> int:
        """Wait for the service to exit; its exit code (killed if it does not in time)."""
        self.http.close()
        try:
            return self.proc.wait(timeout_s)
        except subprocess.TimeoutExpired:  # a failed test must not leave the service running
            self.proc.kill()
            self.proc.wait(10)
            raise
        finally:
            self._log.close()
