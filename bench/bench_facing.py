"""Which plums plan on configs/gantry.toml (C exactly ±180°, one loop), and the facing tolerance
each needs: petal count 3–12 × amplitude 4/8/12 % of r0 × rotation (``phase_deg``) 0–60° in 5°
steps, r0 500 mm, an 80 mm brush, one layer 40 mm deep.

Every case is planned in full with ``cleaning.max_facing_error_deg`` at its maximum (45°) and
the worst facing error of its cycles read from the summary: the tolerance it needs (the C path
does not depend on the tolerance, only whether it is accepted). A cell shows ``0`` where the
plum plans at the default (exact facing at the waypoints, ≤ 1° between them), the tolerance in
degrees otherwise, ``>45`` where even the largest tolerance is not enough, ``N`` where 120
waypoints leave the path farther than 1 mm from the wall (more waypoints would plan it), and
``reach`` where the brush cannot reach the valleys (its radius is larger than their concave
radius).

    python3 bench/bench_facing.py [--tolerance 12] [--jobs 2]

Prints markdown (pasted into docs/benchmarks.md).
"""
from __future__ import annotations

import argparse
import math
import sys
import time
from multiprocessing import Pool
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

PETALS = range(3, 13)
AMPLITUDES_PCT = (4, 8, 12)
PHASES = range(0, 61, 5)
R0 = 500.0
_MACHINE = None


def need(case: tuple[int, int, int]) -> str:
    """The cell of one case: "0", the tolerance needed [deg], or why it does not plan."""
    global _MACHINE
    from app.config.settings import load_settings
    from app.planning.errors import InfeasiblePlan
    from app.planning.plan import make_plan
    from app.schemas import PlanRequest

    if _MACHINE is None:
        _MACHINE = load_settings(ROOT / "configs" / "gantry.toml").to_machine()
    petals, pct, phase = case
    req = {"mold": {"shape": "plum_blossom", "petals": petals, "r0_mm": R0,
                    "amplitude_mm": R0 * pct / 100, "phase_deg": phase, "height_mm": 80,
                    "center_mm": [1000, 900], "rim_z_mm": 500},
           "cleaning": {"brush_diameter_mm": 80, "layer_pitch_mm": 60,
                        "max_facing_error_deg": 45}}
    try:
        plan = make_plan(PlanRequest.model_validate(req).to_job(), _MACHINE)
    except InfeasiblePlan as exc:
        return {"cleaning.brush_diameter_mm": "reach", "cleaning.waypoints_per_layer": "N",
                "axes.c": ">45"}.get(exc.field, exc.field)
    worst = plan.summary["max_facing_error_deg"]
    return "0" if worst <= 1.0 else f"{math.ceil(worst * 10 - 1e-9) / 10:.1f}"


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tolerance", type=float, default=12.0,
                    help="count the cases that plan with this max_facing_error_deg")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    cases = [(p, a, ph) for p in PETALS for a in AMPLITUDES_PCT for ph in PHASES]
    t0 = time.perf_counter()
    with Pool(args.jobs) as pool:
        cells = dict(zip(cases, pool.map(need, cases)))
    print("| petals | amplitude | " + " | ".join(f"{ph}°" for ph in PHASES) + " |")
    print("|---|---|" + "---|" * len(PHASES))
    for p in PETALS:
        for a in AMPLITUDES_PCT:
            print(f"| {p} | {a} % | " + " | ".join(cells[(p, a, ph)] for ph in PHASES) + " |")
    values = list(cells.values())
    exact = values.count("0")
    numeric = [float(v) for v in values if v.replace(".", "").isdigit()]
    within = sum(v <= args.tolerance for v in numeric)
    print(f"\n{len(cases)} cases: {exact} plan at the default (exact facing), "
          f"{within} with max_facing_error_deg = {args.tolerance:g} "
          f"({within - exact} of them thanks to it), {len(numeric) - within} need more "
          f"(at most {max(numeric):.1f}°), {len(values) - len(numeric)} do not plan for another "
          f"reason; {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
