"""Config errors name the key the user wrote; ``drives-sim`` fails in one line.
Through the installed ``moldclean`` console script."""
from __future__ import annotations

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
