"""The browser harness of the console's tests and of bench/bench_console.py (no pytest here):
``Serve`` runs a real ``moldclean serve`` (the installed console script) on the embedded
default; ``launch`` starts headless Chromium from Debian's packages through the system
chromedriver; ``Page`` waits on DOM conditions and saves screenshots."""
from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
from pathlib import Path

import httpx
from polling import quietly, until

from tests.api.support import OP, OPERATOR, VIEWER, free_port

ROOT = Path(__file__).resolve().parents[2]
SHOTS = ROOT / "test-output" / "browser"
CHROMIUM = Path(os.environ.get("MOLDCLEAN_CHROMIUM", "/usr/bin/chromium"))
CHROMEDRIVER = Path(os.environ.get("MOLDCLEAN_CHROMEDRIVER", "/usr/bin/chromedriver"))
PANEL = (1280, 800)  #: the cell's panel PC
FLAGS = ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
         "--no-first-run", "--disable-background-networking", "--disable-component-update",
         "--disable-sync", "--disable-quic", "--disable-extensions",
         f"--window-size={PANEL[0]},{PANEL[1]}")
#: the README's quick-tour request (the console's plum-blossom preset)
README_REQUEST = {
    "mold": {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
             "height_mm": 300, "taper_mm": 0, "center_mm": [1000, 900], "rim_z_mm": 500},
    "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60,
                 "depths_mm": None, "interpolation": "improved_bspline",
                 "waypoints_per_layer": 120, "tolerance_mm": None, "feed_mm_s": 200,
                 "direction": "alternate"}}
WAIT_S = 45.0  #: a loaded 2-vCPU machine: planning the README request took up to ~10 s


def readme_plan_homed(api: str) -> str:
    """The README request planned over the API at ``api`` and every axis homed: the plan id."""
    plan = httpx.post(f"{api}/plans", headers=OP, json=README_REQUEST, timeout=120.0)
    assert plan.status_code == 201, plan.text
    assert httpx.post(f"{api}/drives/home", headers=OP, json={}, timeout=60.0).status_code == 200
    return plan.json()["id"]


def readme_job(api: str) -> str:
    """A job started on the README request (:func:`readme_plan_homed`): the job id."""
    plan_id = readme_plan_homed(api)
    job = httpx.post(f"{api}/jobs", headers=OP, json={"plan_id": plan_id}, timeout=30.0)
    assert job.status_code == 202, job.text
    return job.json()["id"]


def moldclean_script() -> Path:
    return Path(sys.executable).parent / "moldclean"


class Serve:
    """``moldclean serve`` on the embedded default; ``restart()`` keeps port and data dir."""

    def __init__(self, data: Path, port: int | None = None, machine: Path | None = None) -> None:
        self.data = data
        self.machine = machine  #: None: the embedded default, as ./scripts/serve
        self.port = port or free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.log_path = data.parent / f"serve-{self.port}.log"
        self.proc: subprocess.Popen | None = None
        self.start()

    def start(self) -> None:
        env = {k: v for k, v in os.environ.items() if not k.startswith("MOLDCLEAN_")}
        env.update(MOLDCLEAN_OPERATOR_TOKEN=OPERATOR, MOLDCLEAN_VIEWER_TOKEN=VIEWER)
        log = open(self.log_path, "ab")
        try:
            self.proc = subprocess.Popen(
                [str(moldclean_script()), "serve", "--data-dir", str(self.data),
                 "--port", str(self.port),
                 *(["--machine", str(self.machine)] if self.machine else [])],
                cwd=self.data.parent, env=env, stdout=log,
                stderr=subprocess.STDOUT)
        finally:
            log.close()
        proc = self.proc

        def alive() -> None:
            assert proc.poll() is None, "moldclean serve exited"

        try:
            until(lambda: quietly(lambda: httpx.get(f"{self.url}/healthz",
                                                    timeout=5.0).status_code == 200,
                                  httpx.TransportError),
                  60.0, "moldclean serve up", every_s=0.05, alive=alive)
        except AssertionError as exc:
            self.stop(signal.SIGKILL)
            raise AssertionError(f"moldclean serve did not come up ({exc}):\n{self.log()}") from None

    def stop(self, sig: int = signal.SIGTERM) -> int | None:
        if self.proc is None:
            return None
        if self.proc.poll() is None:
            self.proc.send_signal(sig)
        try:
            code = self.proc.wait(30)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait(10)
        self.proc = None
        return code

    def restart(self) -> None:
        assert self.stop() == 0, self.log()
        self.start()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace") if self.log_path.exists() else ""


class Page:
    """A browser on the console, with waiting and screenshot helpers."""

    def __init__(self, driver, test_name: str, profile: str) -> None:
        self.d = driver
        self.name = test_name.replace("[", "-").replace("]", "")
        self.profile = profile
        self.n = 0

    def close(self) -> None:
        try:
            self.d.quit()
        finally:
            shutil.rmtree(self.profile, ignore_errors=True)

    def wait_for(self, cond, what: str, timeout: float = WAIT_S):
        from selenium.common.exceptions import StaleElementReferenceException, TimeoutException
        from selenium.webdriver.support.ui import WebDriverWait

        try:
            # the Drives screen draws its tiles again on every refresh: an element found a
            # moment ago may be gone by the time it is read, and the condition is asked again
            return WebDriverWait(self.d, timeout, poll_frequency=0.1,
                                 ignored_exceptions=(StaleElementReferenceException,)).until(
                lambda _d: cond())
        except TimeoutException:
            self.shot("timeout")
            raise AssertionError(f"timed out after {timeout} s waiting for {what}") from None

    def el(self, css: str):
        return self.d.find_element("css selector", css)

    def els(self, css: str):
        return self.d.find_elements("css selector", css)

    def visible(self, css: str) -> bool:
        found = self.els(css)
        return bool(found) and found[0].is_displayed()

    def text(self, css: str) -> str:
        return self.el(css).text

    def job_state(self) -> str:
        """The Job screen's state as the API names it (the screen shows it in words)."""
        return self.el("#job-state").get_attribute("data-state") or ""

    def js(self, script: str, *args):
        return self.d.execute_script(script, *args)

    def click(self, css: str) -> None:
        """A real click once the element is shown and enabled. A control the page disables
        between that check and the click (stale data on a loaded machine disables every
        command for a moment) receives no click event: then it is clicked again once enabled,
        as an operator taps again, and only then."""
        from selenium.common.exceptions import (
            StaleElementReferenceException,
            UnexpectedAlertPresentException,
        )

        self.js("if (!window.__clicks) { window.__clicks = [];"
                " document.addEventListener('click', (e) => window.__clicks.push(e.target), true); }"
                "window.__clicks.length = 0;")
        for _ in range(5):
            self.wait_for(lambda: self.visible(css) and self.el(css).is_enabled(),
                          f"{css} to be clickable")
            try:
                self.el(css).click()
            except StaleElementReferenceException:  # drawn again between finding and clicking
                continue
            try:  # a page that navigated away, or a confirmation it opened: the click arrived
                if self.js("const el = document.querySelector(arguments[0]);"
                           "return !window.__clicks || window.__clicks.some("
                           "(t) => !el || el.contains(t))", css):
                    return
            except UnexpectedAlertPresentException:
                return
        raise AssertionError(f"{css}: five clicks, none reached the page")

    def shot(self, step: str, full: bool = False) -> Path:
        SHOTS.mkdir(parents=True, exist_ok=True)
        self.n += 1
        path = SHOTS / f"{self.name}-{self.n:02d}-{step}.png"
        if full:
            height = self.js("return document.documentElement.scrollHeight")
            self.d.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", {
                "width": PANEL[0], "height": max(PANEL[1], height), "deviceScaleFactor": 1,
                "mobile": False})
        self.d.save_screenshot(str(path))
        if full:
            self.d.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", {
                "width": PANEL[0], "height": PANEL[1], "deviceScaleFactor": 1, "mobile": False})
        return path

    def errors(self) -> list[str]:
        """Severe console messages, except the expected 401 of a page before sign-in."""
        return [e["message"] for e in self.d.get_log("browser") if e["level"] == "SEVERE"
                and "/api/v1/session" not in e["message"]]

    def open(self, url: str) -> Page:
        self.d.get(url)
        self.wait_for(lambda: self.js("return document.readyState") == "complete", "page load")
        return self

    def sign_in(self, token: str) -> None:
        self.wait_for(lambda: self.visible("#token"), "the sign-in form")
        self.el("#token").send_keys(token)
        self.el("#signin-submit").click()
        self.wait_for(lambda: not self.visible("#signin"), "the sign-in form to close")


def launch(name: str = "console"):
    """A Chrome session on a fresh profile with the panel's viewport: a ``Page``."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    opts = webdriver.ChromeOptions()
    opts.binary_location = str(CHROMIUM)
    for flag in FLAGS:
        opts.add_argument(flag)
    profile = tempfile.mkdtemp(prefix="moldclean-chrome-")
    opts.add_argument(f"--user-data-dir={profile}")
    opts.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    try:
        drv = webdriver.Chrome(service=Service(str(CHROMEDRIVER)), options=opts)
    except BaseException:
        shutil.rmtree(profile, ignore_errors=True)
        raise
    drv.set_page_load_timeout(60)
    drv.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", {
        "width": PANEL[0], "height": PANEL[1], "deviceScaleFactor": 1, "mobile": False})
    return Page(drv, name, profile)


CJK = "[\\u2e80-\\u9fff\\uf900-\\ufaff\\ufe30-\\ufe4f\\uff00-\\uffef]"
MARK_CJK = f"""
let i = 0; const out = [];
for (const e of document.querySelectorAll('[data-cjk]')) e.removeAttribute('data-cjk');
for (const e of document.body.querySelectorAll('*')) {{
  if (!e.offsetParent && getComputedStyle(e).position !== 'fixed') continue;
  if (e.checkVisibility && !e.checkVisibility()) continue;   // not drawn (a closed <details>)
  const own = [...e.childNodes].filter((n) => n.nodeType === 3).map((n) => n.data).join('');
  const n = (own.match(/{CJK}/g) || []).length;
  if (n) {{ e.dataset.cjk = i++; out.push([n, own.trim().slice(0, 30)]); }}
}}
return out;
"""


def boxes(page) -> list[tuple[str, int, int]]:
    """Elements whose Chinese characters are not all drawn by a font that has them: the
    shipped subset (or an installed CJK font). The browser reports the fonts it drew each
    element's text with and how many glyphs each drew (DevTools CSS.getPlatformFontsForNode);
    a character drawn by a font without it is a box (tofu)."""
    marked = page.js(MARK_CJK)
    cdp = page.d.execute_cdp_cmd
    cdp("DOM.enable", {})
    cdp("CSS.enable", {})
    # the page's scripts paused while the fonts are read, so no poll re-renders what is marked
    cdp("Emulation.setScriptExecutionDisabled", {"value": True})
    try:
        root = cdp("DOM.getDocument", {"depth": -1})["root"]["nodeId"]
        nodes = cdp("DOM.querySelectorAll", {"nodeId": root, "selector": "[data-cjk]"})["nodeIds"]
        fonts = [cdp("CSS.getPlatformFontsForNode", {"nodeId": nid})["fonts"] for nid in nodes]
    finally:
        cdp("Emulation.setScriptExecutionDisabled", {"value": False})
    if len(nodes) != len(marked):  # re-rendered between the marking and the pause: look again
        return [("re-rendered while marked", len(marked), len(nodes))]
    bad = []
    for (n, text), used in zip(marked, fonts):
        cjk = sum(f["glyphCount"] for f in used if f["isCustomFont"] or "CJK" in f["familyName"])
        if cjk < n:
            bad.append((text, n, cjk))
    return bad
