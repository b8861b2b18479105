"""Greedy readers during a job: how long /healthz, a job command and the event stream wait.

Starts the real service on the embedded default (its own data directory, simulated drives),
plans a large plum (1800 mm, 30 layers) to read and the README plum to run, starts the job and
lets ``--readers`` viewers read the large plan back to back (the full trajectory as JSON and as
CSV, the path at every cycle, the waypoints, the preview) until the job ends. Meanwhile one
client asks /healthz every 50 ms and an operator sends hold and resume: reported are their
latencies (p50 / p99 / max), the job's end and its streamer's deadline misses, the readers'
answers by status, and the service's peak memory (VmHWM of the service and its children).

    python3 bench/bench_readers.py [--readers 8] [--quiet-s 5] [--sched-fifo]
"""
from __future__ import annotations

import argparse
import json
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
from tests.api.support import OP, OPERATOR, VIEWER, VW, Service, children, is_state  # noqa: E402
from tests.browser.harness import README_REQUEST  # noqa: E402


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


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--readers", type=int, default=8)
    ap.add_argument("--quiet-s", type=float, default=5.0, help="health checks before the job")
    ap.add_argument("--sched-fifo", action="store_true",
                    help="[bus] sched_fifo = true (the motion process's cycle and simulator "
                         "threads in SCHED_FIFO; needs CAP_SYS_NICE)")
    args = ap.parse_args()
    folder = Path(tempfile.mkdtemp(prefix="moldclean-readers-"))
    svc = Service(settings_file(folder, args.sched_fifo), folder / "data")
    try:
        assert svc.http.post("/api/v1/drives/home", headers=OP, json={},
                             timeout=120).status_code == 200
        big_req = json.loads(json.dumps(README_REQUEST))
        big_req["mold"]["height_mm"] = 1800
        big = svc.http.post("/api/v1/plans", headers=OP, json=big_req, timeout=600).json()
        small = svc.http.post("/api/v1/plans", headers=OP, json=README_REQUEST, timeout=600).json()
        n_big = big["summary"]["n_cycles"]
        health: dict[str, list[float]] = {"quiet": [], "readers": []}
        phase = ["quiet"]
        stop = threading.Event()

        def ask_health() -> None:
            with httpx.Client(base_url=svc.url, timeout=60) as c:
                while not stop.is_set():
                    t0 = time.perf_counter()
                    c.get("/healthz")
                    health[phase[0]].append((time.perf_counter() - t0) * 1e3)
                    time.sleep(0.05)

        statuses: dict[str, dict[int, int]] = {}
        reads = [f"/api/v1/plans/{big['id']}/trajectory", f"/api/v1/plans/{big['id']}/path?every=1",
                 f"/api/v1/plans/{big['id']}/waypoints", f"/api/v1/plans/{big['id']}/preview.svg"]

        def read(i: int) -> None:
            with httpx.Client(base_url=svc.url, timeout=300) as c:
                k = i
                while not stop.is_set():
                    path = reads[k % len(reads)]
                    as_json = k % 2 == 0
                    headers = dict(VW, Accept="application/json" if as_json else "text/csv")
                    try:
                        with c.stream("GET", path, headers=headers) as r:
                            for _ in r.iter_bytes(1 << 16):
                                pass
                        code = r.status_code
                    except httpx.HTTPError:
                        code = 0
                    statuses.setdefault(path.rsplit("/", 1)[1], {}).setdefault(code, 0)
                    statuses[path.rsplit("/", 1)[1]][code] += 1
                    k += 1

        h = threading.Thread(target=ask_health)
        h.start()
        time.sleep(args.quiet_s)
        phase[0] = "readers"
        job = svc.http.post("/api/v1/jobs", headers=OP, json={"plan_id": small["id"]}).json()
        readers = [threading.Thread(target=read, args=(i,)) for i in range(args.readers)]
        for t in readers:
            t.start()
        time.sleep(3.0)
        commands = []
        for what in ("hold", "resume"):
            t0 = time.perf_counter()
            r = svc.http.post(f"/api/v1/jobs/{job['id']}/{what}", headers=OP, timeout=120)
            commands.append((what, r.status_code, (time.perf_counter() - t0) * 1e3))
            if what == "hold":
                svc.events(job["id"], is_state("held"))
        svc.events(job["id"], is_state("completed", "faulted", "aborted"))
        stop.set()
        for t in [h, *readers]:
            t.join(300)
        final = svc.http.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
        timing = final.get("stats", {}).get("timing", {})
        print(f"read plan: {n_big} cycles; job: {final['state']} "
              f"({final.get('reason', '')}), deadline misses {timing.get('deadline_misses')}")
        print(f"/healthz ms p50/p99/max: quiet {quantiles(health['quiet'])} "
              f"({len(health['quiet'])}), with {args.readers} readers "
              f"{quantiles(health['readers'])} ({len(health['readers'])})")
        print("commands:", ", ".join(f"{w} {s} in {ms:.0f} ms" for w, s, ms in commands))
        print("reads by status:", json.dumps(statuses))
        print(f"service peak memory (VmHWM, with its children): {peak_kib(svc.proc.pid) / 1024:.0f} MiB")
    finally:
        svc.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
