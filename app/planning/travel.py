"""Moves outside the contour: approach, layer steps, retract, and connecting/re-entry moves.

Every move is a chain of jerk-limited straight joint-space legs (``moves.make_move``) that start
and end at rest. A leg never crosses the wall: a point below the travel height (rim − clearance)
is inside the mold, so it first moves horizontally to the mold axis (the cross-sections are
star-shaped about it), then vertically along the axis; travel happens above the rim; the descent
is along the axis and the last leg goes out horizontally to the target. This holds for any taper
sign (big end up or down). C turns only during the travel leg above the rim.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from .errors import InfeasiblePlan
from .kinematics import Kinematics
from .machine import Machine
from .moves import make_move
from .path import FloatArray


@dataclass(frozen=True)
class TravelFrame:
    """Where it is safe to travel.

    center_xy : (2,) mold axis in the machine frame [mm]
    safe_z_mm : machine z of the travel height (rim_z − clearance; Z points down) [mm]
    """

    center_xy: FloatArray
    safe_z_mm: float
    kin: Kinematics

    def machine_xyz(self, q: FloatArray) -> FloatArray:
        xyz: FloatArray = self.kin.fk(np.atleast_2d(q))[0][0]
        return xyz

    def joint(self, xyz: FloatArray, c_deg: float) -> FloatArray:
        facing = self.kin.facing_offset_deg + self.kin.facing_sign * c_deg
        q: FloatArray = self.kin.ik(np.atleast_2d(xyz), np.array([facing]))[0]
        q[3] = c_deg
        return q

    def below_travel_height(self, q: FloatArray) -> bool:
        return bool(self.machine_xyz(q)[2] > self.safe_z_mm + 1e-6)


def make_travel_frame(machine: Machine, center_xy: ArrayLike, rim_z_mm: float) -> TravelFrame:
    frame = TravelFrame(np.asarray(center_xy, float), float(rim_z_mm) - machine.clearance_mm,
                        machine.kinematics)
    q_safe = frame.joint(np.array([*frame.center_xy, frame.safe_z_mm]), 0.0)
    lo, hi = machine.limits.q_min[2], machine.limits.q_max[2]
    if not lo <= q_safe[2] <= hi:
        raise InfeasiblePlan(
            f"travel height z = {frame.safe_z_mm:g} mm (rim − clearance {machine.clearance_mm:g}"
            f" mm) needs joint z = {q_safe[2]:g} mm, outside axis z range {lo:g}..{hi:g}",
            field="mold.rim_z_mm")
    return frame


def transfer_points(q_from: FloatArray, q_to: FloatArray, frame: TravelFrame) -> list[FloatArray]:
    """Corner points of the safe chain from q_from to q_to (both included)."""
    pts = [np.asarray(q_from, float)]
    c_from, c_to = float(q_from[3]), float(q_to[3])
    cx, cy = frame.center_xy
    if frame.below_travel_height(q_from):
        z = frame.machine_xyz(q_from)[2]
        pts.append(frame.joint(np.array([cx, cy, z]), c_from))
        pts.append(frame.joint(np.array([cx, cy, frame.safe_z_mm]), c_from))
    if frame.below_travel_height(q_to):
        z = frame.machine_xyz(q_to)[2]
        pts.append(frame.joint(np.array([cx, cy, frame.safe_z_mm]), c_to))
        pts.append(frame.joint(np.array([cx, cy, z]), c_to))
    pts.append(np.asarray(q_to, float))
    return pts


def chain_moves(points: list[FloatArray], machine: Machine) -> FloatArray:
    """Sampled chain of rest-to-rest legs through ``points``; shape (K, 4), joins not repeated."""
    rows = [np.asarray(points[0], float)[None, :]]
    for a, b in zip(points[:-1], points[1:]):
        leg = make_move(a, b, machine.limits, machine.cycle_s)
        rows.append(leg[1:])
    return np.concatenate(rows, axis=0)


def make_transfer(q_from: ArrayLike, q_to: ArrayLike, machine: Machine,
                  frame: TravelFrame) -> FloatArray:
    """Safe, limit-checked move between any two joint positions; shape (K, 4), rows 0 and −1
    exactly q_from and q_to."""
    return chain_moves(transfer_points(np.asarray(q_from, float), np.asarray(q_to, float),
                                       frame), machine)
