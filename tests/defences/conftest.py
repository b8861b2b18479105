"""The service's defences run against a real service process (``tests/api/support.Service``:
uvicorn, the lifespan, the planner worker), as an HMI or a hostile client sees it."""
from __future__ import annotations

import json
import signal

import pytest

from tests.api.support import CENTER, Service, service_settings, small_request


@pytest.fixture
def start_service(tmp_path):
    """Factory: ``start_service(**service_keys)`` → a running :class:`Service` (stopped after)."""
    started: list[Service] = []

    def start(data_name: str = "data", settings=None, **service) -> Service:
        settings_file = tmp_path / f"settings-{len(started)}.json"
        settings = settings or service_settings(**service)
        settings_file.write_text(json.dumps(settings.model_dump(mode="json")))
        svc = Service(settings_file, tmp_path / data_name)
        svc.data = tmp_path / data_name
        started.append(svc)
        return svc

    yield start
    for svc in reversed(started):
        if svc.proc.poll() is None:
            assert svc.stop(signal.SIGTERM) == 0, svc.log.read_text()[-3000:]


def embedded_default():
    """configs/simulator.toml as shipped (4 ms, its limits), on a fresh channel, test tokens."""
    import uuid

    from app.config.settings import load_settings, parse_settings
    from tests.api.support import OPERATOR, VIEWER

    data = load_settings(None).model_dump(mode="python")
    data["bus"]["channel"] = f"moldclean-test-{uuid.uuid4().hex[:10]}"
    data["service"].update(operator_token=OPERATOR, viewer_token=VIEWER)
    return parse_settings(data)


def failing_rectangle() -> dict:
    """A valid rounded rectangle that fails verification (8 waypoints cannot follow corners)."""
    req = small_request()
    req["mold"] = {"shape": "rounded_rectangle", "width_mm": 180, "depth_mm": 160,
                   "corner_radius_mm": 40, "height_mm": 140, "taper_mm": 0,
                   "center_mm": CENTER, "rim_z_mm": 420}
    req["cleaning"]["waypoints_per_layer"] = 8
    return req
