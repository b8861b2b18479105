"""The plan library: plans made by the service, on disk (``<data>/plans/<id>/``) and in SQLite.

Planning is pure CPU work (call :meth:`PlanLibrary.create` off the event loop); a request is
first checked against the service's work limits (``app.planning.budget``), so an oversized one
is refused before any work. Loaded plans are cached up to ``cache_bytes`` of arrays (least
recently used out first), so a job, its preview and its trajectory share one copy and the
service's memory returns to about its idle size after large plans.
"""
from __future__ import annotations

import csv
import shutil
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from ..planfiles import read_plan_dir, save_plan
from ..storage import Storage, new_id
from .errors import NotFound, PlanMismatch, quoted_id


class PlanLibrary:
    def __init__(self, storage: Storage, root: Path, machine, machine_hash: str,
                 cache_bytes: int = 256 * 2**20, planner=None, limits=None,
                 retention_s: float = 0.0) -> None:
        """``planner(job, machine[, cancel]) -> Plan``; the service runs it in a worker
        *process* so long numeric calls that hold the GIL never delay the cycle thread (SYNC
        loss). ``limits``: :class:`~app.planning.budget.WorkLimits` checked before planning.
        ``retention_s``: plans older than this are deleted by :meth:`prune` (0 = never)."""
        self.storage = storage
        self.root = Path(root)
        self.machine = machine
        self.machine_hash = machine_hash
        self._cache: OrderedDict[str, Any] = OrderedDict()
        self._cache_bytes = cache_bytes
        self._lock = threading.Lock()
        self._planner = planner
        self.limits = limits
        self.retention_s = retention_s

    def create(self, request: dict, job, cancel: threading.Event | None = None) -> dict:
        """Plan ``job`` (the request's value objects), store it, return ``{id, summary}``.

        Raises the planning errors (InvalidRequest, InfeasiblePlan …) with nothing stored;
        a request over the work limits is refused before planning. ``cancel`` set (the client
        went away) stops the planning and stores nothing (``CancelledError``)."""
        from concurrent.futures import CancelledError

        if self.limits is not None:
            from ..planning.budget import check_budget, estimate_work

            check_budget(job, estimate_work(job, self.machine), self.limits)
        plan = self._plan(job, cancel)
        if cancel is not None and cancel.is_set():
            raise CancelledError("the client went away; the plan is not stored")
        plan_id = new_id("p")
        folder = self.root / plan_id
        save_plan(plan, folder, fmt="npz", request=request, config_hash=self.machine_hash)
        _private(folder)
        self.storage.add_plan(plan_id, request, self.machine_hash, plan.summary, str(folder))
        self._remember(plan_id, plan)
        self.prune()
        return {"id": plan_id, "summary": plan.summary}

    def add_dir(self, folder: str | Path, request: dict | None = None) -> str:
        """Register an existing plan directory (``moldclean run``); returns the new id."""
        stored = read_plan_dir(folder)
        plan_id = new_id("p")
        self.storage.add_plan(plan_id, request or stored.summary.get("request") or {},
                              stored.summary.get("config_hash", ""), stored.summary,
                              str(Path(folder).resolve()))
        self._remember(plan_id, stored)
        return plan_id

    def record(self, plan_id: str) -> dict:
        row = self.storage.get_plan(plan_id)
        if row is None:
            raise NotFound(f"no plan {quoted_id(plan_id)}", field="plan_id")
        return row

    def load(self, plan_id: str):
        """The plan's arrays: a Plan (made here) or a StoredPlan (read back from disk)."""
        with self._lock:
            if plan_id in self._cache:
                self._cache.move_to_end(plan_id)
                return self._cache[plan_id]
        row = self.record(plan_id)
        stored = read_plan_dir(row["files_dir"])
        plan = self._replan(row, stored) if row["request"] else stored
        self._remember(plan_id, plan)
        return plan

    def _replan(self, row: dict, stored):
        """After a restart: plan the stored request again (deterministic) to get the full Plan
        (travel frame for re-entry moves), and insist it is the stream on disk, cycle by cycle:
        what was previewed and partly run is exactly what continues."""
        from ..schemas import PlanRequest

        if row["machine_hash"] != self.machine_hash:
            return stored  # not runnable here anyway (refused by the runner); keep the files
        plan = self._plan(PlanRequest.model_validate(row["request"]).to_job())
        if plan.pulses.shape != stored.pulses.shape or not np.array_equal(plan.pulses,
                                                                        stored.pulses):
            raise PlanMismatch(f"plan {row['id']}: planning its request again no longer gives "
                               "the stored stream (planner changed?); plan it again",
                               field="plan_id")
        return plan

    def waypoints(self, plan_id: str) -> list[np.ndarray]:
        """Waypoints per layer, each shape (n, 3) machine xyz [mm] (from waypoints.csv)."""
        plan = self.load(plan_id)
        if getattr(plan, "waypoints", None) is not None:
            return [np.asarray(w, dtype=float).reshape(-1, 3) for w in plan.waypoints]
        rows: dict[int, list[list[float]]] = {}
        with open(Path(self.record(plan_id)["files_dir"]) / "waypoints.csv", newline="") as fh:
            for r in csv.DictReader(fh):
                rows.setdefault(int(r["layer"]), []).append(
                    [float(r["x_mm"]), float(r["y_mm"]), float(r["z_mm"])])
        return [np.array(rows.get(i, []), dtype=float).reshape(-1, 3)
                for i in range(max(rows, default=-1) + 1)]

    def _plan(self, job, cancel: threading.Event | None = None):
        if self._planner is not None:
            if cancel is not None:
                return self._planner(job, self.machine, cancel)
            return self._planner(job, self.machine)
        from ..planning.plan import make_plan

        return make_plan(job, self.machine)

    def _remember(self, plan_id: str, plan: Any) -> None:
        """Cache ``plan``, then drop the least recently used until the arrays fit in
        ``cache_bytes`` (a plan larger than the whole cache is not kept)."""
        with self._lock:
            self._cache[plan_id] = plan
            self._cache.move_to_end(plan_id)
            total = sum(_nbytes(p) for p in self._cache.values())
            while self._cache and total > self._cache_bytes:
                _, dropped = self._cache.popitem(last=False)
                total -= _nbytes(dropped)

    def cached_bytes(self) -> int:
        """Bytes of plan arrays held in memory now (diagnostics and tests)."""
        with self._lock:
            return sum(_nbytes(p) for p in self._cache.values())

    def forget(self, plan_id: str) -> None:
        with self._lock:
            self._cache.pop(plan_id, None)

    def delete(self, plan_id: str) -> None:
        """Delete a plan: its files, and its record (kept, marked deleted, when finished jobs
        refer to it). A job that may still run it (active, interrupted or faulted) → ``Busy``,
        nothing deleted. Only directories under the library's root are removed (a plan
        registered by ``moldclean run`` keeps the user's folder)."""
        from .errors import Busy
        from .states import ACTIVE, RESUMABLE

        row = self.record(plan_id)
        job = self.storage.plan_in_use(plan_id, [s.value for s in ACTIVE | RESUMABLE])
        if job is not None:
            raise Busy(f"plan {plan_id} is used by job {job}; abort or finish it first",
                       field="plan_id")
        self.forget(plan_id)
        self.storage.delete_plan(plan_id)
        folder = Path(row["files_dir"])
        if folder.parent == self.root:
            shutil.rmtree(folder, ignore_errors=True)


    def prune(self) -> list[str]:
        """The retention rule (``[service] plan_retention_days``): delete the plans older than
        ``retention_s`` that no job may still run; returns their ids."""
        import time

        from .errors import Busy

        if not self.retention_s:
            return []
        gone = []
        for plan_id in self.storage.plans_before(time.time() - self.retention_s):
            try:
                self.delete(plan_id)
            except (Busy, NotFound):
                continue
            gone.append(plan_id)
        return gone


def _private(folder: Path) -> None:
    """Plan files 0600, folders 0700, whatever the umask (the data directory is private)."""
    import os

    os.chmod(folder.parent, 0o700)
    os.chmod(folder, 0o700)
    for p in folder.rglob("*"):
        os.chmod(p, 0o700 if p.is_dir() else 0o600)


def _nbytes(plan: Any) -> int:
    """Bytes of a plan's per-cycle arrays (what dominates its memory)."""
    return sum(getattr(getattr(plan, name, None), "nbytes", 0)
               for name in ("q", "pulses", "phase", "layer"))
