"""The operator console's performance figures, in headless Chromium (Debian's ``chromium``)
against a real ``moldclean serve`` on the embedded default, on loopback:

- first load: a fresh browser profile, cache cleared and disabled, opening ``/`` — navigation
  start to DOMContentLoaded and to the load event, and wall time to the sign-in form on screen;
  then, signed in, to the plan form filled (the browser's own start-up is not counted);
- page weight: every resource the page fetched for that load (bytes decoded, the console's
  files and the document; the API's answers are data, not page weight), in English and with
  the Chinese labels (which add the subset font);
- live update rate during a job: the job screen's event-stream messages and repaints per
  second (``window.__console.stats``), from the start to the last sample while it ran;
- JS heap: ``Runtime.getHeapUsage`` after a forced garbage collection at the start of the job,
  every ``--sample-s`` seconds, and at its end (a flat line = no leak). Between samples the
  bench sleeps, so no WebDriver command runs in the page (the job's end is seen ≤ one
  interval late).

The job is the README's plum-blossom mold made deeper so that it lasts about ``--minutes``
(default 10: 17.2 s per layer, 55 mm pitch). Usage::

    python3 bench/bench_console.py [--minutes 10] [--sample-s 30] [--shot docs/img/console-job.png]
"""
from __future__ import annotations

import argparse
import functools
import statistics
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.api.support import OP, OPERATOR  # noqa: E402
from tests.browser.harness import Serve, launch  # noqa: E402

LAYER_S = 17.2   #: one layer of the README mold on the embedded default
PITCH_MM = 55.0


def request(minutes: float) -> dict:
    layers = max(2, round(minutes * 60 / (LAYER_S + 4)))
    return {"mold": {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50,
                     "height_mm": 80 + PITCH_MM * (layers - 1), "taper_mm": 0,
                     "center_mm": [1000, 900], "rim_z_mm": 500},
            "cleaning": {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": PITCH_MM,
                         "depths_mm": None, "interpolation": "improved_bspline",
                         "waypoints_per_layer": 120, "tolerance_mm": None, "feed_mm_s": 200,
                         "direction": "alternate"}}


def heap(page) -> int:
    page.d.execute_cdp_cmd("HeapProfiler.collectGarbage", {})
    return int(page.d.execute_cdp_cmd("Runtime.getHeapUsage", {})["usedSize"])


def weight(page) -> tuple[int, int]:
    rows = page.js("return performance.getEntriesByType('resource').map(e => [e.name, "
                   "e.decodedBodySize]).concat([[location.href, performance.getEntriesByType("
                   "'navigation')[0].decodedBodySize]])")
    files = [(n, b) for n, b in rows if "/api/" not in n and "/healthz" not in n]
    return sum(b for _, b in files), len(files)


def first_load(url: str) -> dict:
    page = launch("bench-first-load")
    try:
        page.d.get("about:blank")  # the browser's own start is not the page's load time
        page.d.execute_cdp_cmd("Network.enable", {})
        page.d.execute_cdp_cmd("Network.clearBrowserCache", {})
        page.d.execute_cdp_cmd("Network.setCacheDisabled", {"cacheDisabled": True})
        t0 = time.perf_counter()
        page.d.get(url + "/")
        page.wait_for(lambda: page.visible("#token"), "the sign-in form")
        wall_form = time.perf_counter() - t0
        nav = page.js("const n = performance.getEntriesByType('navigation')[0];"
                      "const p = performance.getEntriesByType('paint')"
                      ".find((e) => e.name === 'first-contentful-paint');"
                      "return [n.domContentLoadedEventEnd, n.loadEventEnd, p ? p.startTime : null]")
        en_bytes, en_files = weight(page)
        page.sign_in(OPERATOR)
        page.wait_for(lambda: page.js("return document.getElementById('f-mold-r0_mm').value")
                      == "500", "the plan form")
        wall_signed = time.perf_counter() - t0
        page.js("document.getElementById('lang').value = 'zh';"
                "document.getElementById('lang').dispatchEvent(new Event('change'))")
        page.wait_for(lambda: page.js("return [...document.fonts].some(f => f.family.includes("
                                      "'MoldcleanSC') && f.status === 'loaded')"), "the font")
        zh_bytes, zh_files = weight(page)
        return {"dcl_ms": nav[0], "load_ms": nav[1], "fcp_ms": nav[2], "form_s": wall_form,
                "signed_in_s": wall_signed, "en_bytes": en_bytes, "en_files": en_files,
                "zh_bytes": zh_bytes, "zh_files": zh_files}
    finally:
        page.close()


def job_run(svc: Serve, minutes: float, sample_s: float, shot: Path | None) -> dict:
    api = f"{svc.url}/api/v1"
    plan = httpx.post(f"{api}/plans", headers=OP, json=request(minutes), timeout=600.0)
    plan.raise_for_status()
    plan = plan.json()
    home = httpx.post(f"{api}/drives/home", headers=OP, json={}, timeout=120)
    if home.status_code != 200:  # e.g. a drive fault of the loaded host's simulator: reset once
        print(f"home refused ({home.text}); reset and home again")
        httpx.post(f"{api}/drives/reset", headers=OP, timeout=120)
        home = httpx.post(f"{api}/drives/home", headers=OP, json={}, timeout=120)
    assert home.status_code == 200, home.text
    page = launch("bench-job")
    try:
        page.open(svc.url + "/")
        page.sign_in(OPERATOR)
        page.click('nav button[data-screen="job"]')
        job = httpx.post(f"{api}/jobs", headers=OP, json={"plan_id": plan["id"]}, timeout=30)
        job.raise_for_status()
        page.wait_for(lambda: page.job_state() == "running" and
                      page.js("return window.__console.job && window.__console.job.id") ==
                      job.json()["id"], "the job running on screen", timeout=120)
        start = page.js("return Object.assign({}, window.__console.stats)")
        t0 = time.monotonic()
        samples = [(0.0, heap(page))]
        shot_taken = shot is None
        end_states = {"completed", "aborted", "faulted", "interrupted"}
        faults = []
        last_running = (0.0, start)
        while True:
            # sleep between samples: no WebDriver traffic in the page while it runs alone
            time.sleep(sample_s)
            st = page.job_state()
            if st in ("faulted", "interrupted") and len(faults) < 20:
                # a loaded host's simulator can miss its deadlines: continue the job from the
                # page's point of view exactly as an operator would (reset, home, resume)
                faults.append(f"{time.monotonic() - t0:.0f}s: {page.text('#job-reason')}")
                print(f"  stopped: {faults[-1]}; reset, home, resume")
                httpx.post(f"{api}/drives/reset", headers=OP, timeout=120)
                httpx.post(f"{api}/drives/home", headers=OP, json={}, timeout=120)
                r = httpx.post(f"{api}/jobs/{job.json()['id']}/resume", headers=OP, timeout=60)
                if r.status_code == 202:
                    page.wait_for(lambda: page.job_state() not in end_states,
                                  "the resumed job on screen", timeout=60)
                    continue
            if st in end_states:
                break
            last_running = (time.monotonic() - t0,
                            page.js("return Object.assign({}, window.__console.stats)"))
            samples.append((last_running[0], heap(page)))
            print(f"  heap at {samples[-1][0]:.0f} s: {samples[-1][1] / 1e6:.2f} MB, "
                  f"{page.js('return window.__console.job.percent')} %")
            if not shot_taken and page.js("return window.__console.job.percent") > 4 + 40 / minutes:
                shot.parent.mkdir(parents=True, exist_ok=True)
                page.d.save_screenshot(str(shot))
                shot_taken = True
        elapsed = time.monotonic() - t0
        samples.append((elapsed, heap(page)))
        span, end = last_running
        return {"state": page.job_state(), "reason": page.text("#job-reason"),
                "faults": faults,
                "duration_s": elapsed,
                "planned_s": plan["summary"]["duration_s"],
                "progress_hz": (end["progress"] - start["progress"]) / max(span, 1e-9),
                "frames_hz": (end["frames"] - start["frames"]) / max(span, 1e-9),
                "heap": samples}
    finally:
        page.close()


print = functools.partial(print, flush=True)  # noqa: A001 - progress of a 10-minute run


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=10.0, help="job length (default 10)")
    ap.add_argument("--sample-s", type=float, default=30.0, help="heap sample interval")
    ap.add_argument("--loads", type=int, default=3, help="cold first loads to time")
    ap.add_argument("--sched-fifo", action="store_true",
                    help="the embedded default with bus.sched_fifo = true (needs CAP_SYS_NICE; "
                         "what lets a job complete on a loaded host, docs/service.md)")
    ap.add_argument("--shot", type=Path, default=None,
                    help="save a screenshot of the job screen here (e.g. docs/img/console-job.png)")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-console-") as tmp:
        machine = None
        if args.sched_fifo:  # the embedded default with the cycle thread in SCHED_FIFO
            machine = Path(tmp) / "simulator-fifo.toml"
            text = (ROOT / "configs" / "simulator.toml").read_text()
            machine.write_text(text.replace("sched_fifo = false", "sched_fifo = true", 1))
        svc = Serve(Path(tmp) / "data", machine=machine)
        try:
            loads = [first_load(svc.url) for _ in range(args.loads)]
            print("first load (fresh profile, loopback), median of", len(loads))
            for key, label in (("fcp_ms", "first contentful paint [ms]"),
                               ("dcl_ms", "DOMContentLoaded [ms]"), ("load_ms", "load event [ms]"),
                               ("form_s", "sign-in form on screen [s]"),
                               ("signed_in_s", "signed in, plan form filled [s]")):
                values = [x[key] for x in loads]
                print(f"  {label:34s} {statistics.median(values):8.3f}   "
                      f"(min {min(values):.3f}, max {max(values):.3f})")
            w = loads[0]
            print(f"page weight: English {w['en_bytes'] / 1024:.1f} KiB in {w['en_files']} files; "
                  f"with Chinese labels {w['zh_bytes'] / 1024:.1f} KiB in {w['zh_files']} files")
            r = job_run(svc, args.minutes, args.sample_s, args.shot)
            print(f"job: {r['state']} after {r['duration_s']:.0f} s (planned {r['planned_s']:.0f} s)"
                  f" - {r['reason']}")
            for f in r["faults"]:
                print(f"  stopped and resumed: {f}")
            print(f"live updates: {r['progress_hz']:.1f} progress events/s, "
                  f"{r['frames_hz']:.1f} repaints/s")
            heaps = [b for _, b in r["heap"]]
            print(f"JS heap after GC: start {heaps[0] / 1e6:.2f} MB, end {heaps[-1] / 1e6:.2f} MB, "
                  f"min {min(heaps) / 1e6:.2f}, max {max(heaps) / 1e6:.2f} MB "
                  f"({len(heaps)} samples)")
            print("  " + " ".join(f"{t:.0f}s:{b / 1e6:.2f}" for t, b in r["heap"]))
        finally:
            svc.stop()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
