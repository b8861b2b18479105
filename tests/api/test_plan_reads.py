"""A reader cannot make the service hold a plan many times or answer without bound: a plan is
read once however many ask at once and shared while anything holds it, the waypoints come
without the trajectory, and every JSON answer has a row limit."""
from __future__ import annotations

import threading

import app.jobs.library as library_module

from .support import OP, VW, small_request


def _plan(client) -> str:
    r = client.post("/api/v1/plans", headers=OP, json=small_request(layers=3))
    assert r.status_code == 201, r.text
    return r.json()["id"]


def test_a_plan_read_by_many_at_once_is_read_once_and_shared(client, monkeypatch):
    plan_id = _plan(client)
    lib = client.app.state.ctx.library
    lib.forget(plan_id)
    reads = []
    real = library_module.load_plan
    gate = threading.Event()

    def slow_read(*args, **kwargs):
        reads.append(1)
        gate.wait(10)  # everybody asks while the first read is under way
        return real(*args, **kwargs)

    monkeypatch.setattr(library_module, "load_plan", slow_read)
    got = []
    threads = [threading.Thread(target=lambda: got.append(lib.load(plan_id))) for _ in range(6)]
    for t in threads:
        t.start()
    gate.set()
    for t in threads:
        t.join(30)
    assert len(reads) == 1 and len(got) == 6 and all(p is got[0] for p in got)


def test_a_plan_larger_than_the_cache_is_shared_while_held(client, monkeypatch):
    plan_id = _plan(client)
    lib = client.app.state.ctx.library
    lib.forget(plan_id)
    monkeypatch.setattr(lib, "_cache_bytes", 0)  # nothing fits
    held = lib.load(plan_id)
    assert lib.cached_bytes() == 0
    monkeypatch.setattr(library_module, "load_plan", lambda *a, **k: 1 / 0)  # no second read
    assert lib.load(plan_id) is held


def test_waypoints_come_without_the_trajectory(client):
    plan_id = _plan(client)
    lib = client.app.state.ctx.library
    lib.forget(plan_id)
    folder = client.app.state.ctx.data_dir / "plans" / plan_id
    (folder / "trajectory.npz").unlink()  # were it read, the answer would fail
    r = client.get(f"/api/v1/plans/{plan_id}/waypoints", headers=VW)
    assert r.status_code == 200, r.text
    assert len(r.json()["layers"]) == 3
    assert lib.cached_bytes() == 0


def test_the_path_answer_has_a_row_limit(client, monkeypatch):
    import app.api.views as views

    plan_id = _plan(client)
    monkeypatch.setattr(views, "JSON_ROW_LIMIT", 100)
    r = client.get(f"/api/v1/plans/{plan_id}/path?every=1", headers=VW)
    assert r.status_code == 422 and r.json()["field"] == "every", r.text
    assert "every >=" in r.json()["detail"]
    need = int(r.json()["detail"].rsplit(">= ", 1)[1])
    assert client.get(f"/api/v1/plans/{plan_id}/path?every={need}", headers=VW).status_code == 200


def test_json_rows_are_made_a_small_piece_at_a_time(client, monkeypatch):
    """``json.dumps`` holds the interpreter for a whole piece, and the event loop waits behind
    it: no piece of the trajectory or the path answer is larger than ``JSON_CHUNK`` rows, and
    the pieces together are the whole answer."""
    import json

    import app.api.plans as plans

    plan_id = _plan(client)
    n = client.get(f"/api/v1/plans/{plan_id}", headers=VW).json()["summary"]["n_cycles"]
    assert plans.JSON_CHUNK <= 1000  # ≈ 6 ms of json.dumps on this machine's cores
    monkeypatch.setattr(plans, "JSON_CHUNK", 97)
    dumped: list[int] = []
    real = plans._json

    def counting(obj):
        if isinstance(obj, list):
            dumped.append(len(obj))
        return real(obj)

    monkeypatch.setattr(plans, "_json", counting)
    for path in ("trajectory", "path?every=1"):
        dumped.clear()
        r = client.get(f"/api/v1/plans/{plan_id}/{path}",
                       headers=dict(VW, Accept="application/json"))
        assert r.status_code == 200, r.text
        assert len(json.loads(r.content)["rows"]) == n == sum(dumped)
        assert max(dumped) <= 97 and len(dumped) >= n // 97, path
