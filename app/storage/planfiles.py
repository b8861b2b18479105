"""A plan on disk: ``summary.json``, ``waypoints.csv`` and ``trajectory.csv`` (or ``.npz``).

Written atomically: everything goes into a temporary sibling directory that is renamed into
place only when complete, so a failure never leaves a half-written ``--out``, and nothing the
tool did not write is ever removed (:func:`check_out`). :func:`load_plan` reads a directory back
as the planner's one :class:`~app.planning.plan.Plan` type: what ``moldclean run``, the service's
plan library, the preview and a resume after a restart all use.

trajectory columns (one row per servo cycle; x..c are JOINT values, what the drives get):
``cycle,t_s,phase,layer,x_mm,y_mm,z_mm,c_deg,x_pulses,y_pulses,z_pulses,c_pulses``
"""
from __future__ import annotations

import csv
import io
import json
import os
import shutil
import stat
import tempfile
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    from ..planning.plan import Plan

TRAJECTORY_COLUMNS = ("cycle", "t_s", "phase", "layer", "x_mm", "y_mm", "z_mm", "c_deg",
                      "x_pulses", "y_pulses", "z_pulses", "c_pulses")
WAYPOINT_COLUMNS = ("layer", "index", "x_mm", "y_mm", "z_mm")
FORMATS = ("csv", "npz")


class PlanFileError(ValueError):
    """A plan directory that is missing, incomplete or inconsistent."""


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


PLAN_FILES = frozenset({"summary.json", "waypoints.csv", "trajectory.csv", "trajectory.npz"})
#: the largest summary.json read (a real one is a few KiB)
MAX_SUMMARY_BYTES = 16 * 2**20


def regular_file(file: Path) -> None:
    """Raise PlanFileError unless ``file`` is a regular file (not a device, a pipe, a socket:
    reading ``/dev/zero`` never ends). A symbolic link to a regular file is fine."""
    try:
        mode = file.stat().st_mode
    except OSError as exc:
        raise PlanFileError(f"{file}: cannot read ({exc.strerror})") from None
    if not stat.S_ISREG(mode):
        raise PlanFileError(f"{file}: is not a regular file")


def read_bounded(file: Path, most: int) -> str:
    """The text of the regular file ``file``, refused (PlanFileError) beyond ``most`` bytes."""
    regular_file(file)
    with open(file, "rb") as fh:
        data = fh.read(most + 1)
    if len(data) > most:
        raise PlanFileError(f"{file}: larger than {most // 2**20} MiB")
    return data.decode()


def is_plan_dir(path: Path) -> bool:
    """A directory this tool wrote: only plan files, and a summary.json that names its
    trajectory file. Only such a directory is ever replaced without ``force``."""
    try:
        names = {p.name for p in path.iterdir()}
        summary = json.loads((path / "summary.json").read_text())
    except (OSError, ValueError):
        return False
    return names <= PLAN_FILES and isinstance(summary, dict) and "trajectory_file" in summary


def check_out(out: str | Path, force: bool = False) -> Path:
    """Where a plan may be written; raises PlanFileError naming the path before any work.

    Allowed: a new path, an empty directory, or a plan directory (replaced atomically). A file
    or any other non-empty directory is refused unless ``force``: then a file is replaced by
    the plan directory, and into a foreign directory only the plan's own files are written
    (everything else in it stays)."""
    out = Path(out).expanduser().absolute()
    if out.is_symlink() and not out.exists():
        raise PlanFileError(f"--out {out}: is a dangling symbolic link")
    if out.is_symlink():  # the plan goes where the link points; the link stays
        out = out.resolve()
    if out.is_dir():
        try:
            empty = next(out.iterdir(), None) is None
        except OSError as exc:
            raise PlanFileError(f"--out {out}: cannot read the directory ({exc.strerror})") from None
        if not (empty or force or is_plan_dir(out)):
            raise PlanFileError(f"--out {out}: is a non-empty directory that is not a plan "
                                "directory; choose a new path, or pass --force to write the "
                                "plan files into it (other files stay)")
    elif out.exists():
        if not force:
            raise PlanFileError(f"--out {out}: is a file, not a directory; choose another path "
                                "or pass --force to replace it")
    parent = out.parent
    if parent.exists() and not parent.is_dir():
        raise PlanFileError(f"--out {out}: {parent} is not a directory")
    return out


def write_plan_dir(out: str | Path, summary: dict, waypoints: list[np.ndarray], q: np.ndarray,
                   pulses: np.ndarray, phase: np.ndarray, layer: np.ndarray,
                   fmt: str = "csv", force: bool = False) -> Path:
    """Write a complete plan directory atomically (see :func:`check_out` for what may be
    replaced). Raises PlanFileError (bad ``out``, nothing touched) or OSError (I/O); on any
    failure nothing is left behind and an existing ``out`` is unchanged."""
    if fmt not in FORMATS:
        raise PlanFileError(f"format: must be one of {FORMATS}, got {fmt!r}")
    out = check_out(out, force)
    merge = out.is_dir() and not _replaceable(out)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.tmp-", dir=out.parent))
    except OSError as exc:
        raise PlanFileError(f"--out {out}: cannot create it ({exc.strerror})") from None
    try:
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
        if merge:
            _merge_into(tmp, out)
        else:
            os.chmod(tmp, 0o777 & ~_umask())     # mkdtemp makes it 0700: honour the umask
            _swap_into_place(tmp, out)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return out


def save_plan(plan, out: str | Path, fmt: str = "csv", force: bool = False, **extra) -> Path:
    """Write an :class:`app.planning.plan.Plan`; ``extra`` goes into summary.json
    (e.g. the request and the machine-config hash)."""
    summary = dict(plan.summary, **extra)
    return write_plan_dir(out, summary, plan.waypoints, plan.q, plan.pulses, plan.phase,
                          plan.layer, fmt, force)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def _replaceable(out: Path) -> bool:
    return next(out.iterdir(), None) is None or is_plan_dir(out)


def _merge_into(tmp: Path, out: Path) -> None:
    """``--force`` into a foreign directory: replace only the plan's files, the summary last
    (a reader that finds the new summary finds the new trajectory)."""
    for name in ("trajectory.csv", "trajectory.npz"):
        if not (tmp / name).exists() and (out / name).is_file():
            os.unlink(out / name)               # the other format's stale file
    for f in sorted(tmp.iterdir(), key=lambda f: f.name == "summary.json"):
        os.replace(f, out / f.name)


def _swap_into_place(tmp: Path, out: Path) -> None:
    """Rename ``tmp`` to ``out``; an existing ``out`` (plan directory, empty directory or, with
    force, a file) is moved aside first and removed only once the new one is in place."""
    old = None
    if out.exists() or out.is_symlink():
        old = out.parent / f".{out.name}.old-{os.getpid()}-{os.urandom(4).hex()}"
        os.rename(out, old)
    try:
        os.rename(tmp, out)
    except BaseException:
        if old is not None:
            os.rename(old, out)
        raise
    if old is not None:
        if old.is_dir() and not old.is_symlink():
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.unlink(old)


def load_plan(path: str | Path, machine) -> Plan:
    """Read a plan directory back as the planner's :class:`~app.planning.plan.Plan`, ready to
    stream, preview or resume on ``machine`` (an :class:`app.planning.machine.Machine`): the
    travel frame comes from the summary and the machine's kinematics, the waypoints from
    waypoints.csv. Raises PlanFileError naming the file and what is wrong."""
    from ..planning.plan import Plan
    from ..planning.travel import TravelFrame

    path = Path(path)
    try:
        summary = json.loads(read_bounded(path / "summary.json", MAX_SUMMARY_BYTES))
    except (OSError, ValueError) as exc:
        raise PlanFileError(f"{path}: no readable summary.json ({exc})") from None
    try:
        phases, cycle_s = summary["phases"], float(summary["cycle_s"])
        layers = summary["layers"]
        layer_cycles = np.array([[lay["first_cycle"], lay["end_cycle"]] for lay in layers],
                                dtype=np.int64).reshape(-1, 2)
        travel = summary["travel"]
        frame = TravelFrame(np.asarray(travel["center_mm"], dtype=float).reshape(2),
                            float(travel["safe_z_mm"]), machine.kinematics)
    except (KeyError, TypeError, ValueError) as exc:
        raise PlanFileError(f"{path / 'summary.json'}: not a moldclean plan summary "
                            f"(missing or bad {exc})") from None
    if abs(cycle_s - machine.cycle_s) > 1e-12:
        raise PlanFileError(f"{path}: planned at a {cycle_s * 1e3:g} ms cycle, this machine "
                            f"runs {machine.cycle_s * 1e3:g} ms: plan it again")
    name = summary.get("trajectory_file", "trajectory.csv")
    if name not in ("trajectory.csv", "trajectory.npz"):  # never a path out of the directory
        raise PlanFileError(f"{path / 'summary.json'}: trajectory_file must be trajectory.csv "
                            f"or trajectory.npz, got {str(name)[:80]!r}")
    for file in (path / name, path / "waypoints.csv"):
        regular_file(file)
    try:
        if name.endswith(".npz"):
            with np.load(path / name) as z:
                q, pulses, phase, layer = z["q"], z["pulses"], z["phase"], z["layer"]
        else:
            q, pulses, phase, layer = _read_csv(path / name, phases)
    except (OSError, KeyError, ValueError) as exc:
        raise PlanFileError(f"{path / name}: unreadable trajectory ({exc})") from None
    n = summary.get("n_cycles", len(q))
    if q.shape != (n, 4) or pulses.shape != (n, 4) or phase.shape != (n,) or layer.shape != (n,):
        raise PlanFileError(f"{path / name}: {len(q)} rows of shapes {q.shape}/{pulses.shape}, "
                            f"summary says {n} cycles of 4 axes")
    if len(layer_cycles) and (layer_cycles.min() < 0 or layer_cycles.max() > n):
        raise PlanFileError(f"{path / 'summary.json'}: layer cycles outside 0..{n}")
    waypoints = _read_waypoints(path / "waypoints.csv", len(layer_cycles))
    return Plan(cycle_s, q.astype(float), pulses.astype(np.int64), phase.astype(np.int8),
                layer.astype(np.int16), layer_cycles, waypoints, frame, summary)


def load_waypoints(path: str | Path) -> list[np.ndarray]:
    """Only the waypoints of a plan directory (its summary and waypoints.csv, not the
    trajectory): per layer, shape (n, 3) machine xyz [mm]."""
    path = Path(path)
    try:
        summary = json.loads(read_bounded(path / "summary.json", MAX_SUMMARY_BYTES))
        n_layers = len(summary["layers"])
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise PlanFileError(f"{path}: no readable summary.json ({exc})") from None
    regular_file(path / "waypoints.csv")
    return _read_waypoints(path / "waypoints.csv", n_layers)


def _read_waypoints(file: Path, n_layers: int) -> list[np.ndarray]:
    rows: dict[int, list[list[float]]] = {}
    try:
        with open(file, newline="") as fh:
            for r in csv.DictReader(fh):
                rows.setdefault(int(r["layer"]), []).append(
                    [float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"])])
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise PlanFileError(f"{file}: unreadable waypoints ({exc})") from None
    return [np.array(rows.get(i, []), dtype=float).reshape(-1, 3) for i in range(n_layers)]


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
