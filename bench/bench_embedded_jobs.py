"""Does a job on the embedded default complete? Runs ``moldclean serve`` exactly as
``./scripts/serve`` does (no ``--machine``: configs/simulator.toml, simulated drives on the
virtual bus, default scheduling), plans the README's tour mold (lower, so a job is short), homes
once and runs ``--jobs`` jobs one after the other, each to its end. Prints one row per job
(final state, reason, cycles, deadline misses, wake lateness) and the completion count.

Usage: ``python3 bench/bench_embedded_jobs.py [--jobs 8] [--height-mm 120]``
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
TOKEN = "bench-operator-token"
H = {"Authorization": f"Bearer {TOKEN}"}
END = {"completed", "faulted", "aborted", "interrupted"}


def tour_request(height_mm: float) -> dict:
    return {"mold": {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
                     "height_mm": height_mm, "taper_mm": 0, "center_mm": [1000, 900],
                     "rim_z_mm": 500},
            "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                         "depths_mm": None, "interpolation": "improved_bspline",
                         "waypoints_per_layer": 120, "tolerance_mm": None, "feed_mm_s": 200,
                         "direction": "alternate"}}


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def wait_for(http: httpx.Client, path: str, ok, timeout: float):
    deadline = time.monotonic() + timeout
    while True:
        try:
            r = http.get(path, headers=H)
            if ok(r):
                return r
        except httpx.TransportError:
            pass
        if time.monotonic() > deadline:
            raise TimeoutError(f"{path}: not ready after {timeout} s")
        time.sleep(0.2)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--jobs", type=int, default=8)
    ap.add_argument("--height-mm", type=float, default=120.0)
    a = ap.parse_args(argv)
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        env = dict(os.environ, MOLDCLEAN_OPERATOR_TOKEN=TOKEN, PYTHONPATH=str(ROOT))
        log = open(Path(tmp) / "service.log", "wb")
        proc = subprocess.Popen([sys.executable, "-m", "app.cli", "serve", "--data-dir",
                                 str(Path(tmp) / "data"), "--port", str(port)],
                                cwd=ROOT, env=env, stdout=log, stderr=subprocess.STDOUT)
        http = httpx.Client(base_url=f"http://127.0.0.1:{port}/api/v1", timeout=60)
        rows = []
        try:
            wait_for(http, f"http://127.0.0.1:{port}/healthz", lambda r: r.status_code == 200, 60)
            plan = http.post("/plans", headers=H, json=tour_request(a.height_mm))
            plan.raise_for_status()
            plan = plan.json()
            r = http.post("/drives/home", headers=H)
            assert r.status_code < 300, r.text
            for k in range(a.jobs):
                wait_for(http, "/drives", lambda r: r.status_code == 200 and r.json()["ready"], 60)
                started = time.monotonic()
                r = http.post("/jobs", headers=H, json={"plan_id": plan["id"]})
                assert r.status_code == 202, r.text
                job = r.json()["id"]
                info = wait_for(http, f"/jobs/{job}", lambda r: r.json()["state"] in END,
                                600).json()
                t = info.get("timing") or {}
                reason = (info.get("reason") or info.get("message") or "")[:80]
                rows.append((k + 1, info["state"], reason, info.get("cycle"),
                             t.get("deadline_misses"), t.get("lateness_p50_us"),
                             t.get("lateness_p99_us"), t.get("lateness_max_us"),
                             time.monotonic() - started))
                print(f"# job {k + 1}: {info['state']} {reason}", file=sys.stderr)
                if info["state"] == "faulted":  # continue the series: reset and home again
                    http.post("/drives/reset", headers=H)
                    http.post("/drives/home", headers=H)
        finally:
            http.close()
            proc.terminate()
            proc.wait(30)
            log.close()
    print(f"embedded default (configs/simulator.toml), plan {plan['summary'].get('n_cycles')} "
          f"cycles, {os.cpu_count()} CPU, load 1-min {os.getloadavg()[0]:.2f}\n")
    print("| job | state | reason | last cycle | deadline misses (motion process, cumulative) "
          "| lateness p50/p99/max µs | wall s |")
    print("|---|---|---|---|---|---|---|")
    for k, st, why, cyc, miss, p50, p99, mx, wall in rows:
        print(f"| {k} | {st} | {why} | {cyc} | {miss} | {p50} / {p99} / {mx} | {wall:.1f} |")
    done = sum(1 for r in rows if r[1] == "completed")
    print(f"\n{done} of {len(rows)} jobs completed")
    return 0 if done == len(rows) else 1


if __name__ == "__main__":
    raise SystemExit(main())
