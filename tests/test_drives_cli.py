"""``moldclean drives scan`` / ``drives check``: verdicts against the machine file, exit codes,
and the installed script on the embedded default (simulated drives in its own process)."""
from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import time
import uuid
from pathlib import Path

import pytest
from polling import until

from app.hardware.commission import FAULT, MISMATCH, MISSING, OK, UNEXPECTED, check_drives, judge
from drivers.config import AxisDriveConfig, BusConfig
from drivers.scan import BusProbe, scan
from drivers.sim import SimulatedDrives
from drivers.system import DriveSystem
from drivers.transport.virtual_io import open_can

SCRIPT = Path(sys.executable).parent / "moldclean"


def config(channel: str, nodes=(1, 2, 3, 4), **axis_kw) -> BusConfig:
    axes = tuple(AxisDriveConfig(name, n, max_step=400, v_max=100_000.0, a_max=2_000_000.0,
                                 following_error_window=2000, following_error_timeout_ms=20,
                                 quick_stop_decel=5_000_000, homing_method=35,
                                 **axis_kw.get(name, {}))
                 for name, n in zip("xyzc", nodes))
    return BusConfig(interface="virtual", channel=channel, bitrate=1_000_000, cycle_s=0.004,
                     axes=axes, max_consecutive_misses=50, heartbeat_timeout_ms=500)


@pytest.fixture(autouse=True)
def no_thread_left():
    """Probe, simulator and cycle threads are all closed by the end of each test."""
    import threading

    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 3.0
    while True:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra or time.monotonic() > deadline:
            break
        extra[0].join(0.05)
    assert not extra, f"threads left running: {[t.name for t in extra]}"


@pytest.fixture
def channel() -> str:
    return f"mc-drives-cli-{uuid.uuid4().hex[:12]}"


def scan_judged(cfg: BusConfig, sim: SimulatedDrives, heard=()):
    bus = open_can("virtual", cfg.channel)
    try:
        with BusProbe(bus) as probe:
            until(lambda: set(heard) <= set(probe.heard()), 10, f"nodes {heard} heard", every_s=0.01)
            return {v.node_id: v for v in judge(scan(probe, cfg.node_ids, 0), cfg)}
    finally:
        bus.shutdown()


def test_verdicts_against_the_machine_file(channel):
    # nodes 1..3 and 5 on the bus; the machine file wants 1..4; 127 is the host's id
    cfg = config(channel, c={"mode": "ip"})
    with SimulatedDrives(("virtual", channel), (1, 2, 3, 5, 127)) as sim:
        sim.node(2).od[(0x1000, 0)][1] = 0x00020191                      # not CiA 402
        sim.node(3).od[(0x6502, 0)][1] = 0x00000041                      # PP + IP: no CSP, no HM
        v = scan_judged(cfg, sim, heard=(1, 2, 3, 5, 127))
    assert v[1].verdict == OK and v[1].axis == "x" and v[1].reasons == ()
    assert v[2].verdict == MISMATCH and "not CiA 402" in v[2].reasons[0]
    assert v[3].verdict == MISMATCH
    assert any("lacks csp, needed for axes.z.mode = 'csp'" in r for r in v[3].reasons)
    assert any("lacks hm" in r for r in v[3].reasons)
    assert v[4].verdict == MISSING and "axis c expects a drive at node 4" in v[4].reasons[0]
    assert v[5].verdict == UNEXPECTED and v[5].axis is None
    assert v[127].verdict == MISMATCH and "host_node_id" in v[127].reasons[0]


def test_a_drive_with_an_error_is_a_fault(channel):
    cfg = config(channel)
    with SimulatedDrives(("virtual", channel), (1, 2, 3, 4)) as sim:
        sim.raise_emcy(4, 0x2310)
        until(lambda: sim.node(4).od[(0x1001, 0)][1], 5, "the error register set", every_s=0.01)
        v = scan_judged(cfg, sim)
    assert [v[n].verdict for n in (1, 2, 3)] == [OK] * 3
    assert v[4].verdict == FAULT and "error register 0x03" in v[4].reasons[0]


def test_check_walks_enable_and_disable_without_moving(channel):
    cfg = config(channel)
    start = {1: 1000, 2: -2000, 3: 0, 4: 12345}
    with SimulatedDrives(("virtual", channel), (1, 2, 3, 4), positions=start,
                         sync_loss_periods=55) as sim, DriveSystem(cfg) as ds:
        result = check_drives(ds, cfg)
        assert result.ok, result.steps
        assert [s.name for s in result.steps] == ["commission", "enable", "hold", "disable"]
        assert {w[0] for w in result.writes} == {1, 2, 3, 4}
        assert all(d["state"] != "operation_enabled" for d in result.drives)
        assert {d["node_id"]: d["position"] for d in result.drives} == start
        assert all(r[2:] == tuple(start.values()) for r in sim.trace())  # never a new target


def test_check_stops_at_the_failing_step_and_names_the_node(channel):
    from drivers.protocol.cia402 import State

    cfg = config(channel)
    with SimulatedDrives(("virtual", channel), (1, 2, 3, 4), sync_loss_periods=55) as sim, \
            DriveSystem(cfg) as ds:
        sim.refuse_transition(3, State.READY_TO_SWITCH_ON)
        result = check_drives(ds, cfg, timeout_s=2.0)
    steps = {s.name: s for s in result.steps}
    assert steps["commission"].ok and steps["enable"].ok is False
    assert "node 3" in steps["enable"].detail
    assert steps["hold"].ok is None and steps["disable"].ok is None and not result.ok


# --- the installed script, as an integrator runs it ----------------------------------------

def run(*args: str, timeout: float = 120) -> subprocess.CompletedProcess:
    assert SCRIPT.exists(), f"{SCRIPT} missing: pip install -e . into this interpreter's venv"
    return subprocess.run([str(SCRIPT), *args], capture_output=True, text=True, timeout=timeout)


def test_scan_on_the_embedded_default():
    p = run("drives", "scan")
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.count(": OK") == 4 and "scan: 4 of 4 drive(s) match" in p.stdout
    p = run("drives", "scan", "--json", "--listen-s", "0.5")
    assert p.returncode == 0, p.stderr
    doc = json.loads(p.stdout)
    assert doc["ok"] and doc["interface"] == "virtual"
    assert [(n["node_id"], n["axis"], n["verdict"]) for n in doc["nodes"]] == [
        (1, "x", "ok"), (2, "y", "ok"), (3, "z", "ok"), (4, "c", "ok")]
    assert all(n["device_type"] == 0x20192 and n["supported_modes"] & 0x80 for n in doc["nodes"])


def test_check_on_the_embedded_default():
    p = run("drives", "check")
    assert p.returncode == 0, p.stdout + p.stderr
    for step in ("commission", "enable", "hold", "disable"):
        assert re.search(rf"^{step}\s+ok", p.stdout, re.M), p.stdout
    assert re.search(r"^cycle core: native \(_cyclecore", p.stdout, re.M), p.stdout
    doc = json.loads(run("drives", "check", "--json").stdout)
    assert doc["ok"] and len({w["node_id"] for w in doc["writes"]}) == 4
    assert doc["cycle_core"].startswith("native (")


def test_check_names_the_python_cycle_and_why():
    p = subprocess.run([str(SCRIPT), "drives", "check"], capture_output=True, text=True,
                       timeout=120, env={**os.environ, "MOLDCLEAN_NATIVE": "0"})
    assert p.returncode == 0, p.stdout + p.stderr
    assert "cycle core: python (disabled by MOLDCLEAN_NATIVE=0)" in p.stdout, p.stdout


def test_invalid_input_is_exit_2(tmp_path):
    bad = tmp_path / "machine.toml"
    from app.config.settings import CONFIG_DIR
    bad.write_text((CONFIG_DIR / "simulator.toml").read_text().replace(
        "node_id = 2", "node_id = 1", 1))
    for cmd in ("scan", "check"):
        p = run("drives", cmd, "--machine", str(bad))
        assert p.returncode == 2 and "node_id" in p.stderr and p.stdout == "", p.stderr
    p = run("drives", "scan", "--listen-s", "0")
    assert p.returncode == 2 and "--listen-s" in p.stderr


def test_a_bus_that_cannot_be_opened_is_exit_4(tmp_path):
    from app.config.settings import CONFIG_DIR
    m = tmp_path / "machine.toml"
    m.write_text((CONFIG_DIR / "gantry.toml").read_text().replace(
        'channel = "can0"', 'channel = "mcnosuch0"'))
    p = run("drives", "scan", "--machine", str(m), "--listen-s", "0.1")
    assert p.returncode == 4 and "mcnosuch0" in p.stderr, p.stdout + p.stderr
