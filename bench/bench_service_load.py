"""Streamer lateness with and without 50 HMI clients polling during a job.

Starts the real service (child process, simulated drives on the virtual bus), runs the same
job twice: once quiet, once with N clients each polling GET /jobs/{id} in a loop plus N/5 SSE
event streams. Reports the streamer's p50/p99/max wake-up lateness and deadline misses from
the job's timing stats (the drive layer's 1 µs-bin histogram).

    python3 bench/bench_service_load.py [--clients 50] [--cycle-ms 4] [--layers 3]
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
from pathlib import Path

import httpx

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from tests.api.support import OP, VW, Service, is_state, service_settings, small_request  # noqa


def run_job(svc: Service, plan_id: str, clients: int) -> dict:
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
    return {"errors": errors[0], "state": rec["state"], "timing": rec["timing"], "polls": sum(polls),
            "duration_s": rec["history"][-1]["at"] - rec["history"][2]["at"]}


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--cycle-ms", type=float, default=4.0)
    ap.add_argument("--layers", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "settings.json"
        cfg.write_text(json.dumps(service_settings(cycle_ms=args.cycle_ms).model_dump(mode="json")))
        svc = Service(cfg, Path(tmp) / "data")
        try:
            p = svc.http.post("/api/v1/plans", headers=OP,
                              json=small_request(layers=args.layers)).json()
            svc.http.post("/api/v1/drives/home", headers=OP, json={})
            rows = [("quiet", run_job(svc, p["id"], 0)),
                    (f"{args.clients} clients", run_job(svc, p["id"], args.clients))]
        finally:
            svc.stop()
            log = svc.log.read_text()
            if "Traceback" in log:
                print(log[-3000:], file=sys.stderr)
    print(f"cycle {args.cycle_ms} ms, plan {p['summary']['n_cycles']} cycles\n")
    print("| load | job | p50 µs | p99 µs | max µs | misses | GET /jobs/{id} per s | errors |")
    print("|---|---|---|---|---|---|---|---|")
    for name, r in rows:
        t = r["timing"] or {}
        rate = r["polls"] / r["duration_s"] if r["duration_s"] > 0 else 0
        print(f"| {name} | {r['state']} | {t.get('lateness_p50_us')} | {t.get('lateness_p99_us')}"
              f" | {t.get('lateness_max_us')} | {t.get('deadline_misses')} | {rate:.0f} |"
              f" {r['errors']} |")
    q, l = rows[0][1]["timing"] or {}, rows[1][1]["timing"] or {}
    if q.get("lateness_p99_us"):
        print(f"\np99 ratio loaded/quiet: {l['lateness_p99_us'] / q['lateness_p99_us']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
