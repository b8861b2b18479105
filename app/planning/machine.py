"""Machine description as the planning core sees it: per-axis limits, cycle, pulses, kinematics.

Built from the validated TOML settings (``app.config.settings``); the core trusts these values.
Axis order everywhere in the core is ``AXES`` = (x, y, z, c) with units ``UNITS``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from .path import FloatArray

if TYPE_CHECKING:  # pragma: no cover
    from .kinematics import Kinematics

AXES: tuple[str, ...] = ("x", "y", "z", "c")
UNITS: tuple[str, ...] = ("mm", "mm", "mm", "deg")


@dataclass(frozen=True)
class AxisLimits:
    """Per-axis joint limits, each an ndarray of shape (4,) in AXES order.

    v_max : [mm/s, mm/s, mm/s, deg/s]   a_max : [mm/s², …, deg/s²]
    j_max : [mm/s³, …, deg/s³], ``inf`` where no jerk limit is set
    q_min, q_max : joint range [mm, mm, mm, deg]
    """

    v_max: FloatArray
    a_max: FloatArray
    j_max: FloatArray
    q_min: FloatArray
    q_max: FloatArray

    @property
    def has_jerk(self) -> bool:
        return bool(np.any(np.isfinite(self.j_max)))


@dataclass(frozen=True)
class Machine:
    """Everything the planner needs to know about the gantry.

    cycle_s : servo cycle [s]
    pulses_per_unit : shape (4,), [pulses/mm, pulses/mm, pulses/mm, pulses/deg]
    max_pulses_per_cycle : shape (4,), largest command step a drive accepts in one cycle
    park_q : shape (4,), joint position the job starts from and returns to [mm, mm, mm, deg]
    clearance_mm : height above the mold rim for travel moves outside the mold [mm]
    """

    cycle_s: float
    limits: AxisLimits
    pulses_per_unit: FloatArray
    max_pulses_per_cycle: FloatArray
    kinematics: Kinematics
    park_q: FloatArray = field(default_factory=lambda: np.zeros(4))
    clearance_mm: float = 50.0
