"""Every screen in both languages at both panel sizes (1280 × 800 and 1024 × 768): nothing
clipped, no horizontal scroll, labels in words, the Chinese font fetched only for 中文, the
abnormal values readable (contrast ≥ 4.5 : 1), and the answers compressed (the event stream
is not: tests/api/test_event_stream.py)."""
from __future__ import annotations

import gzip

import httpx
import pytest

from tests.api.support import OP, OPERATOR

from .harness import README_REQUEST, boxes

pytestmark = pytest.mark.browser

SIZES = ((1280, 800), (1024, 768))
SCREENS = ("plan", "plans", "job", "drives", "alarms", "production", "machine")

CONTRAST = """
const lum = (c) => { const [r, g, b] = c.match(/[\\d.]+/g).slice(0, 3).map((v) => {
  v = v / 255; return v <= 0.03928 ? v / 12.92 : ((v + 0.055) / 1.055) ** 2.4; });
  return 0.2126 * r + 0.7152 * g + 0.0722 * b; };
const bg = (el) => { for (; el; el = el.parentElement) { const c = getComputedStyle(el).backgroundColor;
  if (!c.startsWith('rgba(0, 0, 0, 0)')) return c; } return 'rgb(255, 255, 255)'; };
return [...document.querySelectorAll(arguments[0])].filter((e) => e.offsetParent).map((e) => {
  const a = lum(getComputedStyle(e).color), b = lum(bg(e));
  return [e.textContent.trim().slice(0, 40), (Math.max(a, b) + 0.05) / (Math.min(a, b) + 0.05)]; });
"""

OVERFLOW = """
const wide = document.documentElement.scrollWidth > window.innerWidth;
const clipped = [...document.querySelectorAll('button, label, .kv b, th, nav, header, input')]
  .filter((e) => e.offsetParent && e.scrollWidth > e.clientWidth + 1)
  .map((e) => e.id || e.textContent.trim().slice(0, 30));
return [wide, clipped];
"""


def _size(page, w: int, h: int) -> None:
    page.d.execute_cdp_cmd("Emulation.setDeviceMetricsOverride", {
        "width": w, "height": h, "deviceScaleFactor": 1, "mobile": False})


def _lang(page, lang: str) -> None:
    page.js(f"const s = document.getElementById('lang'); s.value = '{lang}';"
            "s.dispatchEvent(new Event('change'))")


def _font_requests(page) -> list[str]:
    return page.js("return performance.getEntriesByType('resource').map(e => e.name)"
                   ".filter(n => n.endsWith('.woff2'))")


def test_every_screen_in_both_languages_at_both_sizes(serve, browser_factory):
    api = f"{serve.url}/api/v1"
    assert httpx.post(f"{api}/plans", headers=OP, json=README_REQUEST, timeout=120.0).status_code == 201
    page = browser_factory().open(serve.url + "/")
    page.sign_in(OPERATOR)
    # drives not referenced: the abnormal values on the Drives screen must be readable
    page.click('nav button[data-screen="drives"]')
    page.wait_for(lambda: len(page.els("#drives-tiles .tile .kv.abnormal")) >= 4, "abnormal values")
    ratios = page.js(CONTRAST, "#drives-tiles .kv.abnormal b, #drives-tiles .kv.abnormal span")
    assert ratios and min(r for _, r in ratios) >= 4.5, ratios
    # the plan form labels in words; the API's field name only in the help line
    page.click('nav button[data-screen="plan"]')
    assert page.text('label[for="f-mold-r0_mm"]') == "Base radius"
    assert "r0_mm" in page.text('.field[data-field="mold.r0_mm"] .rule')
    labels = [e.text for e in page.els("#plan-form label") if e.is_displayed()]
    assert not [x for x in labels if "_" in x], labels
    assert _font_requests(page) == []  # English: no Chinese glyphs fetched
    # the live sketch follows the typing, with no request: the wall grows, the brush is drawn
    # at its diameter (both to the same scale)
    assert page.el("#plan-sketch").get_attribute("data-drawn") == "yes"
    posts = ("return performance.getEntriesByType('resource')"
             ".filter(e => e.name.endsWith('/api/v1/plans')).length")
    calls = page.js(posts)
    wall0 = page.el("#plan-sketch path.wall").get_attribute("d")
    r0 = page.el("#f-mold-r0_mm")
    r0.clear()
    r0.send_keys("650")
    page.wait_for(lambda: page.el("#plan-sketch path.wall").get_attribute("d") != wall0,
                  "the sketch redrawn")
    brush = page.el("#f-cleaning-brush_diameter_mm")
    brush.clear()
    brush.send_keys("200")
    page.wait_for(lambda: page.els("#plan-sketch circle.brush") and page.js(
        "const c = document.querySelector('#plan-sketch circle.brush');"
        "const w = document.querySelector('#plan-sketch path.wall').getBBox();"
        "return Math.abs(c.r.baseVal.value / w.width - 100 / (2 * 700)) < 0.02"),
        "the 200-mm brush to scale against the 1400-mm-wide plum blossom")
    assert page.js(posts) == calls  # no plan was requested
    r0.clear()
    page.wait_for(lambda: page.el("#plan-sketch").get_attribute("data-drawn") == "no",
                  "no sketch without the radius")
    page.shot("sketch-empty")
    page.js("document.getElementById('recipe').dispatchEvent(new Event('change'))")

    for lang in ("en", "zh"):
        _lang(page, lang)
        for w, h in SIZES:
            _size(page, w, h)
            for screen in SCREENS:
                page.click(f'nav button[data-screen="{screen}"]')
                page.wait_for(lambda screen=screen: page.visible(f"#{screen}"), screen)
                if screen == "plans":
                    page.wait_for(lambda: page.els("#plans-table tbody tr"), "the plan list")
                if screen == "machine":
                    page.wait_for(lambda: len(page.els("#machine-axes tbody tr")) == 4, "axes")
                wide, clipped = page.js(OVERFLOW)
                assert not wide, (lang, w, screen, "horizontal scroll")
                assert clipped == [], (lang, w, screen, clipped)
                if lang == "zh":  # the font arrives once; then no character is a box
                    page.wait_for(lambda: boxes(page) == [], f"{screen}: Chinese without boxes")
                page.shot(f"{lang}-{w}x{h}-{screen}")
    assert page.js("return document.querySelector('label[for=\"f-mold-r0_mm\"]').textContent") == "基圆半径"
    page.wait_for(lambda: page.js("return document.fonts.check('16px MoldcleanSC', '模具清理')"
                                  " && [...document.fonts].some(f => f.family.includes("
                                  "'MoldcleanSC') && f.status === 'loaded')"),
                  "the shipped Chinese font loaded")
    assert _font_requests(page), "中文 fetched no font"
    _size(page, 1280, 800)
    _lang(page, "en")
    assert page.errors() == []


def test_json_svg_and_assets_are_compressed(serve):
    api = f"{serve.url}/api/v1"
    plan = httpx.post(f"{api}/plans", headers=OP, json=README_REQUEST, timeout=120.0).json()
    for path in (f"/api/v1/plans/{plan['id']}/preview.svg", f"/api/v1/plans/{plan['id']}/path",
                 "/console/js/labels.js", "/console/console.css", "/"):
        raw = httpx.get(serve.url + path, headers={**OP, "Accept-Encoding": "gzip"})
        assert raw.status_code == 200, path
        assert raw.headers.get("content-encoding") == "gzip", path
        assert len(gzip.compress(raw.content)) < len(raw.content)  # decoded by httpx: real body
