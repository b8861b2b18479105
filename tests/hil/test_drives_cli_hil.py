"""``moldclean drives scan`` and ``drives check`` on real SocketCAN: the installed script in one
process, ``moldclean drives-sim`` in another, on a vcan of the test's own."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from pathlib import Path

from app.config.settings import CONFIG_DIR
from tests.hil.drives_hil import START, SimProcess, output_of
from tests.hil.guest import TIMING

SCRIPT = Path(sys.executable).parent / "moldclean"
TOLERANT = {"sync_loss_periods": 30, "rpdo_loss_syncs": 30}  # UML: 40-60 ms SYNC gaps


def machine_file(tmp_path: Path, channel: str) -> Path:
    """configs/gantry.toml on ``channel`` at a 10 ms cycle with the HIL suite's tolerances and
    waiting time-outs (tests/hil/guest.py), the cycle thread SCHED_FIFO."""
    text = (CONFIG_DIR / "gantry.toml").read_text()
    ms = lambda s: str(round(s * 1000))  # noqa: E731
    for old, new in (('channel = "can0"', f'channel = "{channel}"'),
                     ("cycle_ms = 2.0", "cycle_ms = 10.0"),
                     ("heartbeat_timeout_ms = 150",
                      f"heartbeat_timeout_ms = {TIMING.heartbeat_timeout_ms}"),
                     ("sched_fifo = false", f"sched_fifo = {str(TIMING.fifo).lower()}"),
                     ("max_consecutive_misses = 2 ", "max_consecutive_misses = 30 "),
                     ("tpdo_timeout_cycles = 3 ", "tpdo_timeout_cycles = 10 "),
                     ("sdo_timeout_ms = 500", f"sdo_timeout_ms = {ms(TIMING.sdo_timeout_s)}"),
                     ("state_step_timeout_ms = 500",
                      f"state_step_timeout_ms = {ms(TIMING.step_timeout_s)}"),
                     ("boot_timeout_ms = 5000",
                      f"boot_timeout_ms = {ms(TIMING.boot_timeout_s)}")):
        assert old in text, old
        text = text.replace(old, new)
    path = tmp_path / "cell.toml"
    path.write_text(text)
    return path


def run(*args: str) -> subprocess.CompletedProcess:
    assert SCRIPT.exists(), SCRIPT
    return subprocess.run([str(SCRIPT), *args], capture_output=True, text=True, timeout=180)


def test_scan_and_check_against_drives_sim(private_vcan, snippet, tmp_path):
    channel = private_vcan.channel
    machine = str(machine_file(tmp_path, channel))
    sim = SimProcess(snippet, channel, tmp_path / "trace.csv", **TOLERANT)
    p = run("drives", "scan", "--machine", machine, "--json")
    assert p.returncode == 0, p.stdout + p.stderr
    doc = json.loads(p.stdout)
    assert doc["interface"] == "socketcan" and doc["channel"] == channel
    assert [(n["node_id"], n["verdict"], n["nmt_state"]) for n in doc["nodes"]] == [
        (1, "ok", "pre_operational"), (2, "ok", "pre_operational"),
        (3, "ok", "pre_operational"), (4, "ok", "pre_operational")]
    assert all(n["heartbeats"] > 0 for n in doc["nodes"])

    p = run("drives", "check", "--machine", machine)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "check: every drive commissioned, enabled without moving" in p.stdout
    rows = sim.stop()
    # the drives were enabled with target = actual and never got another target
    assert rows and all(r[2:] == tuple(START.values()) for r in rows if None not in r[2:])


def test_scan_names_the_missing_drive(private_vcan, snippet, tmp_path):
    channel = private_vcan.channel
    machine = str(machine_file(tmp_path, channel))
    sim = SimProcess(snippet, channel, tmp_path / "trace.csv", nodes="1,2,3",
                     positions="1:1000,2:-2000,3:0", **TOLERANT)
    try:
        p = run("drives", "scan", "--machine", machine, "--listen-s", "0.5")
        assert p.returncode == 4, p.stdout + p.stderr
        assert "node 4 (axis c): MISSING" in p.stdout
        assert "axis c expects a drive at node 4: no SDO answer" in p.stdout
        assert "scan: 3 of 4 drive(s) match; 1 need attention" in p.stdout
    finally:
        os.kill(sim.proc.pid, signal.SIGTERM)
        assert sim.proc.wait(30) == 0, output_of(sim.proc)
