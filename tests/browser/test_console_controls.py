"""Every control of the Job screen as an operator uses it, in a real browser against a real
``moldclean serve``: the next step and the interlocks (each disabled command says why), the plan
selector, layers counted from 1, the positions readout, QUICK STOP (the screen stays), and a
drive fault → reset → home → resume after which the screen follows the job and Hold works;
the alarms it raised go active → acknowledged → cleared."""
from __future__ import annotations

import os
import signal
from pathlib import Path

import httpx
import pytest

from tests.api.support import OP, OPERATOR, children

from .harness import Serve, readme_plan_homed

pytestmark = pytest.mark.browser



def motion_process(serve: Serve) -> int:
    """The service's motion process: the child that loaded the native cycle core."""
    for pid in children(serve.proc.pid):
        try:
            if "_cyclecore" in Path(f"/proc/{pid}/maps").read_text():
                return pid
        except OSError:
            continue
    raise AssertionError("no motion process among the service's children")


def why(page, css: str) -> str:
    return page.el(css).get_attribute("data-why") or ""


def step(page, name: str) -> str:
    return page.el(f'#job-guide [data-step="{name}"]').get_attribute("data-state")


def job_screen(page) -> None:
    page.click('nav button[data-screen="job"]')
    page.wait_for(lambda: page.visible("#job"), "the job screen")


def test_guide_interlocks_selector_layers_positions_and_quick_stop(own_serve, browser_factory):
    api = f"{own_serve.url}/api/v1"
    page = browser_factory().open(own_serve.url + "/")
    page.sign_in(OPERATOR)
    job_screen(page)
    # nothing chosen, nothing referenced: Start says why, the guide's next step is the plan
    page.wait_for(lambda: why(page, "#job-start") == "why.no_plan", "Start refused: no plan")
    assert page.js("return document.getElementById('job-plan').value") == ""
    assert step(page, "plan") == "next" and page.text("#job-why") == "Choose a plan first."
    page.shot("no-plan")

    # plan on the Plan screen, then compare (a newer plan): the Job screen keeps the first
    page.click('nav button[data-screen="plan"]')
    page.click("#plan-submit")
    page.wait_for(lambda: page.visible("#plan-result") and page.text("#result-id"), "the plan")
    planned = page.text("#result-id")
    where = page.js("const r = document.getElementById('plan-startjob').getBoundingClientRect();"
                    "return [r.top, r.bottom, window.innerHeight, window.scrollY]")
    assert where[0] >= 0 and where[1] <= where[2], ("Start a job not on screen", where)
    page.js("document.getElementById('compare-method').value = 'linear'")
    page.click("#compare-go")
    page.wait_for(lambda: len(page.els("#compare-table tr")) == 4, "the comparison")
    newest = httpx.get(f"{api}/plans?limit=1", headers=OP).json()["items"][0]["id"]
    assert newest != planned
    job_screen(page)
    page.wait_for(lambda: page.js("return document.getElementById('job-plan').value") == planned,
                  "the planned (not the compared) plan selected")
    page.wait_for(lambda: why(page, "#job-start") == "why.unreferenced", "Start refused: homing")
    assert step(page, "plan") == "done" and step(page, "home") == "next"
    assert "not referenced" in page.text("#job-why")
    page.shot("home-next")

    page.click("#job-home")
    page.wait_for(lambda: why(page, "#job-start") == "", "Start enabled after homing")
    assert step(page, "start") == "next"
    # layers counted from 1: start at layer 2 of 5
    page.el("#job-layer-start").send_keys("2")
    page.click("#job-start")
    page.wait_for(lambda: page.job_state() == "running", "running")
    job = httpx.get(f"{api}/jobs?limit=1", headers=OP).json()["items"][0]
    assert job["start_layer"] == 1 and job["plan_id"] == planned
    page.wait_for(lambda: page.text("#job-layer").startswith("2 of 5"), "layer 2 of 5")
    # while it runs: Home, Reset and Start are interlocked, each with its reason
    for css in ("#job-home", "#job-reset", "#job-start"):
        page.wait_for(lambda css=css: why(page, css) == "why.job_active", f"{css} interlocked")
        assert not page.el(css).is_enabled()
    # the actual positions in large type, updated from the progress events (10 Hz)
    x0 = page.text("#pos-x")
    n0 = page.js("return window.__console.stats.positions")
    p0 = page.js("return window.__console.stats.progress")
    page.wait_for(lambda: page.js("return window.__console.stats.progress") >= p0 + 20,
                  "twenty progress events")
    assert page.js("return window.__console.stats.positions") - n0 >= 20
    assert page.text("#pos-x") != x0 and page.text("#pos-x").endswith("mm")
    assert page.text("#pos-c").endswith("°")
    assert page.js("const c = document.querySelector('#job-top circle.dot');"
                   "const v = c.ownerSVGElement.viewBox.baseVal;"
                   "return +c.getAttribute('cx') >= 0 && +c.getAttribute('cx') <= v.width"
                   " && +c.getAttribute('cy') >= 0 && +c.getAttribute('cy') <= v.height")
    assert page.els("#job-top .scalebar") and page.els("#job-top .arrow")
    page.shot("running")

    # QUICK STOP: the screen stays, the job stops along its path, the message can be dismissed
    page.click("#quickstop")
    page.wait_for(lambda: page.visible("#flash") and "Quick stop" in page.text("#flash-text"),
                  "the quick-stop message")
    assert page.visible("#job") and page.visible("#job-live")
    page.wait_for(lambda: page.job_state() == "aborted", "the job aborted")
    assert page.text("#job-reason") == "Quick stop by operator: stopped along the path"
    page.shot("quick-stopped")
    page.click("#flash-close")
    page.wait_for(lambda: not page.visible("#flash"), "the message dismissed")
    assert page.visible("#job")
    assert page.errors() == []


def test_fault_reset_home_resume_then_hold_and_the_alarms(own_serve, browser_factory):
    api = f"{own_serve.url}/api/v1"
    plan_id = readme_plan_homed(api)
    page = browser_factory().open(own_serve.url + "/")
    page.sign_in(OPERATOR)
    job_screen(page)
    page.wait_for(lambda: page.js("return document.getElementById('job-plan').value") == "",
                  "no plan preselected")
    page.js(f"const s = document.getElementById('job-plan'); s.value = '{plan_id}';"
            "s.dispatchEvent(new Event('change'))")
    page.click("#job-start")
    page.wait_for(lambda: page.job_state() == "running", "running")
    page.wait_for(lambda: page.js("return window.__console.stats.progress") >= 5, "progress")

    os.kill(motion_process(own_serve), signal.SIGKILL)  # the drive layer dies mid-job
    page.wait_for(lambda: page.job_state() == "faulted", "the job faulted")
    page.wait_for(lambda: page.el("#alarm-count").get_attribute("data-count") != "0",
                  "the unacknowledged alarm counted in the header")
    page.wait_for(lambda: why(page, "#job-start") == "why.drives_fault", "Start: reset first")
    page.shot("faulted")
    # the service's reasons in the operator's words, in both languages (the API's sentence,
    # with its endpoints, stays the API's)
    reason = httpx.get(f"{api}/drives", headers=OP).json()
    assert "POST /api/v1" in reason["reason"] and reason["reason_code"]
    page.wait_for(lambda: "Reset drives" in page.text("#job-drives"), "the drives' reason in words")
    assert "POST" not in page.text("#job-drives") and page.text("#job-reason")
    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: "复位驱动器" in page.text("#job-drives"), "the drives' reason in 中文")
    assert page.text("#job-reason").startswith(("驱动器故障", "被服务停止")), page.text("#job-reason")
    page.shot("faulted-zh")
    page.js("const s = document.getElementById('lang'); s.value = 'en';"
            "s.dispatchEvent(new Event('change'))")
    page.click("#alarm-count")
    page.wait_for(lambda: page.els("#alarms-faults tr.active_unacknowledged"), "the active alarm")
    assert page.text("#alarms-faults tr.active_unacknowledged td:nth-child(5)").startswith(
        ("Drive fault", "Stopped by the service"))
    page.shot("alarm-active")
    job_screen(page)
    page.click("#job-reset")
    page.wait_for(lambda: why(page, "#job-home") == "", "Home possible after the reset")
    page.click("#job-home")
    page.wait_for(lambda: why(page, "#job-resume") == "", "Resume possible after homing")
    page.click("#job-resume")
    page.wait_for(lambda: page.job_state() == "running", "running again")
    # the screen follows the resumed job: it stays running while the progress moves (a stream
    # replayed from its first event would show the old "faulted" again)
    seen = set()
    p0 = page.js("return window.__console.stats.progress")

    def progressed() -> bool:
        seen.add(page.job_state())
        return page.js("return window.__console.stats.progress") >= p0 + 20

    page.wait_for(progressed, "twenty progress events after the resume")
    assert seen == {"running"}, seen
    assert float(page.text("#job-percent").replace("%", "").strip()) > 0
    page.click("#job-hold")
    page.wait_for(lambda: page.job_state() == "held", "held")
    page.shot("held-after-resume")

    # the alarm: its condition cleared by the reset, it waits for an acknowledgement
    page.click('nav button[data-screen="alarms"]')
    page.wait_for(lambda: page.els("#alarms-faults tr.cleared_unacknowledged"), "cleared, unacked")
    page.click("#alarms-faults tr.cleared_unacknowledged button.ack")
    page.wait_for(lambda: page.els("#alarms-faults tr.normal")
                  and not page.els("#alarms-faults button.ack"), "the alarm acknowledged")
    page.wait_for(lambda: page.el("#alarm-count").get_attribute("data-count") == "0",
                  "the header count back to 0")
    audit = httpx.get(f"{api}/audit", headers=OP).json()["items"]
    assert any(a["action"] == "acknowledge_alarms" and a["result"] == "ok" for a in audit)
    page.shot("alarm-acknowledged")
    assert all("Failed to load resource" in e for e in page.errors()), page.errors()


def test_a_frozen_service_is_shown_and_every_command_waits(own_serve, browser_factory):
    import time

    page = browser_factory().open(own_serve.url + "/")
    page.sign_in(OPERATOR)
    job_screen(page)
    page.wait_for(lambda: why(page, "#job-home") == "", "Home enabled")
    own_serve.proc.send_signal(signal.SIGSTOP)
    try:
        t0 = time.monotonic()
        page.wait_for(lambda: "abnormal" in page.el("#conn").get_attribute("class"),
                      "the frozen service shown")
        shown_s = time.monotonic() - t0
        assert why(page, "#job-home") == "why.offline" and not page.el("#job-home").is_enabled()
        assert page.el("#quickstop").is_enabled()  # a stop is never interlocked
        page.shot("frozen")
    finally:
        own_serve.proc.send_signal(signal.SIGCONT)
    page.wait_for(lambda: page.text("#conn") == "Connected", "the connection back")
    page.wait_for(lambda: why(page, "#job-home") == "", "Home enabled again")
    # POLL 0.5 s + request timeout 1.2 s: the freeze shows within 2 s; the browser and this
    # test share a loaded machine, so the bound asserted has room
    assert shown_s < 4.0, shown_s
    print(f"frozen service shown after {shown_s:.2f} s")


def test_each_drive_tile_homes_its_own_axis(own_serve, browser_factory):
    """The Drives screen: a tile's Home references that axis only; Home all then the rest; the
    buttons in both languages at the panel's size."""
    api = f"{own_serve.url}/api/v1"
    page = browser_factory().open(own_serve.url + "/")
    page.sign_in(OPERATOR)
    page.click('nav button[data-screen="drives"]')
    page.wait_for(lambda: len(page.els("#drives-tiles .tile")) == 4, "the four drive tiles")
    page.wait_for(lambda: page.visible("#drives-home-z") and
                  page.el("#drives-home-z").is_enabled(), "Z's own Home")
    assert page.text("#drives-home-z") == "Home Z" and page.text("#drives-home") == "Home all"

    def referenced() -> dict[str, bool]:
        drives = httpx.get(f"{api}/drives", headers=OP, timeout=10.0).json()["drives"]
        return {d["axis"]: d["referenced"] for d in drives}

    page.click("#drives-home-z")
    page.wait_for(lambda: referenced()["z"], "Z referenced")
    assert referenced() == {"x": False, "y": False, "z": True, "c": False}
    page.wait_for(lambda: "abnormal" not in (page.el('#drives-tiles .tile[data-axis="z"] .kv:nth-of-type(5)')
                                             .get_attribute("class") or ""), "Z's tile referenced")
    page.shot("home-z")
    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: page.text("#drives-home") == "全部回零", "Home all in Chinese")
    page.click("#drives-home")
    page.wait_for(lambda: all(referenced().values()), "every axis referenced")
    page.wait_for(lambda: page.text("#drives-home-x") == "X 轴回零", "a tile's Home in Chinese")
    page.shot("home-all-zh")
    assert not page.js("return document.documentElement.scrollWidth > window.innerWidth")
    assert page.errors() == []
