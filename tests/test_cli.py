"""``moldclean plan``: the files of the contract, exit codes with a one-line reason, and
nothing half-written in --out on failure."""
from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from app.cli import EXIT_INFEASIBLE, EXIT_INVALID, EXIT_OK, main
from app.planfiles import TRAJECTORY_COLUMNS, WAYPOINT_COLUMNS, read_plan_dir

from tests.planning.plan_fixtures import request_body


@pytest.fixture
def machine_toml(tmp_path):
    from app.settings import CONFIG_DIR
    text = re.sub(r"(?m)^cycle_ms = [0-9.]+", "cycle_ms = 4.0",
                  (CONFIG_DIR / "simulator.toml").read_text())
    p = tmp_path / "machine.toml"
    p.write_text(text)
    return p


def _write(tmp_path, body, name="req.json"):
    p = tmp_path / name
    p.write_text(json.dumps(body))
    return p


def test_plan_writes_the_contract_files(tmp_path, machine_toml, capsys):
    req = _write(tmp_path, request_body("plum_blossom"))
    out = tmp_path / "out"
    assert main(["plan", str(req), "--machine", str(machine_toml), "--out", str(out)]) == EXIT_OK
    assert "planned 3 layers" in capsys.readouterr().out
    summary = json.loads((out / "summary.json").read_text())
    with open(out / "trajectory.csv") as fh:
        rows = list(csv.reader(fh))
    assert tuple(rows[0]) == TRAJECTORY_COLUMNS
    assert len(rows) - 1 == summary["n_cycles"]
    assert {r[2] for r in rows[1:]} == {"approach", "contour", "step", "retract"}
    assert all(len(r[4].split(".")[1]) >= 6 for r in rows[1:50])        # ≥ 6 decimals
    with open(out / "waypoints.csv") as fh:
        wp = list(csv.reader(fh))
    assert tuple(wp[0]) == WAYPOINT_COLUMNS and len(wp) - 1 == 3 * 48
    for key in ("duration_s", "n_layers", "max_v", "max_a", "max_j", "max_deviation_mm",
                "warnings", "layers"):
        assert key in summary
    for key in ("duration_s", "path_length_mm", "waypoints", "max_v", "max_a", "max_j",
                "max_deviation_mm"):
        assert key in summary["layers"][0]
    stored = read_plan_dir(out)
    # pulses come from the full-precision q; the CSV keeps 6 decimals (1 nm, 1e-6 deg)
    assert np.abs(stored.pulses - stored.q * [1000, 1000, 1000, 100]).max() <= 0.5 + 1e-3


def test_npz_format_round_trips(tmp_path, machine_toml):
    req = _write(tmp_path, request_body("round"))
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["plan", str(req), "--machine", str(machine_toml), "--out", str(a)]) == 0
    assert main(["plan", str(req), "--machine", str(machine_toml), "--out", str(b),
                 "--format", "npz"]) == 0
    pa, pb = read_plan_dir(a), read_plan_dir(b)
    assert (b / "trajectory.npz").exists() and not (b / "trajectory.csv").exists()
    assert np.array_equal(pa.pulses, pb.pulses) and np.array_equal(pa.phase, pb.phase)
    assert np.allclose(pa.q, pb.q, atol=5e-7)


@pytest.mark.parametrize("mutate,code,field", [
    (lambda b: b["mold"].update(r0_mm=-5), EXIT_INVALID, "mold.r0_mm"),
    (lambda b: b["mold"].update(shape="hexagon"), EXIT_INVALID, "mold.shape"),
    (lambda b: b["cleaning"].update(interpolation="spline"), EXIT_INVALID,
     "cleaning.interpolation"),
    (lambda b: b["cleaning"].update(brush_diameter_mm=700), EXIT_INFEASIBLE,
     "cleaning.brush_diameter_mm"),
    (lambda b: b["mold"].update(center_mm=[50, 900]), EXIT_INFEASIBLE, "mold.center_mm"),
    (lambda b: b["cleaning"].update(layer_pitch_mm=500), EXIT_INVALID,
     "cleaning.layer_pitch_mm"),
])
def test_bad_input_exits_nonzero_with_one_line_and_writes_nothing(tmp_path, machine_toml,
                                                                  capsys, mutate, code, field):
    body = request_body("round")
    mutate(body)
    req = _write(tmp_path, body)
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("previous result")
    rc = main(["plan", str(req), "--machine", str(machine_toml), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == code
    assert len(err.splitlines()) == 1 and field in err
    assert sorted(p.name for p in out.iterdir()) == ["keep.txt"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["machine.toml", "out", "req.json"]


def test_bad_machine_config_is_named(tmp_path, machine_toml, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(machine_toml.read_text().replace("v_max = 250.0", "v_max = -1.0", 1))
    req = _write(tmp_path, request_body("round"))
    rc = main(["plan", str(req), "--machine", str(bad), "--out", str(tmp_path / "o")])
    assert rc == EXIT_INVALID
    assert "axes.x.v_max" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_unreadable_request(tmp_path, capsys):
    rc = main(["plan", str(tmp_path / "missing.json"), "--out", str(tmp_path / "o")])
    assert rc == EXIT_INVALID and "cannot read request" in capsys.readouterr().err
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    assert main(["plan", str(p), "--out", str(tmp_path / "o")]) == EXIT_INVALID
