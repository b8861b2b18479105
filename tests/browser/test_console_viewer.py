"""A viewer in the console: sees the machine, gets no operator control, and a forged operator
call from the viewer's own session (with and without its CSRF token) is refused by the server;
the labels switch to Simplified Chinese."""
from __future__ import annotations

import httpx
import pytest

from tests.api.support import OP, VIEWER
from tests.planning.plan_fixtures import request_body

pytestmark = pytest.mark.browser

FORGE = """
const [method, path, body, withCsrf] = arguments;
const csrf = (await (await fetch('/api/v1/session')).json()).csrf_token;
const headers = {'Content-Type': 'application/json'};
if (withCsrf) headers['X-CSRF-Token'] = csrf;
const r = await fetch('/api/v1' + path, {method, headers, credentials: 'same-origin',
                                         body: body === null ? undefined : JSON.stringify(body)});
return [r.status, await r.json()];
"""


def test_viewer_sees_no_operator_control_and_forged_calls_are_refused(serve, browser_factory):
    plan = httpx.post(f"{serve.url}/api/v1/plans", headers=OP, json=request_body("round"),
                      timeout=120.0)
    assert plan.status_code == 201, plan.text
    page = browser_factory().open(serve.url + "/")
    page.sign_in(VIEWER)
    assert page.text("#who") == "Viewer (read only)"
    controls = ["#quickstop", "#plan-submit", "#job-start", "#job-home", "#job-hold",
                "#job-resume", "#job-abort", "#job-reset", "#drives-home", "#drives-reset",
                "#compare-go", "#recipe-version", "#recipe-new", "#recipe-name", "#recipe-import-pick",
                "#brush-change", "#brush-diameter"]
    for screen in ("plan", "job", "drives", "production"):
        page.click(f'nav button[data-screen="{screen}"]')
        page.wait_for(lambda screen=screen: page.visible(f"#{screen}"), f"the {screen} screen")
        shown = [c for c in controls if page.visible(c)]
        assert shown == [], (screen, shown)
    page.wait_for(lambda: len(page.els("#drives-tiles .tile")) == 4, "the four drive tiles")
    assert [a for a in "xyzc" if page.visible(f"#drives-home-{a}")] == []   # no tile's Home
    page.shot("viewer-drives")
    # the viewer can still read everything: open the plan from the list
    page.click('nav button[data-screen="plans"]')
    page.wait_for(lambda: len(page.els("#plans-table tbody tr")) >= 1, "the plan list")
    page.click("#plans-table tbody tr button")
    page.wait_for(lambda: page.visible("#plan-result") and page.text("#result-id") ==
                  plan.json()["id"], "the opened plan")
    page.shot("viewer-plan")

    attempts = [("POST", "/quick-stop", None), ("POST", "/drives/home", {}),
                ("POST", "/drives/z/home", {}),
                ("POST", "/recipes", {"name": "v", "request": request_body("round")}),
                ("POST", "/brush/change", {"diameter_mm": 70}),
                ("POST", "/jobs", {"plan_id": plan.json()["id"]}),
                ("POST", "/plans", request_body("round"))]
    for method, path, body in attempts:
        status, answer = page.d.execute_script(FORGE, method, path, body, True)
        assert (status, answer["error"]) == (403, "forbidden"), (path, status, answer)
        status, answer = page.d.execute_script(FORGE, method, path, body, False)
        assert (status, answer["error"]) == (403, "csrf_refused"), (path, status, answer)
    # nothing moved: no job was started, the drives were not homed
    assert httpx.get(f"{serve.url}/api/v1/jobs", headers=OP).json()["items"] == []
    drives = httpx.get(f"{serve.url}/api/v1/drives", headers=OP).json()["drives"]
    assert not any(d["referenced"] for d in drives)
    # the history screens read fine for a viewer (a refused role is not a motion command: it
    # never reaches the audit log, which records what was attempted by those allowed to)
    page.click('nav button[data-screen="alarms"]')
    page.wait_for(lambda: page.text("#alarms-audit tbody") != "", "the audit log table")
    page.click('nav button[data-screen="machine"]')
    page.wait_for(lambda: len(page.els("#machine-axes tbody tr")) == 4, "the machine's axes")
    page.shot("viewer-machine")
    page.js("document.getElementById('lang').value = 'zh';"
            "document.getElementById('lang').dispatchEvent(new Event('change'))")
    page.wait_for(lambda: page.text('nav button[data-screen="job"]') == "作业", "Chinese labels")
    assert page.text("#who") == "查看者（只读）"
    # the labels are drawn with the shipped subset font (a panel PC may have no CJK font)
    page.wait_for(lambda: page.js("return [...document.fonts].some(f => f.family.includes("
                                  "'MoldcleanSC') && f.status === 'loaded')"),
                  "the shipped Chinese font loaded")
    page.shot("viewer-zh")
