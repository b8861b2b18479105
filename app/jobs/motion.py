"""What one run of a job streams, and how far the drives have got.

A run = a limit-checked move from the drives' actual position to the start of the run (the
plan's first point, or the start of a layer) followed by every planned cycle
from there to the end, unchanged. Stream rows map to plan cycles by a fixed offset.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from drivers.cycle.scaling import RATE_MAX

from ..planning.plan import Plan
from ..planning.pulses import to_pulses
from ..planning.travel import make_transfer
from .errors import PlanMismatch


@dataclass(frozen=True)
class Segment:
    """targets : ndarray, shape (n, 4), int64 counts — what the streamer gets.

    prefix : rows of the connecting / re-entry move before plan cycle ``first_cycle``;
    stream row ``i`` is plan cycle ``first_cycle + i − prefix`` (negative: still approaching).
    """

    targets: np.ndarray
    prefix: int
    first_cycle: int
    start_layer: int

    def plan_cycle(self, row: float) -> int:
        return int(math.floor(row)) + self.first_cycle - self.prefix


def first_cycle_of(plan: Plan, start_layer: int) -> int:
    lc = plan.layer_cycles
    if start_layer <= 0:
        return 0
    if start_layer < len(lc):
        return int(lc[start_layer, 0])
    return int(lc[-1, 1]) if len(lc) else 0  # every layer done: only the retract is left


def build_segment(plan: Plan, machine, actual: np.ndarray, start_layer: int) -> Segment:
    """Move from ``actual`` (int64 counts, shape (4,)) to the run's start (the plan's first
    point, or the start of layer ``start_layer``), then the plan from there.

    The move is the planning core's limit-checked safe transfer (into the mold axis, up above
    the rim, across, down the axis, out) in the plan's travel frame — the same chain the plan
    uses for its own approach and retract."""
    lc = plan.layer_cycles
    if not 0 <= start_layer <= len(lc):
        raise PlanMismatch(f"start_layer {start_layer} outside 0..{len(lc) - 1}",
                           field="start_layer")
    ppu = np.asarray(machine.pulses_per_unit, dtype=float)
    q_actual = np.asarray(actual, dtype=float) / ppu
    first = first_cycle_of(plan, start_layer)
    move = make_transfer(q_actual, plan.q[first], machine, plan.travel)
    tail = np.asarray(plan.pulses[first:], dtype=np.int64)
    if len(move) == 0:
        move_p = np.asarray(actual, dtype=np.int64).reshape(1, 4)
    else:
        move_p = to_pulses(move, ppu, machine.max_pulses_per_cycle)
        move_p[0] = actual  # the move starts at the measured position (rounding of /ppu·ppu)
    if len(tail) and np.any(np.abs(move_p[-1] - tail[0]) > 1):
        raise PlanMismatch(f"connecting move ends at {move_p[-1].tolist()}, the plan continues "
                           f"at {tail[0].tolist()} counts", field="start_layer")
    targets = np.vstack([move_p[:-1], tail]) if len(tail) else move_p
    return Segment(np.ascontiguousarray(targets, dtype=np.int64), len(move_p) - 1, first,
                   start_layer)


def acked_row(snap) -> float:
    """A lower bound of the stream row the drives have acknowledged (−1: none yet).

    The streamer advances at most ``RATE_MAX`` rows per cycle (the feed override), so the
    acknowledged row is at most ``RATE_MAX · (cycle_sent − 1 − cycle_acked)`` rows behind the
    row last sent."""
    if snap.cycle_acked < 0:
        return -1.0
    lag = max(0, snap.cycle_sent - 1 - snap.cycle_acked)
    return max(-1.0, math.floor(snap.path_index - RATE_MAX * lag))


def layers_done(plan: Plan, plan_cycle: int) -> int:
    """Number of leading layers whose contour is acknowledged through its last cycle."""
    lc = plan.layer_cycles
    return int(np.count_nonzero(lc[:, 1] <= plan_cycle))


def layer_at(plan: Plan, plan_cycle: int) -> int:
    """The layer whose contour or preceding step is under way at ``plan_cycle`` (0..L−1)."""
    lc = plan.layer_cycles
    if not len(lc):
        return -1
    return min(int(np.count_nonzero(lc[:, 1] <= plan_cycle)), len(lc) - 1)
