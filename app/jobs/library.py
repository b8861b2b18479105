"""The plan library: plans made by the service, on disk (``<data>/plans/<id>/``) and in SQLite.

Planning is pure CPU work (call :meth:`PlanLibrary.create` off the event loop). Loaded plans
are cached (a few, they can be large) so a job, its preview and its trajectory share one copy.
"""
from __future__ import annotations

import csv
import threading
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from ..planfiles import read_plan_dir, save_plan
from ..storage import Storage, new_id
from .errors import NotFound, PlanMismatch


class PlanLibrary:
    def __init__(self, storage: Storage, root: Path, machine, machine_hash: str,
                 cache_size: int = 4, planner=None) -> None:
        """``planner(job, machine) -> Plan``; the service runs it in a worker *process* so
        long numeric calls that hold the GIL never delay the cycle thread (SYNC loss)."""
        self.storage = storage
        self.root = Path(root)
        self.machine = machine
        self.machine_hash = machine_hash
        self._cache: OrderedDict[str, Any] = OrderedDict()
        self._cache_size = cache_size
        self._lock = threading.Lock()
        self._planner = planner

    def create(self, request: dict, job) -> dict:
        """Plan ``job`` (the request's value objects), store it, return ``{id, summary}``.

        Raises the planning errors (InvalidRequest, InfeasiblePlan …) with nothing stored."""
        plan = self._plan(job)
        plan_id = new_id("p")
        folder = self.root / plan_id
        save_plan(plan, folder, fmt="npz", request=request, config_hash=self.machine_hash)
        self.storage.add_plan(plan_id, request, self.machine_hash, plan.summary, str(folder))
        self._remember(plan_id, plan)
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
            raise NotFound(f"no plan {plan_id!r}", field="plan_id")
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

    def _plan(self, job):
        if self._planner is not None:
            return self._planner(job, self.machine)
        from ..planning.plan import make_plan

        return make_plan(job, self.machine)

    def _remember(self, plan_id: str, plan: Any) -> None:
        with self._lock:
            self._cache[plan_id] = plan
            self._cache.move_to_end(plan_id)
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
