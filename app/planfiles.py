"""A plan on disk: ``summary.json``, ``waypoints.csv`` and ``trajectory.csv`` (or ``.npz``).

Written atomically: everything goes into a temporary sibling directory that is renamed into
place only when complete, so a failure never leaves a half-written ``--out``.
The same directory is what ``moldclean run`` and the service stream from.

trajectory columns (one row per servo cycle; x..c are JOINT values, what the drives get):
``cycle,t_s,phase,layer,x_mm,y_mm,z_mm,c_deg,x_pulses,y_pulses,z_pulses,c_pulses``
"""
from __future__ import annotations

import csv
import io
import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

TRAJECTORY_COLUMNS = ("cycle", "t_s", "phase", "layer", "x_mm", "y_mm", "z_mm", "c_deg",
                      "x_pulses", "y_pulses", "z_pulses", "c_pulses")
WAYPOINT_COLUMNS = ("layer", "index", "x_mm", "y_mm", "z_mm")
FORMATS = ("csv", "npz")


class PlanFileError(ValueError):
    """A plan directory that is missing, incomplete or inconsistent."""


@dataclass(frozen=True)
class StoredPlan:
    """What a plan directory holds (enough to stream it without re-planning).

    q : ndarray (K, 4) float joint [mm, mm, mm, deg];  pulses : ndarray (K, 4) int64
    phase : ndarray (K,) int8 (index into summary["phases"]);  layer : ndarray (K,) int16
    """

    summary: dict
    q: np.ndarray
    pulses: np.ndarray
    phase: np.ndarray
    layer: np.ndarray

    @property
    def cycle_s(self) -> float:
        return float(self.summary["cycle_s"])

    @property
    def layer_cycles(self) -> np.ndarray:
        return np.array([[l["first_cycle"], l["end_cycle"]] for l in self.summary["layers"]],
                        dtype=np.int64).reshape(-1, 2)


def trajectory_csv(phases, q, pulses, phase, layer, cycle_s, rows: slice | np.ndarray
                   = slice(None)) -> str:
    """CSV text of (a selection of) the stream; used by files and the REST endpoint."""
    idx = np.arange(len(q))[rows]
    out = io.StringIO()
    out.write(",".join(TRAJECTORY_COLUMNS) + "\n")
    names = np.asarray(phases, dtype=object)[phase[idx]]
    t = idx * cycle_s
    qq, pp, ll = q[idx], pulses[idx], layer[idx]
    for k in range(len(idx)):
        out.write(f"{idx[k]},{t[k]:.6f},{names[k]},{ll[k]},{qq[k, 0]:.6f},{qq[k, 1]:.6f},"
                  f"{qq[k, 2]:.6f},{qq[k, 3]:.6f},{pp[k, 0]},{pp[k, 1]},{pp[k, 2]},{pp[k, 3]}\n")
    return out.getvalue()


def write_plan_dir(out: str | Path, summary: dict, waypoints: list[np.ndarray], q: np.ndarray,
                   pulses: np.ndarray, phase: np.ndarray, layer: np.ndarray,
                   fmt: str = "csv") -> Path:
    """Write a complete plan directory atomically; replaces an existing ``out``."""
    if fmt not in FORMATS:
        raise PlanFileError(f"format: must be one of {FORMATS}, got {fmt!r}")
    out = Path(out).resolve()
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    try:
        os.chmod(tmp, 0o755)                    # mkdtemp makes it 0700
        summary = dict(summary, trajectory_file="trajectory." + fmt)
        (tmp / "summary.json").write_text(json.dumps(summary, indent=2, allow_nan=False) + "\n")
        with open(tmp / "waypoints.csv", "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(WAYPOINT_COLUMNS)
            for li, pts in enumerate(waypoints):
                for i, p in enumerate(pts):
                    w.writerow([li, i, f"{p[0]:.6f}", f"{p[1]:.6f}", f"{p[2]:.6f}"])
        if fmt == "csv":
            text = trajectory_csv(summary["phases"], q, pulses, phase, layer, summary["cycle_s"])
            (tmp / "trajectory.csv").write_text(text)
        else:
            np.savez(tmp / "trajectory.npz", q=q, pulses=pulses, phase=phase, layer=layer)
        for f in tmp.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        _swap_into_place(tmp, out)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    return out


def save_plan(plan, out: str | Path, fmt: str = "csv", **extra) -> Path:
    """Write an :class:`app.planning.plan.Plan`; ``extra`` goes into summary.json
    (e.g. the request and the machine-config hash)."""
    summary = dict(plan.summary, **extra)
    return write_plan_dir(out, summary, plan.waypoints, plan.q, plan.pulses, plan.phase,
                          plan.layer, fmt)


def _swap_into_place(tmp: Path, out: Path) -> None:
    old = None
    if out.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{out.name}.old-", dir=out.parent))
        os.rmdir(old)
        os.rename(out, old)
    try:
        os.rename(tmp, out)
    except BaseException:
        if old is not None:
            os.rename(old, out)
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def read_plan_dir(path: str | Path) -> StoredPlan:
    """Load a plan directory written by :func:`write_plan_dir`."""
    path = Path(path)
    try:
        summary = json.loads((path / "summary.json").read_text())
    except (OSError, ValueError) as exc:
        raise PlanFileError(f"{path}: no readable summary.json ({exc})") from None
    name = summary.get("trajectory_file", "trajectory.csv")
    try:
        if name.endswith(".npz"):
            with np.load(path / name) as z:
                q, pulses, phase, layer = z["q"], z["pulses"], z["phase"], z["layer"]
        else:
            q, pulses, phase, layer = _read_csv(path / name, summary["phases"])
    except (OSError, KeyError, ValueError) as exc:
        raise PlanFileError(f"{path / name}: unreadable trajectory ({exc})") from None
    if len(q) != summary.get("n_cycles", len(q)):
        raise PlanFileError(f"{path / name}: {len(q)} rows, summary says {summary['n_cycles']}")
    return StoredPlan(summary, q.astype(float), pulses.astype(np.int64),
                      phase.astype(np.int8), layer.astype(np.int16))


def _read_csv(file: Path, phases: list[str]):
    with open(file, newline="") as fh:
        header = fh.readline().strip().split(",")
        if tuple(header) != TRAJECTORY_COLUMNS:
            raise ValueError(f"columns {header} are not {list(TRAJECTORY_COLUMNS)}")
        rows = list(csv.reader(fh))
    arr = np.array(rows, dtype=object).reshape(-1, len(TRAJECTORY_COLUMNS))
    code = {name: i for i, name in enumerate(phases)}
    phase = np.array([code[p] for p in arr[:, 2]], dtype=np.int8)
    layer = arr[:, 3].astype(np.int64)
    q = arr[:, 4:8].astype(float)
    pulses = arr[:, 8:12].astype(np.int64)
    return q, pulses, phase, layer
