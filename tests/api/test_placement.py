"""``/placement`` on the embedded default: touches made from a plum standing a few mm and
degrees off its recipe give back that placement, and planning from the fit puts the plan's mold
there; a touch far off is refused by name; a touch without a position takes where the drives
are (and needs them referenced); clearing, a viewer's limits and the audit."""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from app.planning.mold import make_mold

from .support import OP, VW, small_request


def _touches(mold, brush_r: float, us, depths) -> list[list[float]]:
    out = []
    for u, d in zip(us, depths):
        s = mold.section(d)
        p, n = s.point([u])[0], s.normal([u])[0]
        out.append([*(p - brush_r * n), mold.rim_z_mm + d])
    return out


def _plum_recipe(client) -> tuple[str, dict]:
    req = small_request()
    req["mold"] = {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
                   "phase_deg": 0, "height_mm": 140, "taper_mm": 0, "center_mm": [1000, 900],
                   "rim_z_mm": 500}
    req["cleaning"].update(waypoints_per_layer=120)
    r = client.post("/api/v1/recipes", headers=OP, json={"name": "Plum", "request": req})
    assert r.status_code == 201, r.text
    return r.json()["id"], req


def test_touches_give_the_real_placement_and_the_plan_follows_it(client):
    rid, req = _plum_recipe(client)
    m = req["mold"]
    nominal = make_mold("plum_blossom", height_mm=m["height_mm"], petals=6, r0_mm=500,
                        amplitude_mm=50, center_mm=m["center_mm"], rim_z_mm=m["rim_z_mm"])
    true = replace(nominal, center_mm=nominal.center_mm + [2.5, -3.0],
                   params={**nominal.params, "phase_deg": 3.0})
    brush_r = req["cleaning"]["brush_diameter_mm"] / 2
    for xyz in _touches(true, brush_r, np.radians([20, 100, 200, 290]), [20, 40, 30, 50]):
        r = client.post("/api/v1/placement/points", headers=OP,
                        json={"kind": "wall", "position_mm": xyz})
        assert r.status_code == 201, r.text
    assert len(client.get("/api/v1/placement/points", headers=VW).json()["items"]) == 4
    r = client.post("/api/v1/placement/fit", headers=OP, json={"recipe_id": rid, "plan": True})
    assert r.status_code == 200, r.text
    fit = r.json()
    want = [m["center_mm"][0] + 2.5, m["center_mm"][1] - 3.0]
    assert fit["center_mm"] == pytest.approx(want, abs=1e-3)
    assert fit["rotation_deg"] == pytest.approx(3.0, abs=1e-3) and fit["worst_mm"] < 1e-3
    assert fit["plan"]["recipe"]["id"] == rid
    planned = client.get(f"/api/v1/plans/{fit['plan']['id']}", headers=VW).json()["request"]
    assert planned["mold"]["center_mm"] == pytest.approx(want, abs=1e-3)
    assert planned["mold"]["phase_deg"] == pytest.approx(3.0, abs=1e-3)
    # a touch 6 mm off the wall: refused, naming it
    client.post("/api/v1/placement/points", headers=OP,
                json={"kind": "wall", "position_mm": [want[0], want[1] + 400.0, m["rim_z_mm"] + 30]})
    r = client.post("/api/v1/placement/fit", headers=OP, json={"recipe_id": rid})
    assert r.status_code == 422 and r.json()["field"] == "points[4]", r.text
    assert "touch 5 (wall" in r.json()["detail"] and "max_residual_mm 2" in r.json()["detail"]
    assert client.delete("/api/v1/placement/points", headers=VW).status_code == 403
    assert client.delete("/api/v1/placement/points", headers=OP).status_code == 204
    assert client.get("/api/v1/placement/points", headers=VW).json()["items"] == []
    r = client.post("/api/v1/placement/fit", headers=OP, json={"recipe_id": rid})
    assert r.status_code == 422 and "at least 4 wall touches" in r.json()["detail"]
    audit = client.get("/api/v1/audit", headers=VW).json()["items"]
    assert {"placement.point", "placement.clear"} <= {a["action"] for a in audit}


def test_a_position_must_be_finite_and_three_touches_do_not_fit_a_plum(client):
    for bad in ([float("nan"), 0, 0], [1e9, 0, 0], [1, 2]):
        r = client.post("/api/v1/placement/points", headers=OP,
                        content=f'{{"kind": "wall", "position_mm": {bad!s}}}'.replace("nan", "NaN"),
                        )
        assert r.status_code == 422, (bad, r.text)
    rid, req = _plum_recipe(client)
    for xyz in ([1460.0, 900.0, 520.0], [1000.0, 1360.0, 520.0], [540.0, 900.0, 520.0]):
        client.post("/api/v1/placement/points", headers=OP, json={"kind": "wall", "position_mm": xyz})
    r = client.post("/api/v1/placement/fit", headers=OP, json={"recipe_id": rid})
    assert r.status_code == 422 and "at least 4 wall touches" in r.json()["detail"], r.text
    assert "so a bad touch shows" in r.json()["detail"]


def test_a_touch_without_a_position_is_where_the_drives_are(client):
    r = client.post("/api/v1/placement/points", headers=OP, json={"kind": "rim"})
    assert r.status_code == 409 and "home them" in r.json()["detail"], r.text
    assert client.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
    r = client.post("/api/v1/placement/points", headers=OP, json={"kind": "rim"})
    assert r.status_code == 201, r.text
    park = client.app.state.ctx.settings.machine.park
    kin = client.app.state.ctx.machine.kinematics
    p, _ = kin.fk(np.array([park], dtype=float))
    assert [r.json()[k] for k in ("x_mm", "y_mm", "z_mm")] == pytest.approx(list(p[0]), abs=1e-3)
    assert client.post("/api/v1/placement/points", headers=VW, json={}).status_code == 403
