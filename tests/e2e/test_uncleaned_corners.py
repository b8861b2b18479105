"""A brush too large for a rounded rectangle's corners, planned with ``allow_uncleaned``, checked
from the written stream against the wall's own formula (:mod:`tests.e2e.request_matrix`'s dense
polyline and its independent kinematics), knowing nothing of how the corners were cut:

* the brush centre is nowhere nearer the wall than the brush-centre offset, less the path's
  deviation bound (the brush presses no deeper than the press);
* it touches every wall point outside the corner boxes the closed form gives (a circle of
  radius offset + fillet in each corner), and none well inside them;
* where it cleans (its nearest wall point outside the corner boxes) it faces the wall normal
  within the bound (inside a box C turns from one side's normal to the other's, and a brush
  that grazes the box's wall near its edge may face it a degree or two off);
* the summary's uncleaned area per layer is that wall length times the layer's own band.
"""
from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial import cKDTree

from .request_matrix import Machine, _read, body, plan_case, wall_polyline

BRUSH, PITCH, HEIGHT = 260.0, 200.0, 600.0


@pytest.fixture(scope="module")
def gantry():
    from app.config.settings import load_settings

    from .request_matrix import GANTRY

    return load_settings(GANTRY).to_machine()


def _rectangle(method: str, allow: bool | None) -> dict:
    req = body("rounded_rectangle", method, "alternate")
    req["mold"].update(width_mm=800, depth_mm=600, corner_radius_mm=100, height_mm=HEIGHT,
                       taper_mm=0.0)
    req["cleaning"].update(brush_diameter_mm=BRUSH, layer_pitch_mm=PITCH,
                           waypoints_per_layer=120, tolerance_mm=None)
    if allow is not None:
        req["cleaning"]["allow_uncleaned"] = allow
    return req


def test_the_refusal_names_the_option_and_the_option_plans(gantry, tmp_path):
    refused = plan_case("refused", _rectangle("improved_bspline", None), gantry, tmp_path / "a")
    assert not refused.planned and refused.field == "cleaning.brush_diameter_mm"
    assert "cleaning.allow_uncleaned = true" in refused.reason
    assert not plan_case("off", _rectangle("improved_bspline", False), gantry,
                         tmp_path / "b").planned


@pytest.mark.parametrize("method", ["improved_bspline", "c2_spline", "linear"])
def test_the_brush_goes_round_the_corners_and_leaves_only_them(gantry, tmp_path, method):
    from app.planning.corners import fillet_mm
    from app.planning.plan import make_plan
    from app.schemas import PlanRequest
    from app.storage.planfiles import save_plan

    req = _rectangle(method, True)
    plan = make_plan(PlanRequest.model_validate(req).to_job(), gantry)
    save_plan(plan, tmp_path / "p", fmt="npz")
    summary, tr, _ = _read(tmp_path / "p")
    m = Machine()
    xyz, facing = m.fk(tr["q"])
    mold = req["mold"]
    o = BRUSH / 2
    r = o + fillet_mm(o)
    hx, hy, rc = 400.0, 300.0, 100.0
    corner_wall = 4 * (2 * (r - rc) + np.pi / 2 * rc)
    contour = summary["phases"].index("contour")
    cx, cy = mold["center_mm"]
    for i, lay in enumerate(summary["layers"]):
        rows = np.flatnonzero((tr["phase"] == contour) & (tr["layer"] == i))
        p = xyz[rows, :2]
        wall = wall_polyline(mold, lay["depth_mm"])
        spacing = float(np.linalg.norm(np.diff(wall, axis=0), axis=1).mean())
        tw = np.roll(wall, -1, axis=0) - np.roll(wall, 1, axis=0)
        normal = np.column_stack([tw[:, 1], -tw[:, 0]]) / np.linalg.norm(tw, axis=1)[:, None]
        d_brush, j = cKDTree(wall).query(p)
        dev = lay["max_deviation_mm"]
        assert dev <= 1.0
        assert d_brush.min() >= o - dev - 1e-3                 # never pressed deeper
        # the wall each cycle's brush reaches, and the corner boxes of the closed form
        reach, _ = cKDTree(p).query(wall)
        rel = np.abs(wall - (cx, cy))
        in_box = (rel[:, 0] > hx - r) & (rel[:, 1] > hy - r)
        deep = (rel[:, 0] > hx - r + 15.0) & (rel[:, 1] > hy - r + 15.0)
        assert np.all(reach[~in_box] <= o + dev + 0.01), method
        assert np.all(reach[deep] > o + 0.5), method
        assert in_box.sum() * spacing == pytest.approx(corner_wall, rel=0.01)
        # where the brush cleans (its nearest wall point outside the boxes) it faces the wall
        # normal within the bound; inside a box the wall is not cleaned and C turns freely
        must_face = ~in_box[j]
        want = np.degrees(np.arctan2(normal[j, 1], normal[j, 0]))
        err = np.abs((facing[rows] - want + 180.0) % 360.0 - 180.0)
        assert err[must_face].max() <= summary["facing_bound_deg"] + 0.05, method
        assert lay["uncleaned_wall_mm"] == pytest.approx(corner_wall, abs=1e-3)
    bands = [215.0, 170.0, 215.0]                      # layers at 130, 300, 470 under 260 mm
    assert [lay["depth_mm"] for lay in summary["layers"]] == [130.0, 300.0, 470.0]
    assert [lay["uncleaned_mm2"] for lay in summary["layers"]] == \
        pytest.approx([corner_wall * b for b in bands], abs=0.1)
    assert summary["uncleaned_mm2"] == pytest.approx(corner_wall * HEIGHT, abs=0.5)
    json.dumps(summary)


@pytest.mark.parametrize("turn", [15.0, -40.0])
def test_a_turned_rectangle_plans_and_passes_the_independent_checks(gantry, tmp_path, turn):
    """``mold.rotation_deg``: the rectangle turned about its axis, checked against the wall
    polyline turned the same way (deviation, facing on every cycle, waypoints, limits)."""
    req = body("rounded_rectangle", "improved_bspline", "alternate")
    req["mold"]["rotation_deg"] = turn
    res = plan_case(f"turn{turn:g}", req, gantry, tmp_path / "p")
    assert res.planned, res.reason
    assert res.problems == [] and res.facing_all_deg <= 1.0
