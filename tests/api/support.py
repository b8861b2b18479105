"""Shared helpers of the service tests: fast test settings, a small plan, SSE reading.

Every service gets its own data directory and its own python-can ``virtual`` channel, so tests
never see each other's frames. Waiting is always on events (SSE, thread joins), never on sleeps.
"""
from __future__ import annotations

import json
import threading
import uuid
from typing import Iterator

from app.settings import load_settings, parse_settings

OPERATOR = "test-operator-token-0123456789"
VIEWER = "test-viewer-token-9876543210"
OP = {"Authorization": f"Bearer {OPERATOR}"}
VW = {"Authorization": f"Bearer {VIEWER}"}

# a round mold right below the park position: short approach, 4 ms cycle, few waypoints
PARK = [0.0, 0.0, 0.0, 0.0]       # joint; brush tip at machine (300, 200, 400)
CENTER = [420.0, 320.0]


def service_settings(cycle_ms: float = 10.0, **service):
    """The embedded default, on a fresh virtual channel, with a fast 4 ms machine."""
    data = load_settings(None).model_dump(mode="python")
    data["bus"]["channel"] = f"moldclean-test-{uuid.uuid4().hex[:10]}"
    data["machine"]["cycle_ms"] = cycle_ms
    data["machine"]["park"] = list(PARK)
    data["machine"]["clearance_mm"] = 20.0
    for name in ("x", "y", "z"):
        ax = data["axes"][name]
        ax.update(v_max=400.0, a_max=4000.0, j_max=None, max_pulse_rate_hz=1_000_000)
    data["axes"]["c"].update(v_max=720.0, a_max=7200.0, j_max=None)
    data["service"].update(operator_token=OPERATOR, viewer_token=VIEWER, **service)
    return parse_settings(data)


def small_request(layers: int = 2, waypoints: int = 12) -> dict:
    depths = [40.0 + 50.0 * i for i in range(layers)]
    return {"mold": {"shape": "round", "r0_mm": 90, "height_mm": 40 + 50 * layers,
                     "taper_mm": 0, "center_mm": CENTER, "rim_z_mm": 420},
            "cleaning": {"brush_diameter_mm": 60, "press_mm": 0, "layer_pitch_mm": None,
                         "depths_mm": depths, "interpolation": "improved_bspline",
                         "waypoints_per_layer": waypoints, "tolerance_mm": None,
                         "feed_mm_s": 400, "direction": "alternate"}}


def parse_sse(lines: Iterator[str]) -> Iterator[dict]:
    """Yield ``{"id", "event", "data"}`` per server-sent event from response text lines."""
    ev: dict = {}
    for line in lines:
        if line == "":
            if "event" in ev or "data" in ev:
                ev["data"] = json.loads(ev.get("data", "null"))
                yield ev
            ev = {}
        elif line.startswith(":"):
            continue
        else:
            key, _, value = line.partition(":")
            value = value[1:] if value.startswith(" ") else value
            if key == "data":
                ev["data"] = ev.get("data", "") + value
            elif key in ("id", "event", "retry"):
                ev[key] = value


def events_until(client, job_id: str, stop, headers=VW, last_id: str | None = None) -> list[dict]:
    """Read the job's event stream until ``stop(event)`` is true or the stream ends."""
    h = dict(headers)
    if last_id is not None:
        h["Last-Event-ID"] = last_id
    out = []
    with client.stream("GET", f"/api/v1/jobs/{job_id}/events", headers=h) as r:
        assert r.status_code == 200, r.read()
        for ev in parse_sse(r.iter_lines()):
            out.append(ev)
            if stop(ev):
                break
    return out


def is_state(*states):
    return lambda ev: ev.get("event") == "state" and ev["data"]["state"] in states


def thread_names() -> set[str]:
    return {t.name for t in threading.enumerate()}
