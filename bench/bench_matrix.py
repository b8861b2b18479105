"""The request matrix on configs/gantry.toml: how many requests plan, how many are
refused and why, the worst deviation from the contour and the worst limit ratio per quantity.

Every case is planned, written with ``save_plan(plan, out, fmt="npz")`` and checked from the
written files alone (tests/e2e/request_matrix.py: joint range, v/a/j from finite differences,
pulses, deviation, waypoint hits, C facing, no C unwinding between alternating layers).
Usage:  python3 bench/bench_matrix.py [--ci] [--config configs/simulator.toml]
        (--ci: the unmarked every-5th subset only; default config: configs/gantry.toml)
Prints markdown (pasted into docs/benchmarks.md).
"""
from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from tests.e2e.request_matrix import GANTRY, base_matrix, ci_subset, report, run_matrix, variant_matrix  # noqa: E402


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--ci", action="store_true", help="the CI subset only (every 5th case)")
    ap.add_argument("--config", type=Path, default=GANTRY, help="machine TOML")
    args = ap.parse_args()
    print(f"machine: {args.config.relative_to(ROOT) if args.config.is_relative_to(ROOT) else args.config}\n")
    parts = [("base: shapes × methods × directions × taper −20/0/+20 × press 0/10", base_matrix()),
             ("variants: waypoints_per_layer 6/24/400, tolerance_mm 0.5/0.05", variant_matrix())]
    failed = 0
    t_all = time.perf_counter()
    cpu_all = time.process_time()
    everything = []
    for title, cases in parts:
        if args.ci:
            cases = ci_subset(cases)
        with tempfile.TemporaryDirectory(prefix="bench-matrix-") as tmp:
            t0 = time.perf_counter()
            out = run_matrix(cases, Path(tmp), args.config.resolve())
        everything += out
        print(f"### {title}\n")
        print(report(out, time.perf_counter() - t0))
        print()
        failed += sum(1 for o in out if o.problems)
    print("### all\n")
    print(report(everything, time.perf_counter() - t_all))
    print(f"\nCPU time: {time.process_time() - cpu_all:.1f} s")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
