"""The coverage map through the API: the README plum leaves no gap and its layers overlap, a
60 mm pitch with an 80 mm brush overlaps by exactly the 20 mm the bands share, explicit depths
that leave the rim and the bottom untouched report those bands and their area, and the SVG
draws it in both languages."""
from __future__ import annotations

import json

import numpy as np
import pytest

from tests.browser.harness import README_REQUEST

from .support import OP, VW


def _plan(client, req: dict) -> str:
    r = client.post("/api/v1/plans", headers=OP, json=req)
    assert r.status_code == 201, r.text
    return r.json()["id"]


def _coverage(client, plan_id: str) -> dict:
    r = client.get(f"/api/v1/plans/{plan_id}/coverage", headers=VW)
    assert r.status_code == 200, r.text
    return r.json()


def test_the_readme_plum_leaves_no_gap_and_its_layers_overlap(client):
    cov = _coverage(client, _plan(client, README_REQUEST))
    passes = np.array(cov["passes"])
    assert cov["gap_mm2"] == 0 and cov["gaps"] == [] and passes.min() >= 1
    assert passes.max() == 2                          # pitch fitted to 55 mm under an 80 mm brush
    assert cov["depth_mm"][0] == 0 and cov["depth_mm"][-1] == README_REQUEST["mold"]["height_mm"]
    contact = np.array([[np.nan if v is None else v for v in row] for row in cov["contact_mm"]])
    assert np.all(np.isfinite(contact)) and np.nanmax(np.abs(contact)) < 1.0  # press 0 ± deviation


def test_a_60_mm_pitch_with_an_80_mm_brush_overlaps_by_20_mm(client):
    req = json.loads(json.dumps(README_REQUEST))
    req["mold"]["height_mm"] = 140                    # layers at 40 and 100: bands 0–80, 60–140
    req["cleaning"]["layer_pitch_mm"] = 60
    cov = _coverage(client, _plan(client, req))
    assert cov["layer_depths_mm"] == [40.0, 100.0] and cov["gap_mm2"] == 0
    depth, passes = np.array(cov["depth_mm"]), np.array(cov["passes"])
    mid = (depth[:-1] + depth[1:]) / 2
    twice = (passes == 2).all(axis=1)
    assert np.all(twice == ((mid > 60) & (mid < 80)))
    assert float(np.diff(depth)[twice].sum()) == pytest.approx(20.0, abs=1.0)


def test_depths_that_leave_the_rim_and_the_bottom_untouched_report_both_gaps(client):
    req = json.loads(json.dumps(README_REQUEST))
    req["cleaning"].update(layer_pitch_mm=None, depths_mm=[100, 160])   # bands 60–140, 120–200
    cov = _coverage(client, _plan(client, req))
    gaps = [(g["from_depth_mm"], g["to_depth_mm"], g["share"]) for g in cov["gaps"]]
    assert gaps == [(0.0, 60.0, 1.0), (200.0, 300.0, 1.0)]
    # the whole wall of those 160 mm: perimeter × depth, within the map's cell rounding
    perimeter = cov["along_mm"][-1]
    assert cov["gap_mm2"] == pytest.approx(perimeter * 160.0, rel=0.01)


@pytest.mark.parametrize("lang, words", [("en", ["not touched", "2 passes", "no gap"]),
                                         ("zh-CN", ["未触及", "2 遍", "无遗漏"])])
def test_the_map_is_drawn_in_both_languages(client, lang, words):
    plan_id = _plan(client, README_REQUEST)
    r = client.get(f"/api/v1/plans/{plan_id}/coverage.svg?lang={lang}", headers=VW)
    assert r.status_code == 200 and r.headers["content-type"].startswith("image/svg+xml")
    assert r.text.startswith("<svg") and all(w in r.text for w in words), r.text[:400]
    assert len(r.content) < 200_000                   # a rect per run of a row, not per cell


def test_an_unknown_plan_is_404(client):
    assert client.get("/api/v1/plans/p-000000000000/coverage", headers=VW).status_code == 404


def _too_large_a_brush(allow: bool | None) -> dict:
    """A 260 mm brush in a rectangle with 100 mm corners, one 260 mm layer."""
    req = {"mold": {"shape": "rounded_rectangle", "width_mm": 800, "depth_mm": 600,
                    "corner_radius_mm": 100, "height_mm": 260, "center_mm": [1000, 900],
                    "rim_z_mm": 500},
           "cleaning": {"brush_diameter_mm": 260, "layer_pitch_mm": 200}}
    if allow is not None:
        req["cleaning"]["allow_uncleaned"] = allow
    return req


def test_a_brush_too_large_for_the_corners_is_refused_naming_the_option(client):
    r = client.post("/api/v1/plans", headers=OP, json=_too_large_a_brush(None))
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["field"] == "cleaning.brush_diameter_mm"
    assert "cleaning.allow_uncleaned = true" in body["detail"]


def test_the_corners_left_are_in_the_summary_and_on_the_map(client):
    plan_id = _plan(client, _too_large_a_brush(True))
    summary = client.get(f"/api/v1/plans/{plan_id}", headers=VW).json()["summary"]
    (layer,) = summary["layers"]
    r = 130.0 + 13.0                                   # brush-centre offset + fillet
    wall = 4 * (2 * (r - 100) + np.pi * 50)
    assert layer["uncleaned_wall_mm"] == pytest.approx(wall, abs=1e-3)
    assert summary["uncleaned_mm2"] == pytest.approx(wall * 260, abs=0.5)
    cov = _coverage(client, plan_id)
    assert cov["uncleaned_mm2"] == pytest.approx(summary["uncleaned_mm2"], abs=0.5)
    assert [c["layer"] for c in cov["corners"]] == [0, 0, 0, 0]
    along, passes = np.array(cov["along_mm"]), np.array(cov["passes"])
    mid = (along[:-1] + along[1:]) / 2
    for c in cov["corners"]:
        assert c["to_mm"] - c["from_mm"] == pytest.approx(wall / 4, abs=0.02)   # 2 decimals
        inside = (mid > c["from_mm"] + 20) & (mid < c["to_mm"] - 20)
        assert inside.any() and (passes[:, inside] == 0).all()
    outside = np.ones(mid.size, dtype=bool)
    for c in cov["corners"]:
        outside &= (mid < c["from_mm"] - 20) | (mid > c["to_mm"] + 20)
    assert (passes[:, outside] == 1).all()
    assert cov["gap_mm2"] == pytest.approx(cov["uncleaned_mm2"], abs=0.2)   # no gap but them
    for lang, words in (("en", "of which corners the brush"), ("zh-CN", "其中刷子够不到的角落")):
        svg = client.get(f"/api/v1/plans/{plan_id}/coverage.svg?lang={lang}", headers=VW).text
        assert words in svg
