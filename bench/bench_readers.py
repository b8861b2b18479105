"""Greedy readers during a job: how long /healthz, a job command and the event stream wait.

Starts the real service on the embedded default (its own data directory, simulated drives),
plans a large plum (1800 mm, 30 layers) to read and the README plum to run, and runs that job
twice: once quiet, once while ``--readers`` viewers (each its own process) read the large plan
back to back (the full trajectory as JSON and as CSV, the path at every cycle, the waypoints,
the preview). Through both runs one probe process asks /healthz every 50 ms, and asks a trivial
HTTP server (another process, one answer of two bytes) the same way: the machine's floor, what
any process waits for a CPU under the same load. During each job an operator sends hold and
resume, and the job's event stream is read: its progress events should arrive one period
apart, the excess over that period is how long the stream was delayed.

Reported: the latencies (p50 / p99 / max) of /healthz, of the floor and of the commands, the
event stream's worst excess, the job's end and its streamer's deadline misses, the readers'
answers by status, and the service's peak memory (VmHWM of the service and its children).

    python3 bench/bench_readers.py [--readers 8] [--sched-fifo]
"""
from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the tests' helpers (tests/polling.py) their support imports
from tests.api.support import OP, OPERATOR, VIEWER, VW, Service, children, free_port, is_state, parse_sse  # noqa: E402
from tests.browser.harness import README_REQUEST  # noqa: E402

PROGRESS_PERIOD_S = 0.1  # the job runner's default progress rate, 10 Hz
PROBE_EVERY_S = 0.05

FLOOR_SERVER = """
import asyncio, sys
ANSWER = b"HTTP/1.1 200 OK\\r\\ncontent-length: 2\\r\\ncontent-type: text/plain\\r\\n\\r\\nok"
async def serve(reader, writer):
    try:
        while True:
            await reader.readuntil(b"\\r\\n\\r\\n")
            writer.write(ANSWER)
            await writer.drain()
    except (asyncio.IncompleteReadError, ConnectionError):  # the probe closed its connection
        writer.close()
async def main():
    server = await asyncio.start_server(serve, "127.0.0.1", int(sys.argv[1]))
    print("up", flush=True)
    await server.serve_forever()
asyncio.run(main())
"""


def settings_file(folder: Path, sched_fifo: bool) -> Path:
    from app.config.settings import load_settings

    data = load_settings(None).model_dump(mode="json")
    data["bus"]["channel"] = f"moldclean-bench-{uuid.uuid4().hex[:8]}"
    data["bus"]["sched_fifo"] = sched_fifo
    data["service"].update(operator_token=OPERATOR, viewer_token=VIEWER)
    f = folder / "settings.json"
    f.write_text(json.dumps(data))
    return f


def peak_kib(pid: int) -> int:
    total = 0
    for p in [pid, *children(pid)]:
        try:
            for line in Path(f"/proc/{p}/status").read_text().splitlines():
                if line.startswith("VmHWM:"):
                    total += int(line.split()[1])
        except OSError:
            pass
    return total


def quantiles(ms: list[float]) -> str:
    if not ms:
        return "-"
    a = np.asarray(ms)
    return f"{np.percentile(a, 50):.1f} / {np.percentile(a, 99):.1f} / {a.max():.1f}"


def reader(url: str, reads: list[str], first: int, stop: mp.synchronize.Event,
           out: mp.Queue) -> None:
    """One viewer reading ``reads`` in turn, JSON and CSV alternately, until ``stop``."""
    statuses: dict[str, dict[int, int]] = {}
    with httpx.Client(base_url=url, timeout=300) as c:
        k = first
        while not stop.is_set():
            path = reads[k % len(reads)]
            headers = dict(VW, Accept="application/json" if k % 2 == 0 else "text/csv")
            try:
                with c.stream("GET", path, headers=headers) as r:
                    for _ in r.iter_bytes(1 << 16):
                        if stop.is_set():
                            break
                code = r.status_code
            except httpx.HTTPError:
                code = 0
            name = path.rsplit("/", 1)[1]
            statuses.setdefault(name, {}).setdefault(code, 0)
            statuses[name][code] += 1
            k += 1
    out.put(statuses)


class Probe:
    """Asks ``url`` every 50 ms from its own thread; each answer's latency goes to the list of
    the phase named by ``phase[0]``."""

    def __init__(self, url: str, phase: list[str]):
        self.url, self.phase = url, phase
        self.ms: dict[str, list[float]] = {}
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self) -> None:
        with httpx.Client(base_url=self.url, timeout=60) as c:
            while not self.stop.wait(PROBE_EVERY_S):
                t0 = time.perf_counter()
                c.get("/healthz")
                self.ms.setdefault(self.phase[0], []).append((time.perf_counter() - t0) * 1e3)


def run_job(svc: Service, plan_id: str) -> dict:
    """Start the plan's job, hold and resume it after 3 s, read its events until it ends."""
    job = svc.http.post("/api/v1/jobs", headers=OP, json={"plan_id": plan_id}).json()
    arrivals: list[tuple[float, str]] = []

    def listen() -> None:
        with httpx.Client(base_url=svc.url, timeout=300) as c, \
                c.stream("GET", f"/api/v1/jobs/{job['id']}/events", headers=VW) as r:
            for ev in parse_sse(r.iter_lines()):
                arrivals.append((time.perf_counter(), ev.get("event", "")))
                if is_state("completed", "faulted", "aborted")(ev):
                    break

    events = threading.Thread(target=listen)
    events.start()
    time.sleep(3.0)
    commands = []
    for what in ("hold", "resume"):
        t0 = time.perf_counter()
        r = svc.http.post(f"/api/v1/jobs/{job['id']}/{what}", headers=OP, timeout=120)
        commands.append((what, r.status_code, (time.perf_counter() - t0) * 1e3))
        if what == "hold":
            svc.events(job["id"], is_state("held"))
    events.join(600)
    # progress events follow each other one period apart while nothing else happens between
    excess = [(t1 - t0) * 1e3 - PROGRESS_PERIOD_S * 1e3
              for (t0, a), (t1, b) in zip(arrivals, arrivals[1:])
              if a == b == "progress"]
    final = svc.http.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
    return {"state": final["state"], "reason": final.get("reason", ""), "commands": commands,
            "misses": final.get("stats", {}).get("timing", {}).get("deadline_misses"),
            "excess_ms": excess}


def report(name: str, job: dict, health: Probe, floor: Probe) -> None:
    h, f = health.ms.get(name, []), floor.ms.get(name, [])
    ratio = (np.percentile(h, 99) / np.percentile(f, 99)) if h and f else float("nan")
    ex = job["excess_ms"]
    print(f"{name}: job {job['state']} {job['reason']}, deadline misses {job['misses']}")
    print(f"  /healthz ms p50/p99/max {quantiles(h)} ({len(h)}); "
          f"floor {quantiles(f)} ({len(f)}); p99 ratio {ratio:.2f}")
    print("  commands: " + ", ".join(f"{w} {s} in {ms:.0f} ms" for w, s, ms in job["commands"]))
    print(f"  event stream: {len(ex) + 1} progress events, delay over the "
          f"{PROGRESS_PERIOD_S * 1e3:.0f} ms period p50/p99/max {quantiles(ex)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--readers", type=int, default=8)
    ap.add_argument("--sched-fifo", action="store_true",
                    help="[bus] sched_fifo = true (the motion process's cycle and simulator "
                         "threads in SCHED_FIFO; needs CAP_SYS_NICE)")
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="moldclean-readers-"))
    port = free_port()
    floor_proc = subprocess.Popen([sys.executable, "-c", FLOOR_SERVER, str(port)],
                                  stdout=subprocess.PIPE, text=True)
    assert floor_proc.stdout is not None and floor_proc.stdout.readline().strip() == "up"
    svc = Service(settings_file(folder, args.sched_fifo), folder / "data")
    try:
        assert svc.http.post("/api/v1/drives/home", headers=OP, json={},
                             timeout=120).status_code == 200
        big_req = json.loads(json.dumps(README_REQUEST))
        big_req["mold"]["height_mm"] = 1800
        big = svc.http.post("/api/v1/plans", headers=OP, json=big_req, timeout=600).json()
        small = svc.http.post("/api/v1/plans", headers=OP, json=README_REQUEST, timeout=600).json()
        phase = ["quiet"]
        health, floor = Probe(svc.url, phase), Probe(f"http://127.0.0.1:{port}", phase)
        quiet = run_job(svc, small["id"])

        phase[0] = "readers"
        reads = [f"/api/v1/plans/{big['id']}/{what}"
                 for what in ("trajectory", "path?every=1", "waypoints", "preview.svg")]
        ctx = mp.get_context("spawn")
        stop, results = ctx.Event(), ctx.Queue()
        procs = [ctx.Process(target=reader, args=(svc.url, reads, i, stop, results))
                 for i in range(args.readers)]
        for p in procs:
            p.start()
        time.sleep(2.0)  # the readers connected and reading
        busy = run_job(svc, small["id"])
        stop.set()
        statuses: dict[str, dict[int, int]] = {}
        for _ in procs:
            for name, codes in results.get(timeout=300).items():
                for code, n in codes.items():
                    statuses.setdefault(name, {}).setdefault(code, 0)
                    statuses[name][code] += n
        for p in procs:
            p.join(60)
        health.stop.set()
        floor.stop.set()
        print(f"read plan: {big['summary']['n_cycles']} cycles by {args.readers} readers, "
              f"each its own process")
        report("quiet", quiet, health, floor)
        report("readers", busy, health, floor)
        print("reads by status:", json.dumps(statuses))
        print(f"service peak memory (VmHWM, with its children): {peak_kib(svc.proc.pid) / 1024:.0f} MiB")
    finally:
        svc.stop()
        floor_proc.kill()
    return 0


if __name__ == "__main__":
    sys.exit(main())
