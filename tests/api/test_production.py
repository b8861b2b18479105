"""``/production`` and ``/brush`` on the embedded default: a job planned from a recipe and run
to completion is one mold of that recipe version in the current shift and day, with its cycle
time and running time; a brush change starts the count again, and the next recipe plan uses
the measured diameter; the change is audited and a viewer cannot record one."""
from __future__ import annotations

import pytest

from .support import OP, VW, events_until, is_state, small_request


def _run_recipe(client, rid: str) -> dict:
    made = client.post(f"/api/v1/recipes/{rid}/plan", headers=OP, json={})
    assert made.status_code == 201, made.text
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": made.json()["id"]})
    assert r.status_code == 202, r.text
    events = events_until(client, r.json()["id"], is_state("completed", "faulted", "aborted"))
    assert events[-1]["data"]["state"] == "completed", events[-1]
    return made.json()


def test_a_completed_job_is_a_mold_of_its_recipe_and_the_brush_counts_it(homed):
    client = homed
    r = client.post("/api/v1/recipes", headers=OP, json={"name": "Small", "request": small_request()})
    rid = r.json()["id"]
    before = client.get("/api/v1/brush", headers=VW).json()
    assert before["since"] is None and before["replace_due"] is False
    plan = _run_recipe(client, rid)
    rep = client.get("/api/v1/production?days=2", headers=VW).json()
    assert rep["shift_starts"] == ["06:00", "14:00", "22:00"]
    # the shift it completed in (the test may straddle a shift's change): the only one
    (now_shift,) = [s for s in rep["shifts"] if s["molds"]]
    assert now_shift["molds"] == 1 and sum(d["molds"] for d in rep["days"]) == 1
    (share,) = now_shift["recipes"]
    assert share["recipe"] == {"id": rid, "name": "Small", "version": 1}
    assert 0 < share["mean_cycle_s"] == share["worst_cycle_s"] < 120
    assert now_shift["state_s"]["running"] > 0
    layers = plan["summary"]["layers"]
    brush = client.get("/api/v1/brush", headers=VW).json()
    assert brush["layers"] == len(layers)
    assert brush["hours"] == pytest.approx(sum(lay["duration_s"] for lay in layers) / 3600,
                                           abs=1e-3)
    assert brush["contact_m"] == pytest.approx(
        sum(lay["path_length_mm"] for lay in layers) / 1000, abs=1e-3)
    # a new brush: the count starts again, and recipe plans use its diameter (press kept)
    assert client.post("/api/v1/brush/change", headers=VW, json={"diameter_mm": 78}
                       ).status_code == 403
    r = client.post("/api/v1/brush/change", headers=OP, json={"diameter_mm": 78.5})
    assert r.status_code == 200, r.text
    assert r.json()["hours"] == 0 and r.json()["diameter_mm"] == 78.5
    second = _run_recipe(client, rid)
    record = client.get(f"/api/v1/plans/{second['id']}", headers=VW).json()
    assert record["request"]["cleaning"]["brush_diameter_mm"] == 78.5
    assert record["request"]["cleaning"]["press_mm"] == small_request()["cleaning"].get(
        "press_mm", 0)
    assert client.get("/api/v1/brush", headers=VW).json()["layers"] == len(
        second["summary"]["layers"])
    assert sum(s["molds"] for s in client.get("/api/v1/production?days=2", headers=VW)
               .json()["shifts"]) == 2
    audit = client.get("/api/v1/audit", headers=VW).json()["items"]
    assert any(a["action"] == "brush.change" and a["result"] == "ok" for a in audit)
    assert client.post("/api/v1/brush/change", headers=OP, json={"diameter_mm": 0}
                       ).status_code == 422
