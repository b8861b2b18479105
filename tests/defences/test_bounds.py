"""Work bounded before it starts, and strict numbers at the door, through HTTP against a running
service."""
from __future__ import annotations

import json
import time

import httpx
import pytest
from polling import until

from tests.api.support import OP, VW, children, small_request

from .conftest import embedded_default


def _plans(svc) -> list[str]:
    return [p["id"] for p in svc.http.get("/api/v1/plans", headers=VW).json()["items"]]



def plum_1800() -> dict:
    """The 1800 mm, 30-layer plum of bench/bench_plan.py."""
    return {"mold": {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
                     "height_mm": 1800, "taper_mm": 0, "center_mm": [1000, 900],
                     "rim_z_mm": 500},
            "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                         "depths_mm": None, "interpolation": "improved_bspline",
                         "waypoints_per_layer": 120, "tolerance_mm": None, "feed_mm_s": 200,
                         "direction": "alternate"}}


@pytest.fixture
def svc(start_service):
    return start_service()


def test_feed_too_low_for_the_job_limit_names_feed(svc):
    req = small_request()
    req["cleaning"]["feed_mm_s"] = 0.001
    t0 = time.monotonic()
    r = svc.http.post("/api/v1/plans", headers=OP, json=req)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["error"] == "invalid_request" and body["field"] == "cleaning.feed_mm_s", body
    assert "service.max_job_duration_s" in body["detail"], body
    assert time.monotonic() - t0 < 5  # refused before planning
    assert _plans(svc) == []


def test_one_loop_too_slow_for_the_planner_names_the_feed(svc):
    """One layer whose loop alone would exceed the planner's per-loop limit: the 422 names the
    request field the user can change (``cleaning.feed_mm_s``), not an internal limit."""
    req = small_request(layers=1)
    req["cleaning"]["feed_mm_s"] = 0.04
    r = svc.http.post("/api/v1/plans", headers=OP, json=req)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == "cleaning.feed_mm_s", r.json()


def test_thousands_of_layers_are_refused_before_planning_naming_the_limit(start_service):
    svc = start_service(settings=embedded_default())  # the shipped machine limits
    req = plum_1800()  # the benchmark mold, 5000 layers instead of 30 (a 40 KB body)
    req["cleaning"]["layer_pitch_mm"] = None
    req["cleaning"]["depths_mm"] = [40.0 + 0.35 * i for i in range(5000)]
    t0 = time.monotonic()
    r = svc.http.post("/api/v1/plans", headers=OP, json=req)
    assert r.status_code == 422, r.text
    body = r.json()
    assert body["field"] == "cleaning.depths_mm", body
    assert "service." in body["detail"], body
    assert time.monotonic() - t0 < 5
    assert _plans(svc) == []


def test_the_benchmark_plum_passes_the_default_limits(start_service):
    """The 1800 mm, 30-layer plum on the embedded default (simulator.toml, 4 ms) plans."""
    svc = start_service(settings=embedded_default())
    r = svc.http.post("/api/v1/plans", headers=OP, json=plum_1800(), timeout=120)
    assert r.status_code == 201, r.text
    assert r.json()["summary"]["n_layers"] == 30


def test_small_limits_name_their_keys(start_service):
    svc = start_service(max_plan_cycles=1000)
    r = svc.http.post("/api/v1/plans", headers=OP, json=small_request(layers=8))
    assert r.status_code == 422 and "service.max_plan_cycles 1000" in r.json()["detail"], r.text


@pytest.mark.parametrize("path, value", [
    (("mold", "taper_mm"), "NaN"), (("mold", "r0_mm"), "Infinity"),
    (("mold", "rim_z_mm"), "-Infinity"), (("mold", "center_mm", 0), "NaN"),
    (("cleaning", "depths_mm", 1), "NaN"), (("mold", "r0_mm"), "1e400"),
])
def test_nan_and_infinity_are_refused_naming_the_field(svc, path, value):
    req = json.loads(json.dumps(small_request()))  # a copy: small_request shares CENTER
    marker = 123456.789
    target = req
    for key in path[:-1]:
        target = target[key]
    target[path[-1]] = marker
    raw = json.dumps(req).replace(repr(marker), value)
    r = svc.http.post("/api/v1/plans", headers=dict(OP, **{"content-type": "application/json"}),
                      content=raw)
    assert r.status_code == 422, r.text
    body = r.json()
    want = ".".join(str(p) for p in path if not isinstance(p, int))
    assert body["field"].startswith(want), body
    assert body["error"] == "validation_error", body


@pytest.mark.parametrize("field, value", [("petals", "6"), ("r0_mm", "90"), ("r0_mm", True)])
def test_strings_and_booleans_are_not_numbers(svc, field, value):
    req = small_request()
    if field == "petals":
        req["mold"] = {"shape": "plum_blossom", "petals": value, "r0_mm": 90, "amplitude_mm": 5,
                       "height_mm": 140, "center_mm": req["mold"]["center_mm"],
                       "rim_z_mm": 420}
    else:
        req["mold"][field] = value
    r = svc.http.post("/api/v1/plans", headers=OP, json=req)
    assert r.status_code == 422, r.text
    assert r.json()["field"] == f"mold.{field}", r.json()


def test_huge_numbers_are_refused_by_range_without_echoing_300_digits(svc):
    req = small_request()
    req["mold"]["r0_mm"] = 1e308
    r = svc.http.post("/api/v1/plans", headers=OP, json=req)
    assert r.status_code == 422 and r.json()["field"] == "mold.r0_mm", r.text
    assert len(r.json()["detail"]) < 200, r.json()


def test_long_ids_are_cut_in_404_bodies(svc):
    long_id = "p-" + "x" * 10_000
    for path in (f"/api/v1/plans/{long_id}", f"/api/v1/jobs/{long_id}"):
        r = svc.http.get(path, headers=VW)
        assert r.status_code == 404, r.text
        assert len(r.content) < 400, r.text


def test_delete_plan_and_409_while_a_job_may_run_it(svc):
    a = svc.http.post("/api/v1/plans", headers=OP, json=small_request()).json()["id"]
    b = svc.http.post("/api/v1/plans", headers=OP, json=small_request()).json()["id"]
    assert svc.http.delete(f"/api/v1/plans/{a}", headers=VW).status_code == 403
    r = svc.http.delete(f"/api/v1/plans/{a}", headers=OP)
    assert r.status_code == 204, r.text
    assert svc.http.get(f"/api/v1/plans/{a}", headers=VW).status_code == 404
    assert svc.http.delete(f"/api/v1/plans/{a}", headers=OP).status_code == 404
    assert _plans(svc) == [b]
    assert svc.http.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
    job = svc.http.post("/api/v1/jobs", headers=OP, json={"plan_id": b})
    assert job.status_code == 202, job.text
    r = svc.http.delete(f"/api/v1/plans/{b}", headers=OP)
    assert r.status_code == 409 and r.json()["error"] == "busy", r.text
    assert job.json()["id"] in r.json()["detail"]
    svc.events(job.json()["id"], lambda e: e.get("event") == "state"
               and e["data"]["state"] in ("completed", "faulted"))
    r = svc.http.delete(f"/api/v1/plans/{b}", headers=OP)
    assert r.status_code == 204, r.text
    rec = svc.http.get(f"/api/v1/jobs/{job.json()['id']}", headers=VW)
    assert rec.status_code == 200 and rec.json()["plan_id"] == b  # the history keeps it
    assert _plans(svc) == []


def test_a_client_that_goes_away_cancels_its_plan_and_nothing_is_stored(svc):
    heavy = small_request(layers=2, waypoints=2000)  # ≈ 9 s of planning on an idle machine
    first = svc.http.post("/api/v1/plans", headers=OP, json=small_request())
    assert first.status_code == 201  # the planner worker is up: it is among the children
    kids = set(children(svc.proc.pid))
    with pytest.raises(httpx.ReadTimeout):
        svc.http.post("/api/v1/plans", headers=OP, json=heavy, timeout=1.5)
    # the worker is killed when the service sees the disconnect
    until(lambda: not set(children(svc.proc.pid)) >= kids, 20, "the planner worker stopped",
          every_s=0.1)
    ok = svc.http.post("/api/v1/plans", headers=OP, json=small_request())
    assert ok.status_code == 201, ok.text
    assert sorted(_plans(svc)) == sorted([first.json()["id"], ok.json()["id"]])
    assert sorted(p.name for p in (svc.data / "plans").iterdir()) == sorted(_plans(svc))


def _rss_mb(pid: int) -> float:
    for line in open(f"/proc/{pid}/status"):
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise AssertionError("no VmRSS")


def test_service_memory_returns_near_idle_after_large_plans(start_service):
    """The plan cache is bounded by bytes, not by a count of plans: after large plans the idle
    service returns near its idle memory."""
    svc = start_service(plan_cache_mb=16)
    assert svc.http.post("/api/v1/plans", headers=OP, json=small_request()).status_code == 201
    idle = _rss_mb(svc.proc.pid)
    big = small_request(layers=2)
    big["cleaning"]["feed_mm_s"] = 0.25  # ≈ 0.75 M cycles, 50 MB of arrays each
    for _ in range(3):
        r = svc.http.post("/api/v1/plans", headers=OP, json=big, timeout=300)
        assert r.status_code == 201, r.text
        assert r.json()["summary"]["n_cycles"] > 500_000
    after = _rss_mb(svc.proc.pid)
    assert after < idle + 80, (idle, after)


def test_plans_older_than_the_retention_are_deleted(start_service):
    """``service.plan_retention_days`` (here 3 s): a new plan prunes the old ones, files too."""
    retention_s = 3.0
    svc = start_service(plan_retention_days=retention_s / 86_400)
    old = svc.http.post("/api/v1/plans", headers=OP, json=small_request()).json()
    created = svc.http.get(f"/api/v1/plans/{old['id']}", headers=VW).json()["created_at"]
    assert (svc.data / "plans" / old["id"]).is_dir()
    # the rule is about age: wait for it to pass
    until(lambda: time.time() >= created + retention_s, retention_s + 5, "the plan old enough",
          every_s=0.1)
    new = svc.http.post("/api/v1/plans", headers=OP, json=small_request()).json()
    assert _plans(svc) == [new["id"]]
    assert svc.http.get(f"/api/v1/plans/{old['id']}", headers=VW).status_code == 404
    assert not (svc.data / "plans" / old["id"]).exists()
