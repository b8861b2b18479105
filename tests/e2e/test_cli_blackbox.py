"""The command line of docs/cli.md, run as a user runs it: the installed ``moldclean``
script in a working directory of its own, judged by exit code, stdout/stderr and the files.
(``drives-sim`` + ``run`` on vcan0: tests/hil/test_cli_hil.py; ``serve``: test_readme_tour.py.)
"""
from __future__ import annotations

import csv
import json

import pytest

from .conftest import ROOT

# a small round mold: 2 layers, ≈ 22 s of motion at the embedded default's 4 ms
SMALL = {"mold": {"shape": "round", "r0_mm": 200, "height_mm": 100, "taper_mm": 0,
                  "center_mm": [1000, 900], "rim_z_mm": 500},
         "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                      "depths_mm": None, "interpolation": "improved_bspline",
                      "waypoints_per_layer": 48, "tolerance_mm": None, "feed_mm_s": 400,
                      "direction": "alternate"}}
TRAJECTORY = ("cycle,t_s,phase,layer,x_mm,y_mm,z_mm,c_deg,x_pulses,y_pulses,z_pulses,"
              "c_pulses")


def write_request(path, body=SMALL, **changes):
    body = json.loads(json.dumps(body))
    for key, value in changes.items():
        section, _, field = key.partition("__")
        body[section][field] = value
    path.write_text(json.dumps(body))
    return path


def one_error_line(proc) -> str:
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("moldclean: error: "), proc.stderr
    assert "Traceback" not in proc.stderr
    return lines[0]


def leftovers(folder) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if ".tmp-" in p.name or ".old-" in p.name)


def test_plan_then_run_completes_on_the_embedded_default(moldclean, tmp_path):
    write_request(tmp_path / "req.json")
    planned = moldclean("plan", "req.json", "--out", "plan")
    assert planned.returncode == 0, planned.stderr
    assert planned.stdout.startswith("planned 2 layers, ") and "cycles of 4 ms" in planned.stdout
    summary = json.loads((tmp_path / "plan" / "summary.json").read_text())
    with open(tmp_path / "plan" / "trajectory.csv") as fh:
        assert fh.readline().strip() == TRAJECTORY
        assert sum(1 for _ in fh) == summary["n_cycles"]
    with open(tmp_path / "plan" / "waypoints.csv") as fh:
        assert next(csv.reader(fh)) == ["layer", "index", "x_mm", "y_mm", "z_mm"]
    ran = moldclean("run", "plan", timeout=600)
    assert ran.returncode == 0, ran.stderr
    assert "moldclean: completed 2 layers" in ran.stderr
    assert "job completed: all layers done" in ran.stderr


def test_npz_plan_runs_too(moldclean, tmp_path):
    write_request(tmp_path / "req.json", cleaning__layer_pitch_mm=80, mold__height_mm=80)
    assert moldclean("plan", "req.json", "--out", "big", "--format", "npz").returncode == 0
    assert sorted(p.name for p in (tmp_path / "big").iterdir()) == \
        ["summary.json", "trajectory.npz", "waypoints.csv"]
    ran = moldclean("run", "big", timeout=600)
    assert ran.returncode == 0, ran.stderr


@pytest.mark.parametrize("changes,code,named", [
    ({"mold__r0_mm": -5}, 2, "mold.r0_mm"),
    ({"cleaning__interpolation": "spline"}, 2, "cleaning.interpolation"),
    ({"cleaning__layer_pitch_mm": 500}, 2, "cleaning.layer_pitch_mm"),
    ({"cleaning__brush_diameter_mm": 700}, 3, "cleaning.brush_diameter_mm"),
    ({"mold__center_mm": [50, 900]}, 3, "mold.center_mm"),
])
def test_plan_exit_codes_name_the_field(moldclean, tmp_path, changes, code, named):
    write_request(tmp_path / "req.json", **changes)
    proc = moldclean("plan", "req.json", "--out", "out")
    assert proc.returncode == code
    assert named in one_error_line(proc)
    assert not (tmp_path / "out").exists() and leftovers(tmp_path) == []


def test_usage_and_input_errors(moldclean, tmp_path):
    assert moldclean("--help").returncode == 0
    assert moldclean("plan", "--help").returncode == 0
    assert moldclean("plan", "req.json").returncode == 2            # --out is required
    proc = moldclean("plan", "missing.json", "--out", "o")
    assert proc.returncode == 2 and "cannot read request" in one_error_line(proc)
    (tmp_path / "broken.json").write_text("{not json")
    proc = moldclean("plan", "broken.json", "--out", "o")
    assert proc.returncode == 2 and "not valid JSON" in one_error_line(proc)
    bad = tmp_path / "bad.toml"
    bad.write_text((ROOT / "configs" / "simulator.toml").read_text()
                   .replace("v_max = 250.0", "v_max = -1.0", 1))
    write_request(tmp_path / "req.json")
    proc = moldclean("plan", "req.json", "--machine", "bad.toml", "--out", "o")
    assert proc.returncode == 2 and "axes.x.v_max" in one_error_line(proc)
    assert not (tmp_path / "o").exists()


def test_out_never_destroys_what_it_did_not_write(moldclean, tmp_path):
    write_request(tmp_path / "req.json")
    # a file
    (tmp_path / "notes.txt").write_text("mine")
    proc = moldclean("plan", "req.json", "--out", "notes.txt")
    assert proc.returncode == 2 and "notes.txt" in one_error_line(proc)
    assert (tmp_path / "notes.txt").read_text() == "mine"
    # a directory with the user's files, and the working directory itself
    work = tmp_path / "work"
    (work / "sub").mkdir(parents=True)
    (work / "a.txt").write_text("a")
    (work / "sub" / "b.txt").write_text("b")
    for out in ("work", "."):
        proc = moldclean("plan", "req.json", "--out", out)
        assert proc.returncode == 2 and "--force" in one_error_line(proc)
    assert (work / "a.txt").read_text() == "a" and (work / "sub" / "b.txt").read_text() == "b"
    assert (tmp_path / "req.json").exists()
    # --force writes the plan's files beside the user's, removing nothing
    proc = moldclean("plan", "req.json", "--out", "work", "--force")
    assert proc.returncode == 0, proc.stderr
    assert sorted(p.name for p in work.iterdir()) == \
        ["a.txt", "sub", "summary.json", "trajectory.csv", "waypoints.csv"]
    assert (work / "sub" / "b.txt").read_text() == "b"
    # a plan directory is replaced as a whole; nothing left behind
    assert moldclean("plan", "req.json", "--out", "plan").returncode == 0
    first = (tmp_path / "plan" / "summary.json").read_text()
    write_request(tmp_path / "req.json", cleaning__direction="cw")
    assert moldclean("plan", "req.json", "--out", "plan", "--format", "npz").returncode == 0
    assert sorted(p.name for p in (tmp_path / "plan").iterdir()) == \
        ["summary.json", "trajectory.npz", "waypoints.csv"]
    assert (tmp_path / "plan" / "summary.json").read_text() != first
    # --force over a file replaces it with the plan directory
    assert moldclean("plan", "req.json", "--out", "notes.txt", "--force").returncode == 0
    assert (tmp_path / "notes.txt" / "summary.json").is_file()
    assert leftovers(tmp_path) == [] and leftovers(work) == []


def test_unwritable_out_is_one_line(moldclean, tmp_path):
    write_request(tmp_path / "req.json")
    proc = moldclean("plan", "req.json", "--out", "/proc/moldclean-plan")
    assert proc.returncode == 2
    assert "/proc/moldclean-plan" in one_error_line(proc)


def test_run_refuses_what_is_not_a_plan_for_this_machine(moldclean, tmp_path):
    (tmp_path / "empty").mkdir()
    proc = moldclean("run", "empty")
    assert proc.returncode == 2 and "summary.json" in one_error_line(proc)
    write_request(tmp_path / "req.json")
    gantry = ROOT / "configs" / "gantry.toml"
    assert moldclean("plan", "req.json", "--machine", gantry, "--out", "g").returncode == 0
    proc = moldclean("run", "g")                       # embedded default: 4 ms, not 2 ms
    assert proc.returncode == 2 and "plan it again" in one_error_line(proc)


def test_unbounded_work_is_refused_before_it_starts(moldclean, tmp_path):
    """The service's work limits bound ``moldclean plan`` too: 6 GB in 29 s before."""
    write_request(tmp_path / "req.json", cleaning__feed_mm_s=1, cleaning__layer_pitch_mm=0.5,
                  mold__height_mm=1800)
    proc = moldclean("plan", "req.json", "--out", "out", timeout=60)
    assert proc.returncode == 2
    line = one_error_line(proc)
    assert "service.max_job_duration_s" in line and "cleaning." in line
    assert not (tmp_path / "out").exists() and leftovers(tmp_path) == []
