"""Recipes through the API: the seeds, create and its refusals, an edit is a new version and a
plan keeps the version it was made from (in the plans' and jobs' lists too), export and
import round trip, planning with a placement, delete, the audit and a viewer's limits."""
from __future__ import annotations

import copy

from .support import OP, VW, small_request


def _recipes(client) -> list[dict]:
    r = client.get("/api/v1/recipes", headers=VW)
    assert r.status_code == 200, r.text
    return r.json()["items"]


def _new(client, name: str, request: dict | None = None, note: str = "") -> dict:
    r = client.post("/api/v1/recipes", headers=OP,
                    json={"name": name, "note": note, "request": request or small_request()})
    assert r.status_code == 201, r.text
    return r.json()


def test_a_fresh_service_starts_with_the_three_seed_recipes(client):
    seeds = _recipes(client)
    assert sorted(r["shape"] for r in seeds) == ["plum_blossom", "round", "rounded_rectangle"]
    assert all(r["version"] == 1 and r["by"] == "seed" for r in seeds)
    plum = next(r for r in seeds if r["shape"] == "plum_blossom")
    full = client.get(f"/api/v1/recipes/{plum['id']}", headers=VW).json()
    assert full["request"]["mold"]["petals"] == 6 and full["versions"][0]["version"] == 1


def test_create_refuses_a_bad_request_a_blank_and_a_taken_name(client):
    bad = small_request()
    bad["mold"]["r0_mm"] = -1
    r = client.post("/api/v1/recipes", headers=OP, json={"name": "x", "request": bad})
    assert r.status_code == 422 and r.json()["field"].startswith("request.mold"), r.text
    r = client.post("/api/v1/recipes", headers=OP, json={"name": "  ", "request": small_request()})
    assert r.status_code == 422 and r.json()["field"] == "name", r.text
    _new(client, "Mold A")
    r = client.post("/api/v1/recipes", headers=OP, json={"name": "Mold A",
                                                          "request": small_request()})
    assert r.status_code == 422 and r.json()["field"] == "name"
    assert "edit it to make a new version" in r.json()["detail"]
    assert client.post("/api/v1/recipes", headers=VW,
                       json={"name": "v", "request": small_request()}).status_code == 403


def test_an_edit_is_a_new_version_and_a_plan_keeps_the_one_it_was_made_from(homed):
    client = homed
    made = _new(client, "Mold B", note="first")
    rid = made["id"]
    r = client.post(f"/api/v1/recipes/{rid}/plan", headers=OP)
    assert r.status_code == 201, r.text
    first = r.json()
    assert first["recipe"] == {"id": rid, "name": "Mold B", "version": 1}
    changed = small_request()
    changed["cleaning"]["feed_mm_s"] = 150
    r = client.put(f"/api/v1/recipes/{rid}", headers=OP,
                   json={"note": "slower", "request": changed})
    assert r.status_code == 200, r.text
    v2 = r.json()
    assert v2["version"] == 2 and v2["latest"] == 2 and v2["note"] == "slower"
    assert [v["version"] for v in v2["versions"]] == [1, 2]
    assert v2["request"]["cleaning"]["feed_mm_s"] == 150
    old = client.get(f"/api/v1/recipes/{rid}?version=1", headers=VW).json()
    assert old["note"] == "first" and old["request"]["cleaning"]["feed_mm_s"] != 150
    assert client.get(f"/api/v1/recipes/{rid}?version=9", headers=VW).status_code == 404
    second = client.post(f"/api/v1/recipes/{rid}/plan", headers=OP, json={}).json()
    assert second["recipe"]["version"] == 2
    by_id = {p["id"]: p for p in client.get("/api/v1/plans", headers=VW).json()["items"]}
    assert by_id[first["id"]]["recipe"]["version"] == 1
    assert by_id[second["id"]]["recipe"]["version"] == 2
    record = client.get(f"/api/v1/plans/{first['id']}", headers=VW).json()
    assert record["recipe"] == {"id": rid, "name": "Mold B", "version": 1}
    # an old version plans as it was
    again = client.post(f"/api/v1/recipes/{rid}/plan", headers=OP, json={"version": 1}).json()
    assert again["recipe"]["version"] == 1
    # the job's record names the recipe version of its plan
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": second["id"]})
    assert r.status_code in (201, 202), r.text
    job_id = r.json()["id"]
    jobs = client.get("/api/v1/jobs", headers=VW).json()["items"]
    assert next(j for j in jobs if j["id"] == job_id)["recipe"]["version"] == 2
    assert client.get(f"/api/v1/jobs/{job_id}", headers=VW).json()["recipe"]["name"] == "Mold B"
    client.post(f"/api/v1/jobs/{job_id}/abort", headers=OP)


def test_export_then_import_round_trips_and_an_import_of_a_known_name_is_a_version(client):
    rid = _new(client, "Mold C", note="n")["id"]
    r = client.get(f"/api/v1/recipes/{rid}/export", headers=VW)
    assert r.status_code == 200 and "attachment" in r.headers["content-disposition"]
    assert r.headers["content-disposition"].endswith('mold-c-v1.json"')
    exported = r.json()
    assert exported["format"] == "moldclean-recipe" and exported["version"] == 1
    same = client.post("/api/v1/recipes/import", headers=OP, json=exported)
    assert same.status_code == 200 and same.json()["created"] is False
    assert same.json()["recipe"]["version"] == 1              # nothing changed: no version
    other = copy.deepcopy(exported)
    other["request"]["cleaning"]["feed_mm_s"] = 120
    r = client.post("/api/v1/recipes/import", headers=OP, json=other)
    assert r.status_code == 200 and r.json()["recipe"]["version"] == 2
    other["name"] = "Mold C (copy)"
    r = client.post("/api/v1/recipes/import", headers=OP, json=other)
    assert r.status_code == 201 and r.json()["created"] is True
    assert r.json()["recipe"]["request"] == other["request"]
    r = client.post("/api/v1/recipes/import", headers=OP, json={**other, "format": "x"})
    assert r.status_code == 422 and r.json()["field"] == "format"
    r = client.post("/api/v1/recipes/import", headers=OP, json={**other, "format_version": 9})
    assert r.status_code == 422 and r.json()["field"] == "format_version"
    # a file without a note keeps the recipe's note in its new version
    bare = {k: v for k, v in exported.items() if k != "note"}
    bare["request"]["cleaning"]["feed_mm_s"] = 110
    r = client.post("/api/v1/recipes/import", headers=OP, json=bare)
    assert r.json()["recipe"]["version"] == 3 and r.json()["recipe"]["note"] == "n"
    # an edit must change something
    r = client.put(f"/api/v1/recipes/{rid}", headers=OP, json={})
    assert r.status_code == 422 and "nothing to change" in r.json()["detail"]


def test_a_placement_moves_and_turns_the_plan_and_a_round_mold_has_no_rotation(client):
    for shape, key in (("plum_blossom", "phase_deg"), ("rounded_rectangle", "rotation_deg")):
        rid = next(r for r in _recipes(client) if r["shape"] == shape)["id"]
        r = client.post(f"/api/v1/recipes/{rid}/plan", headers=OP,
                        json={"placement": {"center_mm": [1003.5, 897.0], "rotation_deg": 4.0}})
        assert r.status_code == 201, r.text
        request = client.get(f"/api/v1/plans/{r.json()['id']}", headers=VW).json()["request"]
        assert request["mold"]["center_mm"] == [1003.5, 897.0]
        assert request["mold"][key] == 4.0
    rnd = next(r for r in _recipes(client) if r["shape"] == "round")
    r = client.post(f"/api/v1/recipes/{rnd['id']}/plan", headers=OP,
                    json={"placement": {"rotation_deg": 4.0}})
    assert r.status_code == 422 and r.json()["field"] == "placement.rotation_deg"


def test_delete_hides_the_recipe_and_every_change_is_audited(client):
    rid = _new(client, "Mold D")["id"]
    assert client.put(f"/api/v1/recipes/{rid}", headers=OP, json={"name": "Mold D2"}).json()[
        "name"] == "Mold D2"
    assert client.delete(f"/api/v1/recipes/{rid}", headers=VW).status_code == 403
    assert client.delete(f"/api/v1/recipes/{rid}", headers=OP).status_code == 204
    assert rid not in {r["id"] for r in _recipes(client)}
    assert client.get(f"/api/v1/recipes/{rid}", headers=VW).status_code == 404
    assert client.delete(f"/api/v1/recipes/{rid}", headers=OP).status_code == 404
    audit = client.get("/api/v1/audit", headers=VW).json()["items"]
    seen = {(a["action"], a["result"]) for a in audit if a["action"].startswith("recipe.")}
    assert {("recipe.create", "ok"), ("recipe.edit", "ok"), ("recipe.delete", "ok")} <= seen
    assert ("recipe.delete", "refused:not_found") in seen
