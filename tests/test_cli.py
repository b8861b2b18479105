"""``moldclean plan``: the files of the contract, exit codes with a one-line reason, and
nothing half-written in --out on failure."""
from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from app.cli import Exit, main
from app.config.settings import load_settings
from app.storage.planfiles import TRAJECTORY_COLUMNS, WAYPOINT_COLUMNS, load_plan
from tests.planning.plan_fixtures import request_body


@pytest.fixture
def machine_toml(tmp_path):
    from app.config.settings import CONFIG_DIR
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
    assert main(["plan", str(req), "--machine", str(machine_toml), "--out", str(out)]) == Exit.OK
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
    stored = load_plan(out, load_settings(machine_toml).to_machine())
    # pulses come from the full-precision q; the CSV keeps 6 decimals (1 nm, 1e-6 deg)
    assert np.abs(stored.pulses - stored.q * [1000, 1000, 1000, 100]).max() <= 0.5 + 1e-3


def test_npz_format_round_trips(tmp_path, machine_toml):
    req = _write(tmp_path, request_body("round"))
    a, b = tmp_path / "a", tmp_path / "b"
    assert main(["plan", str(req), "--machine", str(machine_toml), "--out", str(a)]) == 0
    assert main(["plan", str(req), "--machine", str(machine_toml), "--out", str(b),
                 "--format", "npz"]) == 0
    machine = load_settings(machine_toml).to_machine()
    pa, pb = load_plan(a, machine), load_plan(b, machine)
    assert (b / "trajectory.npz").exists() and not (b / "trajectory.csv").exists()
    assert np.array_equal(pa.pulses, pb.pulses) and np.array_equal(pa.phase, pb.phase)
    assert np.allclose(pa.q, pb.q, atol=5e-7)


@pytest.mark.parametrize("mutate,code,field", [
    (lambda b: b["mold"].update(r0_mm=-5), Exit.INVALID, "mold.r0_mm"),
    (lambda b: b["mold"].update(shape="hexagon"), Exit.INVALID, "mold.shape"),
    (lambda b: b["cleaning"].update(interpolation="spline"), Exit.INVALID,
     "cleaning.interpolation"),
    (lambda b: b["cleaning"].update(brush_diameter_mm=700), Exit.INFEASIBLE,
     "cleaning.brush_diameter_mm"),
    (lambda b: b["mold"].update(center_mm=[50, 900]), Exit.INFEASIBLE, "mold.center_mm"),
    (lambda b: b["cleaning"].update(layer_pitch_mm=500), Exit.INVALID,
     "cleaning.layer_pitch_mm"),
])
def test_bad_input_exits_nonzero_with_one_line_and_writes_nothing(tmp_path, machine_toml,
                                                                  capsys, mutate, code, field):
    body = request_body("round")
    mutate(body)
    out = tmp_path / "out"                       # a previous result: must stay as it is
    good = _write(tmp_path, request_body("round"), "good.json")
    assert main(["plan", str(good), "--machine", str(machine_toml), "--out", str(out)]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    capsys.readouterr()
    req = _write(tmp_path, body)
    rc = main(["plan", str(req), "--machine", str(machine_toml), "--out", str(out)])
    err = capsys.readouterr().err.strip()
    assert rc == code
    assert len(err.splitlines()) == 1 and field in err
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["good.json", "machine.toml", "out",
                                                           "req.json"]


def test_bad_machine_config_is_named(tmp_path, machine_toml, capsys):
    bad = tmp_path / "bad.toml"
    bad.write_text(machine_toml.read_text().replace("v_max = 250.0", "v_max = -1.0", 1))
    req = _write(tmp_path, request_body("round"))
    rc = main(["plan", str(req), "--machine", str(bad), "--out", str(tmp_path / "o")])
    assert rc == Exit.INVALID
    assert "axes.x.v_max" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_unreadable_request(tmp_path, capsys):
    rc = main(["plan", str(tmp_path / "missing.json"), "--out", str(tmp_path / "o")])
    assert rc == Exit.INVALID and "cannot read request" in capsys.readouterr().err
    p = tmp_path / "broken.json"
    p.write_text("{not json")
    assert main(["plan", str(p), "--out", str(tmp_path / "o")]) == Exit.INVALID
