"""The command line (docs/cli.md) on real SocketCAN, as a user runs it: ``moldclean drives-sim`` in
one process, ``moldclean plan`` and ``moldclean run`` (the installed console script) against a
machine file on the test's own vcan. What the drives applied (the simulator's trace) equals the
planned pulses, cycle by cycle, after the connecting move.

UML is slow (≈ 20 µs a syscall) and shares one vCPU between the simulator, the host and pytest:
a 20 ms cycle with relaxed stop rules and the waiting time-outs the guest's measured stalls call
for (tests/hil/guest.py), as in the other HIL scenarios that are not about the rules themselves;
each rule is tested by its own scenario. The simulator's thread and the host's cycle thread run
SCHED_FIFO (``drives-sim --sched-fifo``, ``bus.sched_fifo``), so that the host's imports and
pytest cannot starve them.
"""
from __future__ import annotations

import csv
import json
import re
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

from tests.hil.guest import SIM_PRIORITY, TIMING

REPO = Path(__file__).resolve().parents[2]
SCRIPT = Path(sys.executable).with_name("moldclean")
REQUEST = {"mold": {"shape": "round", "r0_mm": 200, "height_mm": 80, "taper_mm": 0,
                    "center_mm": [1000, 900], "rim_z_mm": 500},
           "cleaning": {"brush_diameter_mm": 80, "layer_pitch_mm": 60,
                        "interpolation": "improved_bspline", "waypoints_per_layer": 24,
                        "feed_mm_s": 400}}


def machine_file(tmp_path: Path, channel: str) -> Path:
    text = (REPO / "configs" / "gantry.toml").read_text()
    for key, value in {"cycle_ms": "20.0", "channel": f'"{channel}"',
                       "heartbeat_timeout_ms": str(max(1000, TIMING.heartbeat_timeout_ms)),
                       "drive_heartbeat_ms": "100", "sched_fifo": str(TIMING.fifo).lower(),
                       "max_consecutive_misses": "30", "tpdo_timeout_cycles": "30",
                       "sdo_timeout_ms": str(round(TIMING.sdo_timeout_s * 1000)),
                       "state_step_timeout_ms": str(round(TIMING.step_timeout_s * 1000)),
                       "boot_timeout_ms": str(round(TIMING.boot_timeout_s * 1000))}.items():
        text, n = re.subn(rf"(?m)^{key} = [^#\n]+", f"{key} = {value} ", text)
        assert n == 1, key
    # a TPDO answered several cycles late is compared with a newer target by the host
    text, n = re.subn(r"(?m)^(homing_method = .*)$", r"\1\nfollowing_error_window = 200000", text)
    assert n == 4
    path = tmp_path / "machine.toml"
    path.write_text(text)
    return path


def moldclean(*args, cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    return subprocess.run([str(SCRIPT), *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout, stdin=subprocess.DEVNULL)


def planned_pulses(plan_dir: Path) -> np.ndarray:
    with open(plan_dir / "trajectory.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    return np.array([[int(r[f"{a}_pulses"]) for a in "xyzc"] for r in rows], dtype=np.int64)


def test_drives_sim_plus_plan_and_run_streams_exactly_the_plan(private_vcan, tmp_path):
    channel = private_vcan.channel
    machine = machine_file(tmp_path, channel)
    (tmp_path / "req.json").write_text(json.dumps(REQUEST))
    planned = moldclean("plan", "req.json", "--machine", machine, "--out", "plan", cwd=tmp_path)
    assert planned.returncode == 0, planned.stderr
    sim = subprocess.Popen([str(SCRIPT), "drives-sim", "--interface", "socketcan", "--channel",
                            channel, "--nodes", "1,2,3,4", "--trace", "trace.csv",
                            "--sync-loss-periods", "30",
                            *(["--sched-fifo", str(SIM_PRIORITY)] if TIMING.fifo else [])],
                           cwd=tmp_path, text=True,
                           stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                           stderr=subprocess.STDOUT)
    try:
        first = sim.stdout.readline()            # blocks until the simulator is on the bus
        assert first.startswith("drives-sim: nodes [1, 2, 3, 4]"), first
        ran = moldclean("run", "plan", "--machine", machine, cwd=tmp_path)
        assert ran.returncode == 0, ran.stderr
        assert "moldclean: completed 1 layers" in ran.stderr
    finally:
        sim.send_signal(signal.SIGTERM)
        out, _ = sim.communicate(timeout=60)
    assert sim.returncode == 0 and "SYNC rows written" in out, out
    with open(tmp_path / "trace.csv", newline="") as fh:
        rows = list(csv.reader(fh))
    assert rows[0] == ["sync", "t_s", "target_1", "target_2", "target_3", "target_4"]
    applied = np.array([[int(v) if v else 0 for v in r[2:]] for r in rows[1:]], dtype=np.int64)
    plan = planned_pulses(tmp_path / "plan")
    # the plan appears whole and in order, one row per SYNC, after the connecting move
    starts = [i for i in range(len(applied) - len(plan) + 1)
              if np.array_equal(applied[i:i + len(plan)], plan)]
    assert starts, (f"the planned {len(plan)} rows do not appear in the {len(applied)} traced "
                    "SYNC rows")
