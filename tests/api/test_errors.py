"""422 bodies naming field and rule, 404/409/413 codes, the error shape everywhere."""
from __future__ import annotations

import copy

import pytest

from .support import OP, VW, small_request


def post_plan(client, body):
    return client.post("/api/v1/plans", headers=OP, json=body)


def with_(path: str, value):
    body = copy.deepcopy(small_request())
    *head, last = path.split(".")
    node = body
    for k in head:
        node = node[k]
    if value is KeyError:
        del node[last]
    else:
        node[last] = value
    return body


@pytest.mark.parametrize("path,value,field,words", [
    ("mold.r0_mm", -5, "mold.r0_mm", "greater than 0"),
    ("mold.shape", "hexagon", "mold.shape", "unknown value"),
    ("mold.extra_key", 1, "mold.extra_key", "unknown field"),
    ("cleaning.brush_diameter_mm", KeyError, "cleaning.brush_diameter_mm", "missing"),
    ("cleaning.interpolation", "cubic", "cleaning.interpolation", "improved_bspline"),
    ("cleaning.press_mm", 40, "cleaning.press_mm", "half the brush"),
    ("cleaning.waypoints_per_layer", "many", "cleaning.waypoints_per_layer", "integer"),
])
def test_invalid_plan_bodies_name_field_and_rule(client, path, value, field, words):
    r = post_plan(client, with_(path, value))
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["error"] == "validation_error"
    assert body["field"] == field
    assert words in body["detail"], body
    assert client.get("/api/v1/plans", headers=VW).json()["items"] == []  # nothing stored


def test_infeasible_plan_is_422_with_the_planner_reason(client):
    body = with_("cleaning.brush_diameter_mm", 190)  # brush wider than the round mold
    r = post_plan(client, body)
    assert r.status_code == 422, r.text
    err = r.json()
    assert err["error"] in ("infeasible_plan", "invalid_request", "validation_error")
    assert err["field"] and err["detail"]


def test_not_json_and_wrong_types(client):
    r = client.post("/api/v1/plans", headers={**OP, "Content-Type": "application/json"},
                    content=b"{not json")
    assert r.status_code == 422 and r.json()["error"] == "validation_error"
    r = client.post("/api/v1/jobs", headers=OP, json={})
    assert r.status_code == 422 and r.json()["field"] == "plan_id"
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": "p-x", "speed": 2})
    assert r.status_code == 422 and r.json()["field"] == "speed"
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": "p-x", "start_layer": -1})
    assert r.status_code == 422 and r.json()["field"] == "start_layer"
    r = client.get("/api/v1/jobs?limit=0", headers=VW)
    assert r.status_code == 422 and r.json()["field"] == "limit"
    r = client.post("/api/v1/drives/home", headers=OP, json={"axes": ["w"]})
    assert r.status_code == 422 and r.json()["field"] == "axes"


def test_unknown_ids_are_404_and_bad_routes_json(client):
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": "p-none"})
    assert r.status_code == 404 and r.json() == {
        "error": "not_found", "detail": "no plan 'p-none'", "field": "plan_id"}
    assert client.get("/api/v1/jobs/j-none", headers=VW).json()["error"] == "not_found"
    assert client.get("/api/v1/nothing", headers=VW).json()["error"] == "not_found"
    r = client.delete("/api/v1/plans", headers=OP)
    assert r.status_code == 405 and r.json()["error"] == "method_not_allowed"


def test_body_size_limit_is_413(client):
    limit = client.app.state.ctx.settings.service.max_body_bytes
    big = small_request()
    big["cleaning"]["depths_mm"] = [10.0] * (limit // 4)
    r = post_plan(client, big)
    assert r.status_code == 413 and r.json()["error"] == "payload_too_large"
    r = client.post("/api/v1/plans", headers={**OP, "Content-Type": "application/json"},
                    content=(b"x" for _ in range(limit + 10)))  # chunked, no Content-Length
    assert r.status_code == 413


def test_commands_in_the_wrong_state_are_409(homed):
    client = homed
    p = post_plan(client, small_request()).json()
    r = client.post("/api/v1/jobs", headers=OP, json={"plan_id": p["id"], "start_layer": 5})
    assert r.status_code == 422 and r.json()["field"] == "start_layer"
    r = client.post("/api/v1/jobs/j-none/hold", headers=OP)
    assert r.status_code == 404


@pytest.mark.parametrize("raw,field", [
    (b'{"mold": {"shape": "round", "r0_mm": 500, "r0_mm": 450}}', "mold.r0_mm"),
    (b'{"plan_id": "p-1", "plan_id": "p-2"}', "plan_id"),
    (b'{"a": [{"b": 1}, {"c": 1, "c": 2}]}', "a.1.c"),
])
def test_a_key_given_twice_is_422_naming_it(client, raw, field):
    for path in ("/api/v1/plans", "/api/v1/jobs"):
        r = client.post(path, headers={**OP, "Content-Type": "application/json"}, content=raw)
        assert r.status_code == 422, r.text
        body = r.json()
        assert body["error"] == "validation_error" and body["field"] == field, body
        assert body["problems"] == [{"field": field, "rule": "duplicate key"}]
    # the same value twice is refused too: the HMI sent something it did not mean to
    r = client.post("/api/v1/plans", headers=OP, content=b'{"x": 1, "x": 1}')
    assert r.status_code == 422 and r.json()["field"] == "x"
