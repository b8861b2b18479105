"""Streamer lateness with and without 50 HMI clients polling during a job.

Starts the real service (child process, simulated drives on the virtual bus — inside the
service's motion process), runs the same job quiet and loaded, ``--repeat`` times each
(alternating): loaded = N clients each polling GET /jobs/{id} in a loop plus N/5 SSE event
streams. Reports the streamer's p50/p99/max wake-up lateness and deadline misses from the job's
timing stats (the drive layer's 1 µs-bin histogram), the job's end state (with the reason when
it did not complete) and the poll rate.

    python3 bench/bench_service_load.py [--clients 50] [--cycle-ms 4] [--layers 3] [--repeat 1]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import threading
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
# the tests' helpers (tests/polling.py) their support imports
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from tests.api.support import OP, VW, Service, is_state, service_settings, small_request  # noqa


def run_job(svc: Service, plan_id: str, clients: int) -> dict:
    ready(svc)
    job = svc.http.post("/api/v1/jobs", headers=OP, json={"plan_id": plan_id}).json()
    assert "id" in job, job
    stop = threading.Event()
    polls = [0] * clients
    errors = [0]

    def poll(i: int) -> None:
        with httpx.Client(base_url=svc.url, timeout=30) as c:
            while not stop.is_set():
                try:
                    c.get(f"/api/v1/jobs/{job['id']}", headers=VW)
                    polls[i] += 1
                except httpx.TransportError:
                    errors[0] += 1

    def stream() -> None:
        with httpx.Client(base_url=svc.url, timeout=60) as c:
            with c.stream("GET", f"/api/v1/jobs/{job['id']}/events", headers=VW) as r:
                for _ in r.iter_lines():
                    if stop.is_set():
                        break

    threads = [threading.Thread(target=poll, args=(i,)) for i in range(clients)]
    threads += [threading.Thread(target=stream) for _ in range(clients // 5)]
    for t in threads:
        t.start()
    svc.events(job["id"], is_state("completed", "faulted", "aborted"))
    stop.set()
    for t in threads:
        t.join()
    rec = svc.http.get(f"/api/v1/jobs/{job['id']}", headers=VW).json()
    if rec["state"] != "completed":  # e.g. faulted on deadline misses: say why, then recover
        print(f"  job {rec['state']}: {rec['reason']}", file=sys.stderr)
        ready(svc)
    return {"errors": errors[0], "state": rec["state"], "timing": rec["timing"], "polls": sum(polls),
            "duration_s": rec["history"][-1]["at"] - rec["history"][2]["at"]}


def ready(svc: Service) -> None:
    """Fault reset and homing until the drives are ready for motion (the bench needs them)."""
    for _ in range(3):
        health = svc.http.get("/api/v1/drives", headers=VW).json()
        if health["ready"]:
            return
        print(f"  drives not ready: {health['reason']}", file=sys.stderr)
        svc.http.post("/api/v1/drives/reset", headers=OP)
        svc.http.post("/api/v1/drives/home", headers=OP, json={})
    raise SystemExit("the drives do not get ready: " + health["reason"])


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--cycle-ms", type=float, default=4.0)
    ap.add_argument("--layers", type=int, default=3)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--client-nice", type=int, default=0,
                    help="nice the load generator's own threads (the HMI clients are other machines"
                         " in production; on a 2-vCPU host they compete with the service)")
    ap.add_argument("--sched-fifo", action="store_true",
                    help="[bus] sched_fifo = true (the cycle thread in SCHED_FIFO; needs CAP_SYS_NICE)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "settings.json"
        settings = service_settings(cycle_ms=args.cycle_ms).model_dump(mode="json")
        settings["bus"]["sched_fifo"] = args.sched_fifo
        cfg.write_text(json.dumps(settings))
        svc = Service(cfg, Path(tmp) / "data")
        if args.client_nice:
            os.nice(args.client_nice)  # after the service started: it keeps nice 0
        try:
            p = svc.http.post("/api/v1/plans", headers=OP,
                              json=small_request(layers=args.layers)).json()
            svc.http.post("/api/v1/drives/home", headers=OP, json={})
            ready(svc)
            rows = []
            for _ in range(args.repeat):
                rows.append(("quiet", run_job(svc, p["id"], 0)))
                rows.append((f"{args.clients} clients", run_job(svc, p["id"], args.clients)))
        finally:
            svc.stop()
            log = svc.log.read_text()
            if "Traceback" in log:
                print(log[-3000:], file=sys.stderr)
    print(f"cycle {args.cycle_ms} ms, sched_fifo {args.sched_fifo}, "
          f"plan {p['summary']['n_cycles']} cycles\n")
    print("| load | job | p50 µs | p99 µs | max µs | misses in the job's stream |"
          " GET /jobs/{id} per s | errors |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows:
        t = r["timing"] or {}
        misses = t.get("deadline_misses") or 0  # the record counts its own stream's
        rate = r["polls"] / r["duration_s"] if r["duration_s"] > 0 else 0
        print(f"| {name} | {r['state']} | {t.get('lateness_p50_us')} | {t.get('lateness_p99_us')}"
              f" | {t.get('lateness_max_us')} | {misses} | {rate:.0f} |"
              f" {r['errors']} |")
    def median_p99(name):
        v = sorted((r["timing"] or {}).get("lateness_p99_us") or 0 for n, r in rows if n == name)
        return v[len(v) // 2]

    q, loaded = median_p99("quiet"), median_p99(f"{args.clients} clients")
    if q:
        print(f"\np99 median quiet {q} µs, loaded {loaded} µs: ratio loaded/quiet {loaded / q:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
