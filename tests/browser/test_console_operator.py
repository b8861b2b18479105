"""The operator's path through the console in a real browser: sign in, plan the README request,
see the preview, get a refused field's message next to the field, home, start a job, watch the
progress and the live dot move, hold → held, resume, abort (confirmed) → aborted."""
from __future__ import annotations

import json
from urllib.parse import urlparse

import httpx
import pytest

from tests.api.support import OP, OPERATOR

from .harness import boxes

pytestmark = pytest.mark.browser

README_MOLD = {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
               "height_mm": 300, "taper_mm": 0, "center_mm": [1000, 900], "rim_z_mm": 500}


def _field_value(page, path: str) -> str:
    return page.js("return document.getElementById(arguments[0]).value",
                   "f-" + path.replace(".", "-"))


def _set_field(page, path: str, value: str) -> None:
    el = page.el("#f-" + path.replace(".", "-"))
    el.clear()
    el.send_keys(value)


def _refused_at(page, path: str) -> str:
    """Plan the form and return the server's message shown next to the field ``path``."""
    page.click("#plan-submit")
    field = f'#plan-form .field[data-field="{path}"]'
    page.wait_for(lambda: page.text(f"{field} .err"), f"the message next to {path}")
    return page.text(f"{field} .err")


def _recipe(page, shape: str) -> None:
    """Choose the seed recipe of ``shape`` and wait for the form to be filled from it."""
    page.wait_for(lambda: page.el("#recipe").get_attribute("data-loaded") == "yes",
                  "the recipes listed")
    page.js("const s = document.getElementById('recipe');"
            "s.value = [...s.options].find(o => o.dataset.shape === arguments[0]).value;"
            "s.dispatchEvent(new Event('change'))", shape)
    page.wait_for(lambda: "as saved" in page.text("#recipe-state") and
                  page.js("return document.getElementById('f-mold-shape').value") == shape,
                  f"the form filled from the {shape} recipe")


def _home_and_start(page) -> None:
    """On the Job screen: Home, wait for every axis referenced, Start, wait for running."""
    page.click("#job-home")
    page.wait_for(lambda: page.el("#job-drives").get_attribute("data-referenced") == "all",
                  "every axis referenced")
    page.click("#job-start")
    page.wait_for(lambda: page.job_state() == "running", "state running")


def _plan(page) -> str:
    """Plan the form; the new plan's id once its result is shown (not a result shown before)."""
    before = page.text("#result-id") if page.visible("#plan-result") else ""
    page.click("#plan-submit")
    page.wait_for(lambda: page.visible("#plan-result") and page.text("#result-id") not in
                  ("", before), "the plan result")
    return page.text("#result-id")


def test_sign_in_plan_the_readme_request_and_see_the_preview(serve, browser_factory):
    page = browser_factory().open(serve.url + "/")
    assert page.visible("#signin") and not page.visible("#quickstop")
    page.shot("signin")
    page.sign_in(OPERATOR)
    assert page.text("#who") == "Operator"
    assert page.visible("#quickstop") and "not the emergency stop" in page.text("#quickstop").lower()
    # the first recipe is the README's request, field by field
    page.wait_for(lambda: "as saved" in page.text("#recipe-state"), "the first recipe loaded")
    for key, value in README_MOLD.items():
        if key == "center_mm":
            assert [page.js(f"return document.getElementById('f-mold-center_mm-{i}').value")
                    for i in (0, 1)] == ["1000", "900"]
        else:
            assert _field_value(page, f"mold.{key}") == str(value), key
    plan_id = _plan(page)
    assert plan_id.startswith("p-")
    summary = page.text("#result-summary")
    seconds = page.js("return fetch('/api/v1/plans/' + arguments[0], {credentials: 'same-origin'})"
                      ".then(r => r.json()).then(p => p.summary.duration_s)", plan_id)
    assert "5" in summary and f"{seconds:.1f} s" in summary and "mm" in summary
    assert "X jerk" in summary  # the binding limit, in words
    assert len(page.els("#result-layers tbody tr")) == 5
    # the server's preview (top view over the wall contour, v/a against limits) has loaded
    page.wait_for(lambda: page.el("#result-preview").get_attribute("data-drawn") == f"{plan_id}:en",
                  "the preview drawn")
    assert "layer 2: " in page.text("#result-preview") and page.els("#result-preview svg polygon")
    assert len(page.els("#result-side svg line.layer")) == 5
    # the coverage map: the wall unrolled, no gap, the layers' overlaps
    page.wait_for(lambda: page.el("#result-coverage").get_attribute("data-drawn")
                  == f"{plan_id}:en", "the coverage drawn")
    assert "no gap" in page.text("#result-coverage") and "2 passes" in page.text("#result-coverage")
    page.shot("planned", full=True)
    # in 中文 the drawing is fetched again in Chinese and drawn with the console's font
    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: page.el("#result-preview").get_attribute("data-drawn")
                  == f"{plan_id}:zh-CN", "the preview in 中文")
    assert "第 2 层" in page.text("#result-preview")
    page.wait_for(lambda: page.el("#result-coverage").get_attribute("data-drawn")
                  == f"{plan_id}:zh-CN", "the coverage in 中文")
    assert "无遗漏" in page.text("#result-coverage")
    page.wait_for(lambda: boxes(page) == [], "the coverage's Chinese without boxes")
    assert page.text("#result-warnings").startswith("层距取 55.000 mm")  # a warning by its code
    page.wait_for(lambda: boxes(page) == [], "the preview's Chinese without boxes")
    page.shot("planned-zh", full=True)
    page.js("const s = document.getElementById('lang'); s.value = 'en';"
            "s.dispatchEvent(new Event('change'))")
    # offline-capable: every resource came from the service itself, and the page is small
    entries = page.js("return performance.getEntriesByType('resource').map(e => "
                      "[e.name, e.initiatorType, e.transferSize, e.decodedBodySize])")
    hosts = {urlparse(name).netloc for name, *_ in entries}
    assert hosts == {urlparse(serve.url).netloc}, hosts
    assets = sum(size for name, kind, _, size in entries
                 if urlparse(name).path.startswith("/console/"))
    doc = page.js("return performance.getEntriesByType('navigation')[0].decodedBodySize")
    assert 0 < assets + doc < 300_000, assets + doc
    assert page.errors() == []
    # the plan list finds it by shape and deletes it (after a confirmation)
    page.click('nav button[data-screen="plans"]')
    page.js("const s = document.getElementById('plans-shape'); s.value = 'plum_blossom';"
            "s.dispatchEvent(new Event('change'))")
    row = f'//table[@id="plans-table"]//tr[td[2]="{plan_id}"]'
    page.wait_for(lambda: page.d.find_elements("xpath", row), "the plan in the list")
    page.shot("plans")
    page.d.find_element("xpath", row + '//button[contains(@class, "delete")]').click()
    page.wait_for(lambda: _alert(page), "the delete confirmation")
    page.d.switch_to.alert.accept()
    page.wait_for(lambda: not page.d.find_elements("xpath", row), "the plan gone from the list")


def _alert(page) -> bool:
    from selenium.common.exceptions import NoAlertPresentException

    try:
        _ = page.d.switch_to.alert
        return True
    except NoAlertPresentException:
        return False


def test_an_invalid_field_shows_the_servers_message_next_to_it(serve, browser_factory):
    page = browser_factory().open(serve.url + "/")
    page.sign_in(OPERATOR)
    _set_field(page, "mold.r0_mm", "-5")
    assert "greater than 0" in _refused_at(page, "mold.r0_mm")
    field = '#plan-form .field[data-field="mold.r0_mm"]'
    assert "invalid" in page.el(field).get_attribute("class")
    assert page.js("return document.activeElement.id") == "f-mold-r0_mm"
    page.shot("r0-refused")
    # a rule between fields (the model's own check) lands on the field it names, the old
    # message is gone
    _set_field(page, "mold.r0_mm", "500")
    _set_field(page, "mold.amplitude_mm", "600")
    page.click("#plan-submit")
    amp = '#plan-form .field[data-field="mold.amplitude_mm"]'
    page.wait_for(lambda: page.text(f"{amp} .err"), "the message next to amplitude_mm")
    assert "must be < r0_mm" in page.text(f"{amp} .err")
    assert page.text(f"{field} .err") == ""
    assert not page.visible("#plan-result")
    page.shot("amplitude-refused")


def test_home_start_watch_hold_resume_abort(serve, browser_factory):
    page = browser_factory().open(serve.url + "/")
    page.sign_in(OPERATOR)
    plan_id = _plan(page)
    page.click("#plan-startjob")
    page.wait_for(lambda: page.visible("#job-start"), "the job screen")
    page.wait_for(lambda: page.js("return document.getElementById('job-plan').value") == plan_id,
                  "the new plan selected")
    _home_and_start(page)

    def percent() -> float:
        text = page.text("#job-percent").replace("%", "").replace(",", "").strip()
        return float(text) if text not in ("", "—") else 0.0

    def dot() -> tuple[str, str]:
        c = page.el("#job-top circle.dot")
        return c.get_attribute("cx"), c.get_attribute("cy")

    first_pct = percent()
    page.wait_for(lambda: percent() > first_pct, "the progress to move")
    first_dot = dot()
    page.wait_for(lambda: dot() != first_dot, "the live dot to move")
    page.wait_for(lambda: page.text("#job-layer").startswith("1 of 5"), "layer 1 of 5")
    page.wait_for(lambda: page.js("return window.__console.stats.progress") >= 10,
                  "ten progress events")
    page.wait_for(lambda: page.js("return document.querySelector('#job-top path.done')"
                                  ".getAttribute('d').length") > 20, "the completed part drawn")
    assert "s" in page.text("#job-eta") and "s" in page.text("#job-elapsed")
    page.shot("running")

    page.click("#job-hold")
    page.wait_for(lambda: page.job_state() == "held", "state held")
    held_pct = percent()
    assert page.el("#job-resume").is_enabled() and not page.el("#job-hold").is_enabled()
    page.shot("held")

    page.click("#job-resume")
    page.wait_for(lambda: page.job_state() == "running", "running again")
    page.wait_for(lambda: percent() > held_pct, "the progress to move after resume")

    page.click("#job-abort")  # asks first; cancel keeps the job running
    page.wait_for(lambda: page.visible("#abort-dialog"), "the abort confirmation")
    page.shot("abort-confirm")
    page.click("#abort-no")
    page.wait_for(lambda: not page.visible("#abort-dialog"), "the dialog to close")
    assert page.job_state() == "running"
    page.click("#job-abort")
    page.click("#abort-yes")
    page.wait_for(lambda: page.job_state() == "aborted", "state aborted")
    page.shot("aborted")
    assert page.errors() == []


def test_a_wavy_plum_is_refused_at_the_facing_field_and_plans_with_a_tolerance(serve,
                                                                                browser_factory):
    """An 8-petal plum on the ±180° C: the refusal lands on the facing tolerance and names the
    tolerance that plans it; with 12° it plans and the result shows the facing error, overall
    against its limit and per layer with where it is."""
    page = browser_factory().open(serve.url + "/")
    page.sign_in(OPERATOR)
    _set_field(page, "mold.petals", "8")
    assert "at least 6.7" in _refused_at(page, "cleaning.max_facing_error_deg")
    assert not page.visible("#plan-result")
    page.shot("facing-refused")
    _set_field(page, "cleaning.max_facing_error_deg", "12")
    _plan(page)
    summary = page.text("#result-summary")
    assert "Worst facing error" in summary and "limit 12" in summary, summary
    assert "6.6" in summary, summary                     # 6.65° where C holds at ±180°
    layers = page.text("#result-layers")
    assert "Facing error" in layers and " at " in layers, layers
    page.shot("facing-planned")
    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: "最大朝向误差" in page.text("#result-summary"), "the summary in Chinese")
    assert "朝向误差" in page.text("#result-layers")
    page.shot("facing-planned-zh")
    for lang in ("zh", "en"):                  # the wider layer table fits the smaller panel
        page.js(f"const s = document.getElementById('lang'); s.value = '{lang}';"
                "s.dispatchEvent(new Event('change'))")
        page.d.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", {
            "width": 1024, "height": 768, "deviceScaleFactor": 1, "mobile": False})
        wide = page.js("return document.documentElement.scrollWidth > window.innerWidth")
        page.shot(f"facing-planned-{lang}-1024")
        assert not wide, lang


def test_a_brush_too_large_for_the_corners_is_refused_then_goes_round_them(serve,
                                                                         browser_factory):
    """The rectangle preset (corners of 120 mm) under a 260 mm brush: refused at the brush
    naming the box that allows it; with the box ticked it plans, and the summary, the layer
    table and the coverage map show the corners left, in both languages and at the panel's
    size."""
    page = browser_factory().open(serve.url + "/")
    page.sign_in(OPERATOR)
    _recipe(page, "rounded_rectangle")
    _set_field(page, "cleaning.brush_diameter_mm", "260")
    why = _refused_at(page, "cleaning.brush_diameter_mm")
    assert "allow_uncleaned" in why and "strictly less than 240" in why, why
    page.shot("corners-refused")
    box = page.el("#f-cleaning-allow_uncleaned")
    assert not box.is_selected()
    page.click("#f-cleaning-allow_uncleaned")
    assert box.is_selected()
    _plan(page)
    summary = page.text("#result-summary")
    assert "Corners left uncleaned" in summary and "m²" in summary, summary
    assert "Corners left" in page.text("#result-layers")
    page.wait_for(lambda: "of which corners the brush" in page.text("#result-coverage"),
                  "the corners on the coverage map")
    page.shot("corners-planned")
    page.js("document.getElementById('result-coverage').scrollIntoView()")
    page.shot("corners-coverage")
    for lang, words in (("zh", "未清扫的角落"), ("en", "Corners left uncleaned")):
        page.js(f"const s = document.getElementById('lang'); s.value = '{lang}';"
                "s.dispatchEvent(new Event('change'))")
        page.wait_for(lambda w=words: w in page.text("#result-summary"), f"the summary in {lang}")
        page.d.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", {
            "width": 1024, "height": 768, "deviceScaleFactor": 1, "mobile": False})
        page.shot(f"corners-planned-{lang}-1024")
        assert not page.js("return document.documentElement.scrollWidth > window.innerWidth")
    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: "其中刷子够不到的角落" in page.text("#result-coverage"),
                  "the map in Chinese")
    page.js("document.getElementById('result-coverage').scrollIntoView()")
    page.shot("corners-coverage-zh")
    assert [e for e in page.errors() if "422" not in e] == []   # the refusal is a 422


def test_recipe_to_plan_to_job_with_a_new_recipe_and_a_new_version(serve, browser_factory,
                                                                   tmp_path):
    """From a seed recipe, a changed field saved as a new recipe, planned (the result names it),
    changed again and saved as its version 2, planned again; the plans list names each plan's
    version, and a job started from the result runs that version."""
    page = browser_factory().open(serve.url + "/")
    page.sign_in(OPERATOR)
    _recipe(page, "round")
    _set_field(page, "cleaning.feed_mm_s", "150")
    assert "changed here" in page.text("#recipe-state")
    page.el("#recipe-name").send_keys("Round 900 slow")
    page.click("#recipe-new")
    page.wait_for(lambda: "Round 900 slow v1, as saved" in page.text("#recipe-state"),
                  "the new recipe chosen")
    first = _plan(page)
    assert page.text("#result-recipe") == "from recipe Round 900 slow v1"
    page.shot("recipe-planned")
    _set_field(page, "cleaning.feed_mm_s", "140")
    page.click("#recipe-version")
    page.wait_for(lambda: "Round 900 slow v2, as saved" in page.text("#recipe-state"),
                  "version 2 saved")
    assert page.el("#recipe-export").get_attribute("href").endswith("/export?version=2")
    second = _plan(page)
    assert page.text("#result-recipe") == "from recipe Round 900 slow v2"
    page.click('nav button[data-screen="plans"]')
    page.wait_for(lambda: second in page.text("#plans-table tbody"), "the plans list")
    text = page.text("#plans-table tbody")
    assert "Round 900 slow v2" in text and "Round 900 slow v1" in text, text
    page.shot("recipe-plans")
    # the job: from the result of version 2
    page.click("#plans-table tbody tr button")           # newest first: version 2's plan
    page.wait_for(lambda: page.text("#result-id") == second, "the plan opened")
    assert "as saved" in page.text("#recipe-state")
    page.click("#plan-startjob")
    page.wait_for(lambda: page.visible("#job-start"), "the job screen")
    page.wait_for(lambda: "Round 900 slow v2" in page.js(
        "const s = document.getElementById('job-plan'); return s.options[s.selectedIndex].text"),
        "the plan chosen by its recipe")
    _home_and_start(page)
    jobs = httpx.get(f"{serve.url}/api/v1/jobs", headers=OP, timeout=10.0).json()["items"]
    assert jobs[0]["recipe"]["name"] == "Round 900 slow" and jobs[0]["recipe"]["version"] == 2
    assert jobs[0]["plan_id"] == second != first
    page.click("#job-abort")
    page.click("#abort-yes")
    page.wait_for(lambda: page.job_state() == "aborted", "state aborted")
    page.click('nav button[data-screen="plan"]')
    # an exported file, renamed, comes back as a new recipe (the file input is ours to fill:
    # the browser's own dialog cannot be driven headless)
    rid = jobs[0]["recipe"]["id"]
    exported = httpx.get(f"{serve.url}/api/v1/recipes/{rid}/export", headers=OP,
                         timeout=10.0).json()
    exported["name"] = "Round 900 slow (copy)"
    path = tmp_path / "recipe.json"
    path.write_text(json.dumps(exported))
    page.js("document.getElementById('recipe-import').hidden = false")
    page.el("#recipe-import").send_keys(str(path))
    page.wait_for(lambda: "Round 900 slow (copy) v1, as saved" in page.text("#recipe-state"),
                  "the imported recipe chosen")
    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: page.text("#plan-submit") == "规划", "the Plan screen in Chinese")
    page.shot("recipe-zh")
    assert [e for e in page.errors() if "422" not in e] == []
