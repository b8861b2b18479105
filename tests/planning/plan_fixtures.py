"""Small, fast jobs and machines for the plan and CLI tests (built through the real door:
the TOML settings and the request schema)."""
from __future__ import annotations

import copy
import tomllib

from app.config.settings import CONFIG_DIR, parse_settings
from app.schemas import PlanRequest

BASE_TOML = tomllib.loads((CONFIG_DIR / "simulator.toml").read_text())


def machine_settings(cycle_ms: float = 4.0, jerk: bool = True, **axis_overrides):
    """Settings from the shipped simulator config with a coarser cycle; ``axis_overrides`` as
    ``x={"v_max": 100}``."""
    data = copy.deepcopy(BASE_TOML)
    data["machine"]["cycle_ms"] = cycle_ms
    for name, ax in data["axes"].items():
        if not jerk:
            ax.pop("j_max", None)
        ax.update(axis_overrides.get(name, {}))
    return parse_settings(data)


def request_body(shape: str = "round", **cleaning) -> dict:
    molds = {
        "round": {"shape": "round", "r0_mm": 300},
        "plum_blossom": {"shape": "plum_blossom", "petals": 6, "r0_mm": 500, "amplitude_mm": 50},
        "rounded_rectangle": {"shape": "rounded_rectangle", "width_mm": 600, "depth_mm": 400,
                              "corner_radius_mm": 80},
    }
    mold = dict(molds[shape], height_mm=200, taper_mm=0, center_mm=[1000, 900], rim_z_mm=500)
    clean = {"brush_diameter_mm": 80, "press_mm": 0, "layer_pitch_mm": 60, "depths_mm": None,
             "interpolation": "improved_bspline", "waypoints_per_layer": 48,
             "tolerance_mm": None, "feed_mm_s": 300, "direction": "alternate"}
    clean.update(cleaning)
    return {"mold": mold, "cleaning": clean}


def job(shape: str = "round", mold: dict | None = None, **cleaning):
    body = request_body(shape, **cleaning)
    body["mold"].update(mold or {})
    return PlanRequest.model_validate(body).to_job()
