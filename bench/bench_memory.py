"""Peak memory of the planner worker and of the service for the largest accepted plan.

Starts ``moldclean serve`` (embedded default: simulated drives, 4 ms, the shipped ``[service]``
limits) on a fresh data directory, plans a small job (the service's idle size), then the
1800 mm, 30-layer plum of bench_plan.py with the feed cap chosen so the job is just inside
``service.max_job_duration_s`` (the largest plan the limits accept on this machine), then one
just outside it (refused before planning). Prints VmHWM (peak) and VmRSS of both processes.

Usage:  python3 bench/bench_memory.py [--fraction 0.95] [--keep DIR]
Prints a markdown table (pasted into docs/benchmarks.md).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.error
import urllib.request
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))  # the tests' helpers (tests/polling.py) their support imports

from tests.api.support import children  # noqa: E402  (live child pids, from /proc)

TOKEN = "bench-memory-operator-token-0123456789"


def plum(feed: float | None) -> dict:
    return {"mold": {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
                     "height_mm": 1800, "taper_mm": 0, "center_mm": [1000, 900],
                     "rim_z_mm": 500},
            "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                         "depths_mm": None, "interpolation": "improved_bspline",
                         "waypoints_per_layer": 120, "tolerance_mm": None, "feed_mm_s": feed,
                         "direction": "alternate"}}


def small() -> dict:
    body = plum(200)
    body["mold"]["height_mm"] = 200
    return body


def status(pid: int) -> dict[str, int]:
    """VmHWM / VmRSS of ``pid`` in MiB."""
    out = {}
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        key, _, value = line.partition(":")
        if key in ("VmHWM", "VmRSS"):
            out[key] = int(value.split()[0]) // 1024
    return out


def post(url: str, body: dict, timeout: float = 600) -> tuple[int, dict]:
    req = urllib.request.Request(url, data=json.dumps(body).encode(), method="POST", headers={
        "Authorization": f"Bearer {TOKEN}", "Content-Type": "application/json"})
    try:
        with urllib.request.urlopen(req, timeout=timeout) as r:
            return r.status, json.loads(r.read())
    except urllib.error.HTTPError as e:
        return e.code, json.loads(e.read())


def feed_for(fraction: float) -> tuple[float, float]:
    """The feed [mm/s] at which the plum's estimated duration is ``fraction`` of the limit."""
    from app.config.settings import load_settings
    from app.planning.budget import estimate_work
    from app.schemas import PlanRequest

    settings = load_settings(None)
    limit = settings.service.max_job_duration_s
    machine = settings.to_machine()
    probe = estimate_work(PlanRequest.model_validate(plum(10.0)).to_job(), machine)
    # feed-bound: duration ∝ 1 / feed
    return 10.0 * probe.duration_s / (fraction * limit), limit


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--fraction", type=float, default=0.95,
                    help="estimated duration / service.max_job_duration_s of the big plan")
    ap.add_argument("--keep", default=None, help="data directory to use and keep")
    args = ap.parse_args()
    feed, limit = feed_for(args.fraction)
    data = Path(args.keep) if args.keep else Path(tempfile.mkdtemp(prefix="bench-memory-"))
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    env = dict(os.environ, MOLDCLEAN_OPERATOR_TOKEN=TOKEN)
    log = open(data.parent / f"{data.name}.log", "wb")
    script = Path(sys.executable).with_name("moldclean")  # the installed console script
    proc = subprocess.Popen([str(script), "serve", "--data-dir", str(data),
                             "--port", str(port)], cwd=ROOT, env=env, stdout=log,
                            stderr=subprocess.STDOUT)
    url = f"http://127.0.0.1:{port}/api/v1/plans"
    rows = []
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                urllib.request.urlopen(f"http://127.0.0.1:{port}/healthz", timeout=2)
                break
            except OSError:
                assert proc.poll() is None and time.monotonic() < deadline, "service not up"
                time.sleep(0.2)
        start = status(proc.pid)
        before = set(children(proc.pid))
        code, _ = post(url, small())
        assert code == 201, code
        [worker] = set(children(proc.pid)) - before
        idle = status(proc.pid)
        rows.append(("started", start, None, ""))
        rows.append(("after a small plan (idle)", idle, status(worker), ""))
        t0 = time.monotonic()
        code, body = post(url, plum(round(feed, 4)))
        took = time.monotonic() - t0
        assert code == 201, body
        n = body["summary"]["n_cycles"]
        rows.append((f"largest accepted: plum 1800 mm, feed {feed:.3f} mm/s", status(proc.pid),
                     status(worker), f"{n} cycles, {body['summary']['duration_s']:.0f} s job, "
                                     f"planned in {took:.0f} s"))
        code, body = post(url, plum(round(feed * args.fraction * 0.9, 4)))
        rows.append(("just outside (refused before planning)", status(proc.pid), status(worker),
                     f"{code} {body.get('field')}"))
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(60)
        log.close()
        if not args.keep:
            shutil.rmtree(data, ignore_errors=True)
    print(f"python {sys.version.split()[0]}, {time.strftime('%Y-%m-%d')}, embedded default "
          f"(4 ms), service.max_job_duration_s {limit:g}\n")
    print("| step | service peak / now [MiB] | planner worker peak / now [MiB] | note |")
    print("|---|---|---|---|")
    for step, svc, wk, note in rows:
        w = f"{wk['VmHWM']} / {wk['VmRSS']}" if wk else "–"
        print(f"| {step} | {svc['VmHWM']} / {svc['VmRSS']} | {w} | {note} |")


if __name__ == "__main__":
    main()
