"""The Production screen as an operator uses it, against a real ``moldclean serve``: a job run
from a recipe is a mold of that recipe in the shift's row, with its cycle time; a brush change
is recorded from the screen and shown; both languages at the panel's size."""
from __future__ import annotations

import time

import httpx
import pytest

from tests.api.support import OP, OPERATOR

pytestmark = pytest.mark.browser


def _run_recipe(api: str) -> dict:
    """The round seed made small (two layers), saved as a recipe, planned and run."""
    seeds = httpx.get(f"{api}/recipes", headers=OP, timeout=10.0).json()["items"]
    seed = next(r for r in seeds if r["shape"] == "round")
    request = httpx.get(f"{api}/recipes/{seed['id']}", headers=OP, timeout=10.0).json()["request"]
    request["mold"].update(height_mm=140, taper_mm=0)
    made = httpx.post(f"{api}/recipes", headers=OP, timeout=10.0,
                      json={"name": "Small round", "request": request})
    assert made.status_code == 201, made.text
    rnd = made.json()
    plan = httpx.post(f"{api}/recipes/{rnd['id']}/plan", headers=OP, json={}, timeout=120.0)
    assert plan.status_code == 201, plan.text
    assert httpx.post(f"{api}/drives/home", headers=OP, json={}, timeout=60.0).status_code == 200
    job = httpx.post(f"{api}/jobs", headers=OP, json={"plan_id": plan.json()["id"]}, timeout=30.0)
    assert job.status_code == 202, job.text
    deadline = time.monotonic() + 300
    while time.monotonic() < deadline:       # the job's own pace: its planned duration
        state = httpx.get(f"{api}/jobs/{job.json()['id']}", headers=OP, timeout=10.0).json()
        if state["state"] in ("completed", "faulted", "aborted"):
            break
        time.sleep(0.5)
    assert state["state"] == "completed", state
    return rnd


def test_a_recipe_job_is_counted_and_a_brush_change_recorded(own_serve, browser_factory):
    api = f"{own_serve.url}/api/v1"
    rnd = _run_recipe(api)
    page = browser_factory().open(own_serve.url + "/")
    page.sign_in(OPERATOR)
    page.click('nav button[data-screen="production"]')
    page.wait_for(lambda: rnd["name"] in page.text("#production-shifts tbody"),
                  "the mold in its shift's row")
    text = page.text("#production-shifts tbody")
    assert f"{rnd['name']} v1: 1" in text and "mean" in text and "Running" in text, text
    assert rnd["name"] in page.text("#production-days-table tbody")
    assert "no change recorded" in page.text("#brush-life")
    page.shot("production")
    page.el("#brush-diameter").send_keys("79.2")
    page.click("#brush-change")
    page.wait_for(lambda: "79.2 mm" in page.text("#brush-life"), "the new brush shown")
    assert "0.0 h" in page.text("#brush-life")
    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.click('nav button[data-screen="production"]')
    page.wait_for(lambda: "按班次" in page.text("#production"), "the screen in Chinese")
    page.wait_for(lambda: "平均" in page.text("#production-shifts tbody"), "the rows in Chinese")
    page.shot("production-zh")
    assert not page.js("return document.documentElement.scrollWidth > window.innerWidth")
    audit = httpx.get(f"{api}/audit", headers=OP, timeout=10.0).json()["items"]
    assert any(a["action"] == "brush.change" and a["target"] == "79.2" for a in audit)
    assert page.errors() == []
