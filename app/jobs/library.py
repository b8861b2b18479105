"""The plan library: plans made by the service, on disk (``<data>/plans/<id>/``) and in SQLite.

Planning is pure CPU work (call :meth:`PlanLibrary.create` off the event loop); a request is
first checked against the service's work limits (``app.planning.budget``), so an oversized one
is refused before any work. Loaded plans are cached up to ``cache_bytes`` of arrays (least
recently used out first), so a job, its preview and its trajectory share one copy and the
service's memory returns to about its idle size after large plans.
"""
from __future__ import annotations

import shutil
import threading
import weakref
from collections import OrderedDict
from pathlib import Path

import numpy as np

from ..planning.plan import Plan
from ..storage.database import Storage, StorageFull, new_id
from ..storage.planfiles import PlanFileError, load_plan, load_waypoints, save_plan
from ..storage.writes import unwritable
from .errors import NotFound, PlanMismatch, quoted_id


class PlanLibrary:
    def __init__(self, storage: Storage, root: Path, machine, machine_hash: str,
                 cache_bytes: int = 256 * 2**20, planner=None, limits=None,
                 retention_s: float = 0.0, budget_bytes: int = 0, min_free_bytes: int = 0) -> None:
        """``planner(job, machine[, cancel]) -> Plan``; the service runs it in a worker
        *process* so long numeric calls that hold the GIL never delay the cycle thread (SYNC
        loss). ``limits``: :class:`~app.planning.budget.WorkLimits` checked before planning.
        ``retention_s``: plans older than this are deleted by :meth:`prune` (0 = never).
        ``budget_bytes``: the plans' files together stay under it, the oldest that no job may
        still run deleted first (0 = no budget); ``min_free_bytes``: planning is refused
        before it starts while the plans' file system has less free."""
        self.storage = storage
        self.root = Path(root)
        self.machine = machine
        self.machine_hash = machine_hash
        self._cache: OrderedDict[str, Plan] = OrderedDict()
        #: every plan something still holds (a job, a reader): shared, never read twice
        self._in_use: weakref.WeakValueDictionary[str, Plan] = weakref.WeakValueDictionary()
        self._reading: dict[str, threading.Event] = {}  # plan id -> set when its read ends
        #: held while an answer is computed from a plan's arrays (a trajectory, a path, a
        #: preview): one at a time, so readers queue instead of taking every CPU and the GIL
        #: from the event loop (health, job commands, the event stream) and the motion process
        self.heavy = threading.BoundedSemaphore(1)
        self._cache_bytes = cache_bytes
        self._lock = threading.Lock()
        self._planner = planner
        self.limits = limits
        self.retention_s = retention_s
        #: held while a plan is deleted, and by the runner from loading a plan for a new job
        #: to recording the job: a job starts on a plan that exists, a plan in use stays
        self.in_use = threading.RLock()
        self.budget_bytes = budget_bytes
        self.min_free_bytes = min_free_bytes

    def create(self, request: dict, job, cancel: threading.Event | None = None,
               recipe: dict | None = None) -> dict:
        """Plan ``job`` (the request's value objects), store it, return ``{id, summary}``
        (and ``recipe``: the {id, name, version} it was planned from, recorded with it).

        Raises the planning errors (InvalidRequest, InfeasiblePlan …) with nothing stored;
        a request over the work limits is refused before planning. ``cancel`` set (the client
        went away) stops the planning and stores nothing (``CancelledError``)."""
        from concurrent.futures import CancelledError

        if self.limits is not None:
            from ..planning.budget import check_budget, estimate_work

            check_budget(job, estimate_work(job, self.machine), self.limits)
        self.require_space()
        plan = self._plan(job, cancel)
        if cancel is not None and cancel.is_set():
            raise CancelledError("the client went away; the plan is not stored")
        plan_id = new_id("p")
        folder = self.root / plan_id
        try:
            save_plan(plan, folder, fmt="npz", request=request, config_hash=self.machine_hash)
            _private(folder)
            self.storage.add_plan(plan_id, request, self.machine_hash, plan.summary, str(folder),
                                  recipe)
        except OSError as exc:  # save_plan leaves nothing half-written behind
            why = unwritable(exc)
            if why is None:
                raise
            shutil.rmtree(folder, ignore_errors=True)
            raise StorageFull(self.root, why) from None
        except StorageFull:
            shutil.rmtree(folder, ignore_errors=True)
            raise
        self._remember(plan_id, plan)
        self.prune()
        self.keep_budget(plan_id)
        made: dict = {"id": plan_id, "summary": plan.summary}
        if recipe is not None:
            made["recipe"] = recipe
        return made

    def remove_partial(self) -> list[str]:
        """Remove what a plan write cut short left behind (``.p-<id>.tmp-*``: the service was
        killed while writing it); at start, before any plan is written. Returns the names."""
        if not self.root.is_dir():
            return []
        gone = []
        for left in self.root.glob(".p-*.tmp-*"):
            if left.is_dir() and not left.is_symlink():
                shutil.rmtree(left, ignore_errors=True)
                gone.append(left.name)
        return gone

    def require_space(self) -> None:
        """Refuse (:class:`StorageFull`) before any work while the records of what happened
        wait for the disk, or the plans' file system has less than ``min_free_bytes`` free."""
        self.storage.require_writable()
        if self.min_free_bytes:
            free = shutil.disk_usage(self.root if self.root.exists() else self.root.parent).free
            if free < self.min_free_bytes:
                raise StorageFull(self.root, f"{free / 2**20:.0f} MiB free, below [service] "
                                             f"min_free_mb = {self.min_free_bytes // 2**20}")

    def keep_budget(self, keep: str) -> list[str]:
        """The disk budget (``[service] max_plans_mb``): delete the oldest plans no job may
        still run until the plans' files fit (never ``keep``, the plan just made); returns
        their ids."""
        from .errors import Busy

        if not self.budget_bytes:
            return []
        sizes = {p.name: _size(p) for p in self.root.iterdir() if p.is_dir()} \
            if self.root.is_dir() else {}
        total = sum(sizes.values())
        gone = []
        for plan_id in self.storage.plans_before(float("inf")):  # oldest first
            if total <= self.budget_bytes:
                break
            if plan_id == keep or plan_id not in sizes:
                continue
            try:
                self.delete(plan_id)
            except (Busy, NotFound):
                continue
            total -= sizes[plan_id]
            gone.append(plan_id)
        return gone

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
            raise NotFound(f"no plan {quoted_id(plan_id)}", field="plan_id")
        return row

    def load(self, plan_id: str) -> Plan:
        """The plan (cached; read back from its directory after a restart, never re-planned:
        what was previewed and partly run is exactly what continues). A plan is read once
        however many ask at the same time, and one in use anywhere (a job, a reader) is
        shared, also when it is larger than the cache."""
        while True:
            with self._lock:
                plan = self._cache.get(plan_id) or self._in_use.get(plan_id)
                if plan is not None:
                    if plan_id in self._cache:
                        self._cache.move_to_end(plan_id)
                    return plan
                reading = self._reading.get(plan_id)
                if reading is None:
                    reading = self._reading[plan_id] = threading.Event()
                    break
            reading.wait()  # another request reads it: share what it read
        try:
            row = self.record(plan_id)
            try:
                plan = load_plan(row["files_dir"], self.machine)
            except PlanFileError as exc:
                raise PlanMismatch(f"plan {plan_id}: {exc}", field="plan_id") from None
            self._remember(plan_id, plan)
            return plan
        finally:
            with self._lock:
                self._reading.pop(plan_id, None)
            reading.set()

    def waypoints(self, plan_id: str) -> list[np.ndarray]:
        """Waypoints per layer, each shape (n, 3) machine xyz [mm]: of the plan in memory, or
        read alone from its waypoints.csv (never the whole trajectory for them)."""
        with self._lock:
            plan = self._cache.get(plan_id) or self._in_use.get(plan_id)
        if plan is not None:
            return plan.waypoints
        row = self.record(plan_id)
        try:
            return load_waypoints(row["files_dir"])
        except PlanFileError as exc:
            raise PlanMismatch(f"plan {plan_id}: {exc}", field="plan_id") from None

    def _plan(self, job, cancel: threading.Event | None = None):
        if self._planner is not None:
            if cancel is not None:
                return self._planner(job, self.machine, cancel)
            return self._planner(job, self.machine)
        from ..planning.plan import make_plan

        return make_plan(job, self.machine)

    def _remember(self, plan_id: str, plan: Plan) -> None:
        """Cache ``plan``, then drop the least recently used until the arrays fit in
        ``cache_bytes`` (a plan larger than the whole cache is not kept); while anything still
        holds it, it is shared anyway (:meth:`load`)."""
        with self._lock:
            self._in_use[plan_id] = plan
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
            self._in_use.pop(plan_id, None)

    def delete(self, plan_id: str) -> None:
        """Delete a plan: its files, and its record (kept, marked deleted, when finished jobs
        refer to it). A job that may still run it (active, interrupted or faulted) → ``Busy``,
        nothing deleted. Only directories under the library's root are removed (a plan
        registered by ``moldclean run`` keeps the user's folder)."""
        from .errors import Busy
        from .states import ACTIVE, RESUMABLE

        with self.in_use:  # a job of this plan starts before or after, never between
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


def _size(folder: Path) -> int:
    """Bytes of the files directly in ``folder`` (a plan directory has no subfolders)."""
    return sum(f.stat().st_size for f in folder.iterdir() if f.is_file())


def _private(folder: Path) -> None:
    """Plan files 0600, folders 0700, whatever the umask (the data directory is private)."""
    import os

    os.chmod(folder.parent, 0o700)
    os.chmod(folder, 0o700)
    for p in folder.rglob("*"):
        os.chmod(p, 0o700 if p.is_dir() else 0o600)


def _nbytes(plan: Plan) -> int:
    """Bytes of a plan's per-cycle arrays (what dominates its memory)."""
    return sum(getattr(getattr(plan, name, None), "nbytes", 0)
               for name in ("q", "pulses", "phase", "layer"))
