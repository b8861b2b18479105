"""Config errors name the key the user wrote; ``drives-sim`` fails in one line.
Through the installed ``moldclean`` console script."""
from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

from app.config.settings import EMBEDDED_DEFAULT

SCRIPT = Path(sys.executable).with_name("moldclean")


def _run(*args, timeout_s=60):
    return subprocess.run([str(SCRIPT), *args], capture_output=True, text=True,
                          timeout=timeout_s)


@pytest.mark.parametrize("pattern, repl, key", [
    (r"(?m)^cycle_ms = [0-9.]+", "cycle_ms = 0.001", "machine.cycle_ms"),
    (r"(?m)^cycle_ms = [0-9.]+", "cycle_ms = 0.55", "machine.cycle_ms"),
    (r"(?m)^bitrate = [0-9_]+", "bitrate = 10000", "bus.bitrate"),
])
def test_config_errors_name_the_key_the_user_wrote(tmp_path, pattern, repl, key):
    text, n = re.subn(pattern, repl, EMBEDDED_DEFAULT.read_text())
    assert n == 1
    machine = tmp_path / "machine.toml"
    machine.write_text(text)
    proc = _run("serve", "--machine", str(machine), "--data-dir", str(tmp_path / "d"))
    assert proc.returncode == 2, proc.stderr
    [line] = proc.stderr.strip().splitlines()
    assert f"{machine}: {key}:" in line, line
    assert "cycle_s" not in line, line


@pytest.mark.parametrize("args", [
    ["--interface", "socketcan", "--channel", "moldclean-nosuch0"],
    ["--interface", "no-such-interface", "--channel", "x"],
])
def test_drives_sim_without_a_usable_bus_is_one_line(args):
    proc = _run("drives-sim", *args)
    assert proc.returncode == 4, proc.stderr
    [line] = proc.stderr.strip().splitlines()
    assert "cannot open the bus" in line and args[1] in line, line


@pytest.mark.parametrize("nodes", ["0,300", "a,b", "1,1", ""])
def test_drives_sim_bad_nodes_exit_2(nodes):
    proc = _run("drives-sim", "--interface", "virtual", "--channel", "x", "--nodes", nodes)
    assert proc.returncode == 2, proc.stderr
    [line] = proc.stderr.strip().splitlines()
    assert "--nodes" in line, line


def _request(tmp_path) -> Path:
    from tests.planning.plan_fixtures import request_body

    req = tmp_path / "req.json"
    req.write_text(json.dumps(request_body("round")))
    return req


def test_a_reader_that_leaves_early_is_no_error(tmp_path):
    req = _request(tmp_path)
    proc = subprocess.Popen([str(SCRIPT), "plan", str(req), "--out", str(tmp_path / "p")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # `… | true`: nobody reads what it prints
    err = proc.stderr.read().decode()
    assert proc.wait(120) == 0, err
    assert "internal error" not in err and "BrokenPipe" not in err, err


def test_out_that_is_a_symbolic_link_writes_where_it_points(tmp_path):
    target = tmp_path / "plans" / "today"
    target.mkdir(parents=True)
    link = tmp_path / "latest"
    link.symlink_to(target)
    done = _run("plan", str(_request(tmp_path)), "--out", str(link), timeout_s=120)
    assert done.returncode == 0, done.stderr
    assert link.is_symlink() and link.resolve() == target.resolve()
    assert (target / "summary.json").is_file()


def test_a_plan_directory_cannot_point_outside_itself(tmp_path):
    req = _request(tmp_path)
    assert _run("plan", str(req), "--out", str(tmp_path / "p"), timeout_s=120).returncode == 0
    summary = tmp_path / "p" / "summary.json"
    s = json.loads(summary.read_text())
    s["trajectory_file"] = "../../../../../../etc/passwd"
    summary.write_text(json.dumps(s))
    done = _run("run", str(tmp_path / "p"), timeout_s=60)
    assert done.returncode == 2, done.stderr
    assert "trajectory_file must be" in done.stderr and "root:" not in done.stderr


@pytest.mark.parametrize("device", ["/dev/zero", "/dev/null"])
def test_a_device_is_not_a_request(tmp_path, device):
    done = _run("plan", device, "--out", str(tmp_path / "p"), timeout_s=30)
    assert done.returncode == 2, done.stderr
    assert "not a regular file" in done.stderr


def test_a_waypoints_file_that_is_a_device_is_refused(tmp_path):
    assert _run("plan", str(_request(tmp_path)), "--out", str(tmp_path / "p"),
                timeout_s=120).returncode == 0
    (tmp_path / "p" / "waypoints.csv").unlink()
    (tmp_path / "p" / "waypoints.csv").symlink_to("/dev/zero")
    done = _run("run", str(tmp_path / "p"), timeout_s=30)
    assert done.returncode == 2 and "not a regular file" in done.stderr, done.stderr
