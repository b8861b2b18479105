"""The plan library: plans made by the service, on disk (``<data>/plans/<id>/``) and in SQLite.

Planning is pure CPU work (call :meth:`PlanLibrary.create` off the event loop). Loaded plans
are cached (a few, they can be large) so a job, its preview and its trajectory share one copy.
"""
from __future__ import annotations

import threading
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..planfiles import PlanFileError, load_plan, save_plan
from ..planning.plan import Plan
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
        self._cache: OrderedDict[str, Plan] = OrderedDict()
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
        """Register an existing plan directory (``moldclean run``); returns the new id.
        Raises PlanFileError when it is not a plan this machine can read. A plan written
        without a machine-config hash is taken as made for this machine (the operator paired
        them); one with another machine's hash is registered as such and refused to run."""
        plan = load_plan(folder, self.machine)
        plan_id = new_id("p")
        self.storage.add_plan(plan_id, request or plan.summary.get("request") or {},
                              plan.summary.get("config_hash") or self.machine_hash,
                              plan.summary, str(Path(folder).resolve()))
        self._remember(plan_id, plan)
        return plan_id

    def record(self, plan_id: str) -> dict:
        row = self.storage.get_plan(plan_id)
        if row is None:
            raise NotFound(f"no plan {plan_id!r}", field="plan_id")
        return row

    def load(self, plan_id: str) -> Plan:
        """The plan (cached; read back from its directory after a restart, never re-planned:
        what was previewed and partly run is exactly what continues)."""
        with self._lock:
            if plan_id in self._cache:
                self._cache.move_to_end(plan_id)
                return self._cache[plan_id]
        row = self.record(plan_id)
        try:
            plan = load_plan(row["files_dir"], self.machine)
        except PlanFileError as exc:
            raise PlanMismatch(f"plan {plan_id}: {exc}", field="plan_id") from None
        self._remember(plan_id, plan)
        return plan

    def waypoints(self, plan_id: str) -> list[np.ndarray]:
        """Waypoints per layer, each shape (n, 3) machine xyz [mm]."""
        return self.load(plan_id).waypoints

    def _plan(self, job):
        if self._planner is not None:
            return self._planner(job, self.machine)
        from ..planning.plan import make_plan

        return make_plan(job, self.machine)

    def _remember(self, plan_id: str, plan: Plan) -> None:
        with self._lock:
            self._cache[plan_id] = plan
            self._cache.move_to_end(plan_id)
            while len(self._cache) > self._cache_size:
                self._cache.popitem(last=False)
