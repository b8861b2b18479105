"""Gantry kinematics from a Craig modified-DH (MD-H) table.

Row i (1-based) holds (alpha_{i-1} [deg], a_{i-1} [mm], d_i [mm], theta_i [deg], joint); the
link transform is ``RotX(α)·TransX(a)·RotZ(θ)·TransZ(d)``. A "prismatic" joint adds its variable
to d [mm], a "revolute" one adds it to θ [deg]. The gantry table has three prismatic rows then one
revolute row (the brush, C). The paper's Table 1 is ``PAPER_TABLE1``.

Machine frame (the frame every other module uses): origin = base origin, X/Y/Z = the unit z axes
of frames 1/2/3 in the base frame (the directions joints 1/2/3 move). They must be orthonormal.
Machine position = projection of the base-frame tool position on X, Y, Z. Because prismatic joints
do not rotate anything and the revolute joint is last, the position is affine in (d1, d2, d3) and
independent of θ4; with orthonormal axes it is exactly ``p = (d1, d2, d3) + p0``. With Table 1,
p0 = (300, 200, 400) and (X, Y, Z) is right-handed (so, with Z pointing down into the mold,
increasing polar angle in X-Y looks CLOCKWISE from above).

Facing angle [deg] = direction of the tool frame's x axis projected on machine X-Y,
``atan2(x4·Y, x4·X)``. The tool z axis must be ±Z (C rotates about the vertical); then
``facing = facing_offset_deg + facing_sign·θ4`` exactly (Table 1: offset 0, sign +1, so
facing = θ4). ``fk``/``ik`` use this map unwrapped (no modulo), so C stays continuous.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from .errors import InvalidRequest
from .path import FloatArray


@dataclass(frozen=True)
class MDHRow:
    """One MD-H row: alpha_{i-1} [deg], a_{i-1} [mm], d_i [mm], theta_i [deg], joint type."""

    alpha_deg: float
    a_mm: float
    d_mm: float
    theta_deg: float
    joint: str   # "prismatic" | "revolute"


PAPER_TABLE1: tuple[MDHRow, ...] = (
    MDHRow(0.0, 0.0, 300.0, 0.0, "prismatic"),
    MDHRow(-90.0, 0.0, 200.0, 90.0, "prismatic"),
    MDHRow(-90.0, 0.0, 400.0, 180.0, "prismatic"),
    MDHRow(0.0, 0.0, 0.0, 0.0, "revolute"),
)

_ROW_KEYS = ("alpha_deg", "a_mm", "d_mm", "theta_deg", "joint")


def _link(alpha: FloatArray, a: FloatArray, theta: FloatArray, d: FloatArray) -> FloatArray:
    """Vectorized RotX(α)·TransX(a)·RotZ(θ)·TransZ(d), angles [rad]; inputs shape (n,) -> (n,4,4)."""
    ca, sa, ct, st = np.cos(alpha), np.sin(alpha), np.cos(theta), np.sin(theta)
    n = theta.shape[0]
    t = np.zeros((n, 4, 4))
    t[:, 0, 0], t[:, 0, 1], t[:, 0, 3] = ct, -st, a
    t[:, 1, 0], t[:, 1, 1], t[:, 1, 2], t[:, 1, 3] = ca * st, ca * ct, -sa, -sa * d
    t[:, 2, 0], t[:, 2, 1], t[:, 2, 2], t[:, 2, 3] = sa * st, sa * ct, ca, ca * d
    t[:, 3, 3] = 1.0
    return t


@dataclass(frozen=True)
class Kinematics:
    """Gantry kinematics. rows : the MD-H table; axes : shape (3, 3), rows = machine X, Y, Z as
    base-frame unit vectors; p0_mm : shape (3,), machine tool position at q = 0 [mm];
    facing_offset_deg, facing_sign : facing = offset + sign·θ4."""

    rows: tuple[MDHRow, ...]
    axes: FloatArray
    p0_mm: FloatArray
    facing_offset_deg: float
    facing_sign: float

    def transforms(self, q: ArrayLike) -> FloatArray:
        """Base-frame transforms of frames 1..4 from the table, q shape (n, 4) -> (n, 4, 4, 4)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        n = q.shape[0]
        out = np.empty((n, len(self.rows), 4, 4))
        acc = np.broadcast_to(np.eye(4), (n, 4, 4))
        for i, row in enumerate(self.rows):
            d = np.full(n, row.d_mm) + (q[:, i] if row.joint == "prismatic" else 0.0)
            th = np.full(n, row.theta_deg) + (q[:, i] if row.joint == "revolute" else 0.0)
            acc = acc @ _link(np.full(n, np.deg2rad(row.alpha_deg)), np.full(n, row.a_mm),
                              np.deg2rad(th), d)
            out[:, i] = acc
        return out

    def fk_chain(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """FK evaluated through the matrix chain: (p (n,3) machine mm, facing (n,) deg in (−180, 180])."""
        t = self.transforms(q)[:, -1]
        p = t[:, :3, 3] @ self.axes.T
        x4 = t[:, :3, 0] @ self.axes.T
        return p, np.rad2deg(np.arctan2(x4[:, 1], x4[:, 0]))

    def fk(self, q: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """q shape (n, 4) [mm, mm, mm, deg] -> (p shape (n, 3) machine [mm], facing (n,) [deg],
        unwrapped: facing = offset + sign·θ4)."""
        q = np.atleast_2d(np.asarray(q, dtype=float))
        return q[:, :3] + self.p0_mm, self.facing_offset_deg + self.facing_sign * q[:, 3]

    def ik(self, p: ArrayLike, facing_deg: ArrayLike) -> FloatArray:
        """p shape (n, 3) machine [mm], facing (n,) [deg] -> q shape (n, 4) [mm, mm, mm, deg]
        (exact inverse of ``fk``; the facing angle is not wrapped)."""
        p = np.atleast_2d(np.asarray(p, dtype=float))
        c = (np.atleast_1d(np.asarray(facing_deg, dtype=float)) - self.facing_offset_deg) * self.facing_sign
        return np.column_stack([p - self.p0_mm, c])


def _as_row(r: Any) -> MDHRow:
    if isinstance(r, MDHRow):
        return r
    if isinstance(r, Mapping):
        return MDHRow(*(r[k] for k in _ROW_KEYS))
    return MDHRow(*r)


def make_kinematics(rows: Iterable[Any] = PAPER_TABLE1) -> Kinematics:
    """Build ``Kinematics`` from MD-H rows (``MDHRow``, mappings with keys alpha_deg, a_mm,
    d_mm, theta_deg, joint, or 5-sequences in that order). Refuses (InvalidRequest,
    field "kinematics.rows") anything that is not a P-P-P-R gantry with orthonormal prismatic
    axes and the brush axis along ±Z."""
    try:
        rows_t = tuple(_as_row(r) for r in rows)
    except (KeyError, TypeError) as exc:
        raise InvalidRequest(f"each row needs {_ROW_KEYS}: {exc}", field="kinematics.rows") from exc
    types = tuple(r.joint for r in rows_t)
    if types != ("prismatic", "prismatic", "prismatic", "revolute"):
        raise InvalidRequest(f"expected joints (prismatic, prismatic, prismatic, revolute), got {types}",
                             field="kinematics.rows")
    kin = Kinematics(rows_t, np.eye(3), np.zeros(3), 0.0, 1.0)
    t = kin.transforms(np.zeros((1, 4)))[0]
    axes = np.stack([t[i, :3, 2] for i in range(3)])
    gram_err = float(np.max(np.abs(axes @ axes.T - np.eye(3))))
    if gram_err > 1e-9:
        raise InvalidRequest(f"the axes of joints 1-3 must be orthonormal (|ZᵀZ − I| = {gram_err:.3g})",
                             field="kinematics.rows")
    z4 = t[3, :3, 2]
    zdir = np.cross(axes[0], axes[1])         # normal of the machine X-Y plane
    sign = float(np.sign(z4 @ zdir))
    if abs(abs(z4 @ zdir) - 1.0) > 1e-9:
        raise InvalidRequest("the brush axis (z of frame 4) must be parallel to the machine Z axis",
                             field="kinematics.rows")
    p0 = axes @ t[3, :3, 3]
    x4 = axes @ t[3, :3, 0]
    offset = float(np.round(np.rad2deg(np.arctan2(x4[1], x4[0])), 9)) + 0.0  # snap 1e-15 noise
    return Kinematics(rows_t, axes, p0, offset, sign)
