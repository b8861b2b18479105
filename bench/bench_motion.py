"""Hands on the machine, timed through the whole service: the embedded default (configs/simulator.toml,
the simulated drives inside the motion process) behind the real app, called over its HTTP API.

    python3 bench/bench_motion.py            # 20 of each
    python3 bench/bench_motion.py --n 5      # quick look

Three latencies, each as cycles and ms, from the moment the client sends its request to what
the drives applied (the simulated drives' trace: the SYNC each target was applied at, on the
same clock: the in-process bus stamps frames with ``time.time()``):

* **jog → first cycle, first moving cycle**: ``POST /jog`` (a 10 mm step of X) → the SYNC that
  applies the jog's first row (its start, where the axis stands), and → the first SYNC whose X
  target differs from it by a count (the S-curve starts with zero jerk·t³/6 steps, under a count
  for the first cycles).
* **renewal → standstill on a lapsed lease**: a hold-to-run jog of X renewed for a second, then
  no more: from sending the last renewal to the first SYNC from which X's target stays put. The
  lease (200 ms) plus the jerk-limited stop from ``jog_v``.
* **override → first re-timed cycle**: ``POST /jobs/{id}/override`` (100 → 50 % on a running
  job) → the SYNC after which the stream took it (``rate_sync``: the cycle thread reads its
  requests right after that SYNC) and → the next SYNC, which applies the first row made at
  the new goal (the position differs from the planned one a few cycles later, as the
  jerk-limited rate ramp builds up).
  The same request made on the job's stream handle without HTTP (``set_rate``) shows the
  drive layer's part: the next SYNC takes it, the one after applies it (≤ 2 cycles).
* **floor**: ``GET /jog`` — one HTTP request and one query of the motion process.

The floor of each is the HTTP request and the pipe to the motion process (a few ms on an idle
machine); the jog adds the drives' enable check and the profile; the lapse is dominated by the
lease and the stop, by design.
"""
from __future__ import annotations

import argparse
import os
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from fastapi.testclient import TestClient  # noqa: E402

from app.config.settings import load_settings, parse_settings  # noqa: E402
from app.main import create_app  # noqa: E402

TOKEN = "bench-operator-token"
H = {"Authorization": f"Bearer {TOKEN}"}
REQUEST = {"mold": {"shape": "round", "r0_mm": 300, "height_mm": 160, "taper_mm": 0,
                    "center_mm": [1000, 900], "rim_z_mm": 500},
           "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                        "interpolation": "improved_bspline", "waypoints_per_layer": 24,
                        "feed_mm_s": 200}}


def trace(client) -> np.ndarray:
    """(sync, t, x, y, z, c) per SYNC the simulated drives applied; t on ``time.time()`` (the
    in-process bus stamps each frame with it)."""
    sim = client.app.state.ctx.hardware.sim
    rows = sim.trace()
    t0 = sim.trace_origin()  # the proxy reads an attribute by calling it
    return np.array([[r[0], t0 + r[1], *r[2:]] for r in rows], dtype=float)


def wait_no_jog(client, timeout_s: float = 30.0) -> None:
    deadline = time.time() + timeout_s
    while client.get("/api/v1/jog", headers=H).json()["jog"] is not None:
        if time.time() > deadline:
            raise RuntimeError("the jog did not end")
        time.sleep(0.01)


def jog_latency(client, n: int) -> tuple[list[float], list[float]]:
    first, moving = [], []
    for i in range(n):
        distance = 10.0 if i % 2 == 0 else -10.0
        t0 = time.time()
        r = client.post("/api/v1/jog", headers=H, json={"axis": "x", "distance": distance})
        assert r.status_code == 202, r.text
        jog = client.app.state.ctx.runner.jogger.last
        wait_no_jog(client)
        sync0 = jog.handle.first_sync
        tr = trace(client)
        row0 = tr[tr[:, 0] == sync0][0]
        first.append(row0[1] - t0)
        after = tr[tr[:, 0] >= sync0]
        k = int(np.flatnonzero(after[:, 2] != row0[2])[0])
        moving.append(after[k, 1] - t0)
    return first, moving


def lapse_latency(client, n: int) -> list[float]:
    out = []
    for i in range(n):
        r = client.post("/api/v1/jog", headers=H, json={"axis": "x", "direction": 1 if i % 2 == 0 else -1})
        assert r.status_code == 202, r.text
        jog = r.json()
        end = time.time() + 1.0
        last = time.time()
        while time.time() < end:
            last = time.time()
            assert client.post(f"/api/v1/jog/{jog['id']}/renew", headers=H).status_code == 200
            time.sleep(jog["lease_ms"] / 4000)
        wait_no_jog(client)
        tr = trace(client)
        x = tr[:, 2]
        moving = np.flatnonzero(np.diff(x) != 0)
        still = tr[moving[-1] + 1, 1]  # the first SYNC from which X stays put
        out.append(still - last)
    return out


def floor_latency(client, n: int) -> list[float]:
    """The client → service → motion process round trip: ``GET /jog`` (one HTTP request, one
    query of the motion process)."""
    out = []
    for _ in range(n):
        t0 = time.time()
        assert client.get("/api/v1/jog", headers=H).status_code == 200
        out.append(time.time() - t0)
    return out


def override_latency(client, n: int) -> tuple[list[float], list[float], list[float]]:
    plan = client.post("/api/v1/plans", headers=H, json=REQUEST)
    assert plan.status_code == 201, plan.text
    out, taken, direct = [], [], []
    runner = client.app.state.ctx.runner
    for _ in range(n):
        job = client.post("/api/v1/jobs", headers=H, json={"plan_id": plan.json()["id"]})
        assert job.status_code == 202, job.text
        job_id = job.json()["id"]
        deadline = time.time() + 60
        while client.get(f"/api/v1/jobs/{job_id}", headers=H).json()["state"] != "running":
            assert time.time() < deadline
            time.sleep(0.02)
        time.sleep(1.0)  # into the cleaning
        handle = runner._active.handle
        t0 = time.time()
        r = client.post(f"/api/v1/jobs/{job_id}/override", headers=H, json={"percent": 50})
        assert r.status_code == 202, r.text
        snap = handle.snapshot()
        tr = trace(client)
        row = tr[tr[:, 0] == snap.rate_sync + 1]
        while not len(row):
            time.sleep(0.01)
            tr = trace(client)
            row = tr[tr[:, 0] == snap.rate_sync + 1]
        out.append(row[0, 1] - t0)
        taken.append(tr[tr[:, 0] == snap.rate_sync][0, 1] - t0)
        # the same request without HTTP: the stream handle of the job, called here
        for rate in (0.6, 0.7, 0.8):
            t0 = time.time()
            handle.set_rate(rate)
            while (snap := handle.snapshot()).rate_goal != rate:
                time.sleep(0.001)
            row = np.empty((0, 6))
            while not len(row):
                time.sleep(0.01)
                tr = trace(client)
                row = tr[tr[:, 0] == snap.rate_sync + 1]
            direct.append(row[0, 1] - t0)
        client.post(f"/api/v1/jobs/{job_id}/abort", headers=H)
        while client.get(f"/api/v1/jobs/{job_id}", headers=H).json()["state"] not in (
                "aborted", "faulted"):
            time.sleep(0.05)
        client.post("/api/v1/drives/home", headers=H, json={})
    return taken, out, direct


def row(name: str, values: list[float], cycle_s: float) -> str:
    ms = [v * 1000 for v in values]
    cyc = [v / cycle_s for v in values]
    return (f"{name:<44} median {statistics.median(ms):7.1f} ms ({statistics.median(cyc):6.1f} "
            f"cycles)   worst {max(ms):7.1f} ms ({max(cyc):6.1f} cycles)   n={len(values)}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=int, default=20, help="repetitions of each measurement")
    args = ap.parse_args()
    data = load_settings(None).model_dump(mode="python")
    data["service"].update(operator_token=TOKEN, viewer_token="bench-viewer-token")
    settings = parse_settings(data)
    cycle_s = settings.cycle_s
    with tempfile.TemporaryDirectory() as tmp, TestClient(create_app(settings, Path(tmp))) as c:
        assert c.post("/api/v1/drives/home", headers=H, json={}).status_code == 200
        c.post("/api/v1/jog", headers=H, json={"axis": "x", "distance": 10.0})  # warm up
        wait_no_jog(c)
        first, moving = jog_latency(c, args.n)
        lapse = lapse_latency(c, max(3, args.n // 4))
        taken, override, direct = override_latency(c, max(3, args.n // 4))
        floor = floor_latency(c, args.n)
    print(f"embedded default, cycle {cycle_s * 1000:g} ms, lease 200 ms, pid {os.getpid()}, "
          f"load {os.getloadavg()[0]:.2f}")
    print(row("jog command → first streamed cycle", first, cycle_s))
    print(row("jog command → first moving cycle", moving, cycle_s))
    print(row("last renewal → standstill (lapsed lease)", lapse, cycle_s))
    print(row("override request → the stream takes it", taken, cycle_s))
    print(row("override request → first re-timed cycle", override, cycle_s))
    print(row("set_rate() on the stream → first re-timed", direct, cycle_s))
    print(row("floor: GET /jog (HTTP + motion process)", floor, cycle_s))
    return 0


if __name__ == "__main__":
    sys.exit(main())
