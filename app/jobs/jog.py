"""Jog: one axis moved by hand, continuous (hold-to-run) or by a step, never past a soft limit.

A jog is a stream like a job's (:meth:`Hardware.start_stream`): the axis's time-optimal
jerk-limited profile (:func:`app.planning.jog.make_jog_profile`) from where it stands to the
step's end or — continuous — to its soft limit, the other axes held where they are. What makes
it a jog is the stream's lease (the deadman): a continuous jog halts along its profile unless
its client renews it within :data:`LEASE_MS`; a step is leased too, for the time it needs. The
stop itself is the stream's jerk-limited rate ramp to 0 (``StreamControl.halt``), the same one
a hold uses, so a lapsed lease, ``stop``, a second jog, a quick stop or a fault all end in the
same stop along the axis. The drives stay enabled after a jog.

Refused (409) while a job runs, for an axis that is not referenced (its soft limits mean
nothing until it is homed) or one already at the soft limit it would move towards. An axis that
stands outside its soft limits (a reference that put it there) is jogged back towards them:
the other way is refused.
"""
from __future__ import annotations

import math
import threading
import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..hardware.motion import Hardware
from ..planning.errors import InvalidRequest
from ..planning.jog import make_jog_profile
from ..planning.machine import AXES, Machine
from ..storage.database import new_id
from .errors import InvalidTransition, NotFound, NotReady

#: a continuous jog's lease: it halts unless renewed within this [ms]
LEASE_MS = 200
#: the steps an incremental jog takes: linear axes [mm], the rotary axis [deg]
LINEAR_STEPS = (0.01, 0.1, 1.0, 10.0)
ROTARY_STEPS = (0.1, 1.0, 10.0)
#: how long a second jog waits for the first to stand still [s], beyond that stop's own time
STOP_WAIT_S = 5.0


@dataclass
class Jog:
    """The jog in motion (or the last one)."""

    id: str
    axis: str
    mode: str  # "continuous" | "step"
    target: float  # where the profile ends [mm or deg]
    by: str
    handle: Any
    lease_cycles: int
    started: float = field(default_factory=time.time)
    stopped_by: str | None = None


class Jogger:
    """The jogs of one machine (the runner owns it and refuses jobs while one moves)."""

    def __init__(self, hardware: Hardware, machine: Machine, jog_v: np.ndarray,
                 lock: threading.RLock) -> None:
        self.hardware, self.machine = hardware, machine
        self.jog_v = np.asarray(jog_v, dtype=float)
        self._lock = lock
        self._jog: Jog | None = None
        self.lease_cycles = max(1, int(math.floor(LEASE_MS / 1000.0 / machine.cycle_s)))

    # ---- queries ---------------------------------------------------------------------------
    @property
    def last(self) -> Jog | None:
        """The jog started last (moving or ended)."""
        return self._jog

    @property
    def active(self) -> Jog | None:
        j = self._jog
        return j if j is not None and not j.handle.done else None

    def steps(self, axis: str) -> tuple[float, ...]:
        return ROTARY_STEPS if axis == "c" else LINEAR_STEPS

    def info(self) -> dict[str, Any]:
        """The jog answer of ``GET /jog``: the one moving (or null), the lease, and per axis the
        speed, steps, soft limits and actual position."""
        lim = self.machine.limits
        ppu = self.machine.pulses_per_unit
        drives = {d.name: d for d in self.hardware.drive_snapshots()}
        axes = []
        for i, name in enumerate(AXES):
            d = drives.get(name)
            axes.append({"axis": name, "unit": "deg" if name == "c" else "mm",
                         "jog_v": float(self.jog_v[i]), "steps": list(self.steps(name)),
                         "min": float(lim.q_min[i]), "max": float(lim.q_max[i]),
                         "position": None if d is None or d.actual is None
                         else round(d.actual / float(ppu[i]), 3),
                         "referenced": bool(d is not None and d.referenced)})
        j = self.active
        return {"jog": None if j is None else self.describe(j), "lease_ms": LEASE_MS,
                "axes": axes}

    def describe(self, j: Jog) -> dict[str, Any]:
        snap = j.handle.snapshot()
        return {"id": j.id, "axis": j.axis, "mode": j.mode, "target": j.target, "by": j.by,
                "state": snap.state if not j.handle.done else j.handle.state,
                "lease_ms": LEASE_MS if j.mode == "continuous" else None,
                "message": snap.message}

    # ---- commands (under the runner's lock; it has refused while a job is active) ------------
    def start(self, axis: str, direction: int | None, distance: float | None, who: str) -> dict:
        """Start a jog of ``axis``: continuous towards ``direction`` (±1) or a step of
        ``distance`` [mm or deg] (one of :meth:`steps`). A jog already moving is stopped first."""
        if axis not in AXES:
            raise InvalidRequest(f"unknown axis {axis!r}; expected one of {list(AXES)}",
                                 field="axis")
        if (direction is None) == (distance is None):
            raise InvalidRequest("give either direction (1 or -1, hold-to-run) or distance "
                                 "(a step)", field="direction")
        if direction is not None and direction not in (1, -1):
            raise InvalidRequest(f"must be 1 or -1, got {direction}", field="direction")
        if distance is not None and abs(distance) not in self.steps(axis):
            unit = "deg" if axis == "c" else "mm"
            raise InvalidRequest(f"a step of axis {axis} is one of ±{list(self.steps(axis))} "
                                 f"{unit}, got {distance}", field="distance")
        self.stop("a second jog")
        i = AXES.index(axis)
        d = {s.name: s for s in self.hardware.drive_snapshots()}.get(axis)
        if d is None or not d.referenced:
            raise NotReady(f"axis {axis} is not referenced: home it first "
                           f"(POST /api/v1/drives/{axis}/home); its soft limits mean nothing "
                           "until then")
        if not all(s.state == "operation_enabled" and not s.alarm
                   for s in self.hardware.drive_snapshots()):
            self.hardware.prepare_motion(auto_home=False)  # enabling takes cycles: only if needed
        actual = self.hardware.actual_positions()
        ppu = float(self.machine.pulses_per_unit[i])
        lim = self.machine.limits
        lo = int(math.ceil(lim.q_min[i] * ppu))
        hi = int(math.floor(lim.q_max[i] * ppu))
        here = int(actual[i])
        unit = "deg" if axis == "c" else "mm"
        if direction is not None:
            goal = hi if direction > 0 else lo
            mode = "continuous"
        else:
            assert distance is not None
            # a step ends on the soft limit if that is nearer; from outside the range (a reference
            # that moved it there) it moves back by its size, never further out
            goal = min(max(here + int(round(distance * ppu)), min(lo, here)), max(hi, here))
            mode = "step"
        if goal == here or (goal - here) * (direction or distance or 0) < 0:
            side = "max" if (direction or distance or 0) > 0 else "min"
            bound = lim.q_max[i] if side == "max" else lim.q_min[i]
            raise NotReady(f"axis {axis} is at or past its soft limit {side} {bound:g} {unit}: it "
                           "cannot move further that way")
        j_max = float(lim.j_max[i]) if np.isfinite(lim.j_max[i]) else None
        cyc = self.machine.cycle_s
        profile = make_jog_profile((goal - here) / ppu, float(self.jog_v[i]),
                                   float(lim.a_max[i]), j_max, cyc)
        targets = np.repeat(actual[None, :].astype(np.int64), len(profile), axis=0)
        targets[:, i] = np.clip(here + np.rint(profile * ppu).astype(np.int64), min(lo, here),
                                max(hi, here))
        # a step needs no renewal for the time it takes (plus the lease); hold-to-run does
        lease = self.lease_cycles if mode == "continuous" else len(profile) + self.lease_cycles
        handle = self.hardware.start_stream(targets, lease_cycles=lease, from_outside=True)
        jog = Jog(new_id("g"), axis, mode, round(goal / ppu, 4), who, handle, lease)
        self._jog = jog
        return self.describe(jog)

    def renew(self, jog_id: str) -> dict:
        """Renew a hold-to-run jog's lease. Refused (409) once it stops: a lapsed lease, a stop,
        its soft limit or a fault cannot be undone by a renewal; start a new jog."""
        j = self._require(jog_id)
        if j.mode == "continuous":
            j.handle.renew(j.lease_cycles)
        out = self.describe(j)
        if out["state"] != "running":
            raise InvalidTransition(f"jog '{jog_id}' is {out['state']} ({out['message'] or 'ended'}):"
                                    " start a new one")
        return out

    def stop(self, why: str = "stop") -> dict | None:
        """Halt the jog in motion along its profile and wait until it stands still."""
        j = self.active
        if j is None:
            return None
        j.stopped_by = why
        j.handle.halt()
        # the stop from jog speed takes v/a + a/j; a whole second and more is generous
        j.handle.wait(STOP_WAIT_S)
        return self.describe(j)

    def quick_stop(self) -> bool:
        """Stop the jog in motion along its profile and disable the drives; False: none."""
        j = self.active
        if j is None:
            return False
        j.stopped_by = "quick stop"
        j.handle.abort()
        return True

    def _require(self, jog_id: str) -> Jog:
        j = self._jog
        if j is None or j.id != jog_id:
            raise NotFound(f"no jog '{jog_id}'", field="jog_id")
        if j.handle.done:
            raise InvalidTransition(f"jog '{jog_id}' has ended ({j.handle.state}): start a new one")
        return j
