"""Hands on the machine in a real browser against a real ``moldclean serve``: the Drives
screen's jog (hold-to-run: pressing moves, releasing / leaving the button / the page losing
focus stops; a step moves exactly its size) and the Job screen's feed override (−10 %, +10 %,
back to 100 %), both languages at the panel's size."""
from __future__ import annotations

import time

import httpx
import pytest
from selenium.webdriver.common.action_chains import ActionChains

from tests.api.support import OP, OPERATOR

from .harness import readme_job

pytestmark = pytest.mark.browser


def _jog_info(api: str) -> dict:
    return httpx.get(f"{api}/jog", headers=OP, timeout=10.0).json()


def _pos(api: str, axis: str) -> float:
    return next(a for a in _jog_info(api)["axes"] if a["axis"] == axis)["position"]


def _wait(predicate, what: str, timeout: float = 60.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _at_rest(api: str, axis: str) -> float:
    """The axis's position once no jog moves and two reads agree."""
    _wait(lambda: _jog_info(api)["jog"] is None, "the jog to end")
    last = None
    while True:
        p = _pos(api, axis)
        if p == last:
            return p
        last = p
        time.sleep(0.1)


def test_hold_to_run_a_jog_release_it_and_step(serve, browser_factory):
    api = f"{serve.url}/api/v1"
    page = browser_factory().open(serve.url + "/")
    page.sign_in(OPERATOR)
    page.click('nav button[data-screen="drives"]')
    page.wait_for(lambda: page.visible("#jog-x-plus"), "the jog panel")
    assert page.el("#jog-x-plus").get_attribute("data-why") == "why.axis_unreferenced"
    page.click("#drives-home")
    page.wait_for(lambda: page.el("#jog-x-plus").is_enabled(), "+ X enabled once homed")
    assert page.text("#jog-x-plus") == "+ X" and page.text("#jog-state") == "At rest"
    x0 = _at_rest(api, "x")

    # press and hold: it moves while held; releasing stops it
    chain = ActionChains(page.d)
    chain.click_and_hold(page.el("#jog-x-plus")).perform()
    _wait(lambda: _jog_info(api)["jog"] is not None and _pos(api, "x") > x0 + 1.0,
          "X to move while the button is held")
    page.wait_for(lambda: "X is moving" in page.text("#jog-state"), "the panel says X moves")
    page.shot("jog-held")
    ActionChains(page.d).release(page.el("#jog-x-plus")).perform()
    x1 = _at_rest(api, "x")
    assert x1 > x0 + 1.0
    time.sleep(0.5)
    assert _pos(api, "x") == x1  # it stays where it stopped

    # press and slide off the button: leaving it stops the jog
    ActionChains(page.d).click_and_hold(page.el("#jog-y-plus")).perform()
    _wait(lambda: _jog_info(api)["jog"] is not None, "Y to move")
    ActionChains(page.d).move_to_element(page.el("#jog-state")).perform()
    _at_rest(api, "y")

    # press, then the page loses focus: it stops
    ActionChains(page.d).click_and_hold(page.el("#jog-z-plus")).perform()
    _wait(lambda: _jog_info(api)["jog"] is not None, "Z to move")
    page.js("window.dispatchEvent(new Event('blur'))")
    z1 = _at_rest(api, "z")
    ActionChains(page.d).release().perform()

    # a step of 1 mm: exactly 1 mm per click
    page.js("const s = document.getElementById('jog-mode'); s.value = '1';"
            "s.dispatchEvent(new Event('change'))")
    page.click("#jog-z-plus")
    assert abs(_at_rest(api, "z") - (z1 + 1.0)) <= 0.002
    # c has no 0.01° step: its buttons say so
    page.js("const s = document.getElementById('jog-mode'); s.value = '0.01';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: not page.el("#jog-c-plus").is_enabled(), "C disabled at 0.01")
    assert "0.1, 1 or 10" in page.el("#jog-c-plus").get_attribute("title")
    audit = httpx.get(f"{api}/audit", headers=OP, timeout=10.0).json()["items"]
    assert sum(a["action"] == "jog.start" for a in audit) >= 4

    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: page.text("#jog-stop") == "停止点动", "the jog panel in Chinese")
    assert page.text("#jog-state") == "静止"
    page.shot("jog-zh", full=True)
    assert not page.js("return document.documentElement.scrollWidth > window.innerWidth")
    assert page.errors() == []


def test_the_feed_override_buttons_on_a_running_job(serve, browser_factory):
    api = f"{serve.url}/api/v1"
    job_id = readme_job(api)

    def override() -> dict:
        return httpx.get(f"{api}/jobs/{job_id}", headers=OP, timeout=10.0).json()["override"]

    page = browser_factory().open(serve.url + "/")
    page.sign_in(OPERATOR)
    page.click('nav button[data-screen="job"]')
    page.wait_for(lambda: page.job_state() == "running", "the job running on screen")
    assert page.text("#job-override") == "100 %"
    assert not page.el("#job-ovr-reset").is_enabled()  # already at 100 %
    for _ in range(5):
        before = override()["percent"]
        page.click("#job-ovr-minus")
        _wait(lambda want=before - 10: override()["percent"] == want, "10 % less")
    page.wait_for(lambda: page.text("#job-override") == "50 %", "50 % on screen")
    page.shot("override-50")
    for _ in range(7):
        before = override()["percent"]
        page.click("#job-ovr-plus")
        _wait(lambda want=before + 10: override()["percent"] == want, "10 % more")
    page.wait_for(lambda: page.text("#job-override").startswith("120 %"), "120 % on screen")
    page.js("const s = document.getElementById('lang'); s.value = 'zh';"
            "s.dispatchEvent(new Event('change'))")
    page.wait_for(lambda: page.text("#job-ovr-reset") == "恢复 100 %", "the buttons in Chinese")
    page.wait_for(lambda: page.text("#job-drives") == "驱动器就绪", "the drives line in Chinese")
    page.shot("override-120-zh")
    page.click("#job-ovr-reset")
    _wait(lambda: override()["percent"] == 100, "back to 100 %")
    page.wait_for(lambda: page.text("#job-override") == "100 %", "100 % on screen")
    assert [c["percent"] for c in override()["changes"]] == [90, 80, 70, 60, 50, 60, 70, 80, 90,
                                                               100, 110, 120, 100]
    assert not page.js("return document.documentElement.scrollWidth > window.innerWidth")
    httpx.post(f"{api}/jobs/{job_id}/abort", headers=OP, timeout=30.0)
    assert page.errors() == []
