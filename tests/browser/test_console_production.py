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


def _job_status(api: str, job_id: str) -> dict:
    return httpx.get(f"{api}/jobs/{job_id}", headers=OP, timeout=10.0).json()


def _wait(predicate, what: str, timeout: float = 120.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = predicate()
        if value:
            return value
        time.sleep(0.2)
    raise AssertionError(f"timed out waiting for {what}")


def test_teach_four_touches_while_held_on_the_wall_then_fit_and_plan(own_serve,
                                                                      browser_factory):
    """The README plum's job held four times on its contour (the brush against the wall): a
    wall touch taught from the Plan screen each time; Fit and plan finds the recipe's own
    placement (the job ran there) and plans it, and the result says so; in Chinese too."""
    api = f"{own_serve.url}/api/v1"
    page = browser_factory().open(own_serve.url + "/")
    page.sign_in(OPERATOR)
    page.wait_for(lambda: "as saved" in page.text("#recipe-state"), "the first recipe loaded")
    plum = page.js("return document.getElementById('recipe').value")
    plan = httpx.post(f"{api}/recipes/{plum}/plan", headers=OP, json={}, timeout=120.0).json()
    assert httpx.post(f"{api}/drives/home", headers=OP, json={}, timeout=60.0).status_code == 200
    job = httpx.post(f"{api}/jobs", headers=OP, json={"plan_id": plan["id"]}, timeout=30.0).json()
    page.click("#placement summary")
    page.wait_for(lambda: page.visible("#touch-wall"), "the touch buttons")
    last = 0.0
    for k in range(4):
        _wait(lambda past=last: _job_status(api, job["id"]).get("layer") is not None and
              _job_status(api, job["id"])["percent"] > past + 10, f"the job past {last + 10} %")
        httpx.post(f"{api}/jobs/{job['id']}/hold", headers=OP, timeout=30.0)
        _wait(lambda: _job_status(api, job["id"])["state"] == "held", "the job held")
        page.click("#touch-wall")
        page.wait_for(lambda n=k + 1: len(page.els("#touch-table tbody tr")) == n, f"touch {k + 1}")
        last = _job_status(api, job["id"])["percent"]
        httpx.post(f"{api}/jobs/{job['id']}/resume", headers=OP, timeout=30.0)
    httpx.post(f"{api}/jobs/{job['id']}/abort", headers=OP, timeout=30.0)
    _wait(lambda: _job_status(api, job["id"])["state"] == "aborted", "the job aborted")
    assert "4 wall touches" in page.text("#touch-count")
    before = page.text("#result-id") if page.visible("#plan-result") else ""
    page.click("#touch-fit")
    page.wait_for(lambda: "Fitted" in page.text("#touch-result"), "the fit")
    page.wait_for(lambda: page.visible("#plan-result") and page.text("#result-id") not in
                  ("", before), "the plan at the fit")
    fit_text = page.text("#touch-result")
    assert "centre (1,000." in fit_text or "centre (999." in fit_text, fit_text
    assert page.text("#result-recipe").startswith("from recipe Plum blossom")
    residuals = [r.text.split("\n") for r in page.els("#touch-table tbody tr")]
    assert len(residuals) == 4
    record = httpx.get(f"{api}/plans/{page.text('#result-id')}", headers=OP, timeout=10.0).json()
    assert record["request"]["mold"]["center_mm"] == pytest.approx([1000, 900], abs=1.0)
    page.shot("placement-fitted")
    page.js("document.getElementById('placement').scrollIntoView()")
    page.shot("placement-touches")
    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: "模具实际位置" in page.text("#placement summary"), "Chinese")
    page.wait_for(lambda: "已拟合" in page.text("#touch-result") and "模壁" in
                  page.text("#touch-table tbody"), "the touches and the fit in Chinese")
    page.js("document.getElementById('placement').scrollIntoView()")
    page.shot("placement-zh")
    assert page.errors() == []
