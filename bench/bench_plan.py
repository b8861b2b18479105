"""Planning speed and memory: per layer and for a whole mold (targets: ≤ 50 ms per layer,
full 1800 mm mold at 2 ms ≤ 3 s with peak RSS ≤ 300 MB).

Each case runs ``make_plan`` in a fresh subprocess so its peak RSS (ru_maxrss) is its own.
Usage:  python3 bench/bench_plan.py [--quick]
Prints markdown tables (pasted into docs/benchmarks.md).
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

CASE = r'''
import dataclasses, json, resource, sys, time, copy, tomllib
import numpy as np
sys.path.insert(0, {root!r})
from app.config.settings import CONFIG_DIR, parse_settings
from app.schemas import PlanRequest
from app.planning.plan import make_plan
cfg = tomllib.loads((CONFIG_DIR / "gantry.toml").read_text())
if not {jerk}:
    for ax in cfg["axes"].values():
        ax.pop("j_max", None)
machine = parse_settings(cfg).to_machine()
# a 1 ms cycle does not fit on one CAN bus with four drives (the config refuses it); the
# planner itself is measured at any cycle
cyc = {cycle_ms} / 1000
machine = dataclasses.replace(machine, cycle_s=cyc,
                              max_pulses_per_cycle=np.floor(machine.max_pulses_per_cycle
                                                            * cyc / machine.cycle_s))
body = {{"mold": {{"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
        "height_mm": {height}, "taper_mm": {taper}, "center_mm": [1000, 900], "rim_z_mm": 500}},
        "cleaning": {{"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
        "depths_mm": None, "interpolation": "{method}", "waypoints_per_layer": {n},
        "tolerance_mm": None, "feed_mm_s": {feed}, "direction": "alternate"}}}}
job = PlanRequest.model_validate(body).to_job()
t0 = time.perf_counter()
plan = make_plan(job, machine)
dt = time.perf_counter() - t0
rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
print(json.dumps({{"s": dt, "rss_mb": rss, "layers": plan.summary["n_layers"],
                  "cycles": plan.summary["n_cycles"], "duration": plan.summary["duration_s"]}}))
'''


def run(**kw) -> dict:
    params = dict(cycle_ms=2.0, jerk=True, height=1800, taper=0, method="improved_bspline",
                  n=120, feed="None")
    params.update(kw)
    code = CASE.format(root=str(ROOT), **params)
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                         check=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="fewer cases")
    args = ap.parse_args()
    print(f"python {sys.version.split()[0]}, {time.strftime('%Y-%m-%d')}\n")

    print("## Full mold (plum r0 500 / A 50 / n 6, 1800 mm, pitch ≤ 60 → 30 layers, N = 120, "
          "gantry.toml limits, feed cap off)\n")
    print("| case | cycle | jerk limit | layers | cycles | planning [s] | per layer [ms] "
          "| peak RSS [MB] |")
    print("|---|---|---|---|---|---|---|---|")
    cases = [("untapered (identical sections reused)", dict(taper=0)),
             ("taper 20 mm (every layer planned)", dict(taper=20))]
    for label, kw in cases:
        for jerk in (True, False):
            for cyc in ((2.0,) if args.quick else (2.0, 1.0)):
                r = run(cycle_ms=cyc, jerk=jerk, **kw)
                print(f"| {label} | {cyc:g} ms | {'yes' if jerk else 'no'} | {r['layers']} | "
                      f"{r['cycles']} | {r['s']:.2f} | {1000 * r['s'] / r['layers']:.0f} | "
                      f"{r['rss_mb']:.0f} |", flush=True)

    print("\n## Growth with layers (taper 20 mm, 2 ms, jerk limit on)\n")
    print("| height [mm] | layers | planning [s] | peak RSS [MB] |")
    print("|---|---|---|---|")
    for h in ((600, 1800) if args.quick else (300, 600, 1200, 1800)):
        r = run(height=h, taper=20)
        print(f"| {h} | {r['layers']} | {r['s']:.2f} | {r['rss_mb']:.0f} |", flush=True)

    print("\n## Growth with waypoints (one 80 mm-high layer, 2 ms)\n")
    print("| N | jerk limit | planning [ms] | peak RSS [MB] |")
    print("|---|---|---|---|")
    for n in ((120, 480) if args.quick else (60, 120, 240, 480, 960)):
        for jerk in (True, False):
            r = run(height=80, n=n, jerk=jerk)
            print(f"| {n} | {'yes' if jerk else 'no'} | {1000 * r['s']:.0f} | "
                  f"{r['rss_mb']:.0f} |", flush=True)


if __name__ == "__main__":
    main()
