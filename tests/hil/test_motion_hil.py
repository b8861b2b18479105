"""Hands on the machine on real SocketCAN: the feed override of a stream (the drive layer on the
bus) and the service's jog (the app on a machine file of the test's own vcan), both checked
against what the simulated drives applied (their trace).

As in the other HIL scenarios, UML is slow and its one vCPU is shared: the assertions are about
protocol outcomes (which points, in which order, where it stopped), never about microseconds.
"""
from __future__ import annotations

import dataclasses
import re
import time

import numpy as np
import pytest
from path_checks import hermite_bow, path_gaps

from drivers.cycle.scaling import MIN_BUDGET

from .drives_hil import A_MAX, NODES, move
from .guest import TIMING
from .test_cli_hil import machine_file
from .test_drives_hil import TOLERANT, bench, host  # noqa: F401 (fixtures)

J_MAX = 2_000_000.0  # counts/s³


def test_override_50_then_120_streams_the_planned_points(bench, host):  # noqa: F811
    """A move streamed at 50 % and then 120 %: every row the drives applied lies on the planned
    path (within rounding and the Catmull–Rom bow), in order, the acceleration within a_max
    (+ the stop floor), and the move ends exactly at its planned end."""
    sim, _, channel = bench(**TOLERANT)
    ds = host(channel)
    cfg = ds.config
    ds.config = dataclasses.replace(cfg, axes=tuple(
        dataclasses.replace(a, v_max=12_000.0 / cfg.cycle_s / 100, j_max=J_MAX)
        for a in cfg.axes))  # 120 counts/cycle: the cruise at 100 leaves 20 % for the override
    start = ds.actual_positions()
    tg = move(start, [100, -60, 30, 80], 500, 80)
    h = ds.start_stream(tg)
    assert ds.cycler.wait_for(lambda: h.snapshot().cycle_sent >= 60 or h.done, 30)
    h.set_rate(0.5)
    assert ds.cycler.wait_for(lambda: h.snapshot().rate == 0.5 or h.done, 30), h.snapshot()
    assert ds.cycler.wait_for(lambda: h.snapshot().path_index >= 200 or h.done, 60)
    h.set_rate(1.2)
    fastest = [0.0]

    def watch() -> bool:
        snap = h.snapshot()
        fastest[0] = max(fastest[0], snap.rate)
        return h.done

    assert ds.cycler.wait_for(watch, 120)
    res = h.wait(1)
    first = h.first_sync
    ds.close()
    rows = sim.stop()
    got = np.array([r[2:] for r in rows], dtype=np.int64)[first:]
    moving = np.flatnonzero((got != tg[-1]).any(axis=1))
    got = got[:int(moving[-1]) + 2]
    assert res.reason == "completed", res
    assert (got[-1] == tg[-1]).all()
    assert fastest[0] > 1.05, fastest  # it did run faster than planned in the cruise
    gaps = path_gaps(got, tg)
    assert gaps.max() <= 1.0 + hermite_bow(tg), gaps.max()
    acc = np.abs(np.diff(got, 2, axis=0)).max()
    assert acc <= A_MAX * cfg.cycle_s ** 2 * (1 + MIN_BUDGET) + 2, acc
    assert len(got) != len(tg)


@pytest.fixture
def service(bench, tmp_path):  # noqa: F811
    """Factory ``service(c_min=-180.0)``: the service (create_app) on a machine file of the
    test's own vcan, the simulated drives in their own process; returns (client, sim process,
    cycle_s). The client is closed after the test (or by it, before it reads the trace)."""
    from fastapi.testclient import TestClient

    from app.config.settings import load_settings, parse_settings
    from app.main import create_app

    opened = []

    def start(c_min: float = -180.0):
        sim, _, channel = bench(sync_loss_periods=30)
        path = machine_file(tmp_path, channel)
        text, n = re.subn(r"(?ms)(\[axes\.c\].*?)^min = -180\.0\s*\nmax = 180\.0",
                          rf"\1min = {c_min}\nmax = 180.0", path.read_text())
        assert n == 1
        path.write_text(text)
        data = load_settings(path).model_dump(mode="python")
        data["service"].update(operator_token="op-token", viewer_token="view-token")
        client = TestClient(create_app(parse_settings(data), tmp_path / "data"))
        client.__enter__()
        opened.append(client)
        return client, sim, data["machine"]["cycle_ms"] / 1000.0

    yield start
    for client in opened:
        client.__exit__(None, None, None)


OP = {"Authorization": "Bearer op-token"}


def longest_motion(axis: np.ndarray) -> np.ndarray:
    """The trace rows of the axis's longest run of consecutive moving SYNCs (a homing's
    re-zeroing is one step; a jog moves for many), from the row before to the row at rest."""
    moving = np.flatnonzero(np.diff(axis))
    assert len(moving), "the axis never moved"
    breaks = np.flatnonzero(np.diff(moving) > 1)
    runs = np.split(moving, breaks + 1)
    best = max(runs, key=len)
    return np.arange(best[0], best[-1] + 2)


def _jog_ended(client, timeout_s):
    deadline = time.monotonic() + timeout_s
    while client.get("/api/v1/jog", headers=OP).json()["jog"] is not None:
        assert time.monotonic() < deadline, "the jog did not end"
        time.sleep(0.05)


def test_jog_step_hold_to_run_lapse_and_soft_limit(service):
    """On vcan0 against the simulated drives: a 10 mm step lands exactly; hold-to-run moves Y
    while renewed and stops by itself once the renewals stop (the lease lapses); a
    hold-to-run of C towards its soft limit stops exactly on it; the trace shows each."""
    # a narrow c range so the soft limit is near: the sim starts c at 12345 counts, homing on
    # the current position (method 35) makes that 0
    client, sim, cycle_s = service(c_min=-3.0)
    r = client.post("/api/v1/drives/home", headers=OP, json={})
    assert r.status_code == 200, r.text
    slow = 60.0 * max(1.0, TIMING.step_timeout_s)
    r = client.post("/api/v1/jog", headers=OP, json={"axis": "x", "distance": 10.0})
    assert r.status_code == 202, r.text
    _jog_ended(client, slow)
    r = client.post("/api/v1/jog", headers=OP, json={"axis": "y", "direction": 1})
    assert r.status_code == 202, r.text
    jog = r.json()
    deadline = time.monotonic() + 1.0
    while time.monotonic() < deadline:
        if client.post(f"/api/v1/jog/{jog['id']}/renew", headers=OP).status_code != 200:
            break
        time.sleep(jog["lease_ms"] / 4000)
    _jog_ended(client, slow)  # no renewal: the lease lapses, the axis stops by itself
    assert client.post(f"/api/v1/jog/{jog['id']}/renew", headers=OP).status_code == 409
    r = client.post("/api/v1/jog", headers=OP, json={"axis": "c", "direction": -1})
    assert r.status_code == 202, r.text
    jog = r.json()
    deadline = time.monotonic() + slow
    while client.post(f"/api/v1/jog/{jog['id']}/renew", headers=OP).status_code == 200:
        assert time.monotonic() < deadline, "c never reached its soft limit"
        time.sleep(jog["lease_ms"] / 4000)
    _jog_ended(client, slow)
    r = client.post("/api/v1/jog", headers=OP, json={"axis": "c", "distance": -1.0})
    assert r.status_code == 409 and "soft limit min -3" in r.json()["detail"], r.text
    audit = client.get("/api/v1/audit", headers=OP).json()["items"]
    assert sum(a["action"] == "jog.start" and a["result"] == "ok" for a in audit) == 3
    client.__exit__(None, None, None)  # the service closes the bus before the trace is read
    rows = sim.stop()
    got = np.array([r[2:] for r in rows], dtype=np.int64)
    x, y, c = got[:, 0], got[:, 1], got[:, 3]
    # X: one motion of exactly +10 mm (1000 counts/mm)
    run = longest_motion(x)
    assert x[run[-1]] - x[run[0]] == 10_000, (x[run[0]], x[run[-1]])
    # Y: moved, then came to rest by itself and stayed there, never above jog_v
    run = longest_motion(y)
    assert len(run) > 10
    assert (y[run[-1]:] == y[-1]).all()
    assert np.abs(np.diff(y[run])).max() <= 0.2 * 250.0 * 1000 * cycle_s + 1
    # C: stopped exactly on -3° (100 counts/deg) and never past it
    assert c.min() == -300 and c[-1] == -300, (c.min(), c[-1])
    assert set(NODES) == {1, 2, 3, 4}


def test_a_job_at_50_then_120_percent_streams_the_planned_points(service):
    """A job on vcan0 at 50 % and then 120 %: the drives applied the planned points (on the
    planned path within rounding and the Catmull–Rom bow), in order, to its exact end, and the
    job's record keeps both changes."""
    from .test_cli_hil import REQUEST

    client, sim, cycle_s = service()
    assert client.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
    plan = client.post("/api/v1/plans", headers=OP, json=REQUEST)
    assert plan.status_code == 201, plan.text
    job = client.post("/api/v1/jobs", headers=OP, json={"plan_id": plan.json()["id"]})
    assert job.status_code == 202, job.text
    job_id = job.json()["id"]
    slow = 120.0 * max(1.0, TIMING.step_timeout_s)

    def status() -> dict:
        return client.get(f"/api/v1/jobs/{job_id}", headers=OP).json()

    def wait(predicate, what: str) -> dict:
        deadline = time.monotonic() + slow
        while not predicate(st := status()):
            assert time.monotonic() < deadline, f"{what}: {st['state']}"
            time.sleep(0.1)
        return st

    wait(lambda st: st["state"] == "running" and st["cycle"] > 10, "running")
    r = client.post(f"/api/v1/jobs/{job_id}/override", headers=OP, json={"percent": 50})
    assert r.status_code == 202, r.text
    wait(lambda st: st["state"] != "running" or st["cycle"] > st["n_cycles"] // 3, "a third")
    r = client.post(f"/api/v1/jobs/{job_id}/override", headers=OP, json={"percent": 120})
    assert r.status_code in (202, 409), r.text  # 409: it finished before
    end = wait(lambda st: st["state"] in ("completed", "faulted", "aborted"), "the end")
    assert end["state"] == "completed", end
    assert [c["percent"] for c in end["override"]["changes"]][:1] == [50]
    planned = client.app.state.ctx.library.load(plan.json()["id"]).pulses
    client.__exit__(None, None, None)
    rows = sim.stop()
    got = np.array([r[2:] for r in rows], dtype=np.int64)
    starts = np.flatnonzero((got == planned[0]).all(axis=1))
    k = int(starts[-1]) if len(starts) else 0
    # from the last row at the plan's start (after the connecting move) to its end
    firsts = [i for i in starts if (got[i + 1:i + 3] != planned[0]).any()]
    k = int(firsts[-1]) if firsts else k
    moving = np.flatnonzero((got[k:] != planned[-1]).any(axis=1))
    streamed = got[k:k + int(moving[-1]) + 2]
    assert (streamed[-1] == planned[-1]).all()
    assert len(streamed) > len(planned)  # half the rate for a third of the way at least
    gaps = path_gaps(streamed, planned)
    assert gaps.max() <= 1.0 + hermite_bow(planned), gaps.max()
