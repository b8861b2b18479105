"""The planner worker: ``make_plan`` in one spawned process, off the service's GIL.

A worker outlives nothing: when the service dies without shutting the pool down (``kill -9``,
a crash), the worker's watcher thread sees its parent pid change and exits, so no orphaned
planner (≈ 100 MB each) is left behind by a restart.
"""
from __future__ import annotations

import multiprocessing
import os
import signal
import threading
import time
from concurrent.futures import ProcessPoolExecutor

PARENT_POLL_S = 0.5  # how often a worker checks that the service is still its parent [s]


def _watch_parent(service_pid: int) -> None:
    """Pool initializer (runs in the worker): exit as soon as ``service_pid`` is no longer the
    parent. Polling ``getppid`` works for any way the parent ends; PR_SET_PDEATHSIG would fire
    when the *thread* that spawned the worker ends, which is not the service ending."""

    def watch() -> None:
        while os.getppid() == service_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(0)  # no cleanup to do: the worker holds no files and no locks of the service

    if os.getppid() != service_pid:
        os._exit(0)
    threading.Thread(target=watch, name="planner-parent-watch", daemon=True).start()


class PlannerPool:
    """Planning in one spawned worker process: numpy/scipy calls that hold the GIL for tens of
    ms would otherwise delay the cycle thread (the drives see SYNC loss).

    Calling it plans ``make_plan(job, machine)`` in the worker. If the worker dies (killed, OOM)
    the pool is broken: the call raises ``BrokenProcessPool`` naming the worker and how it
    ended (→ 503 ``planner_unavailable``; nothing was stored) and a fresh pool replaces the
    broken one, so the next call plans again. The request is not retried here: the request
    itself may be what killed the worker. A plan that takes longer than ``timeout_s`` kills the
    worker the same way (a hung worker would otherwise hold every later request).
    """

    def __init__(self, timeout_s: float = 120.0) -> None:
        #: longest a plan may take [s] (``[service] planner_timeout_s``); a slower (hung) worker
        #: is killed and replaced, and the request gets 503 ``planner_unavailable``
        self.timeout_s = timeout_s
        self._lock = threading.Lock()
        self._pool = self._new_pool()
        self._closed = False

    @staticmethod
    def _new_pool():
        return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_watch_parent, initargs=(os.getpid(),))

    def __call__(self, job, machine):
        from concurrent.futures.process import BrokenProcessPool

        from .planning.plan import make_plan

        with self._lock:
            if self._closed:
                raise BrokenProcessPool("the planner is shut down (service stopping)")
            pool = self._pool
            workers = _workers(pool)
        try:
            future = pool.submit(make_plan, job, machine)
            workers.update(_workers(pool))
            return future.result(timeout=self.timeout_s)
        except TimeoutError:  # hung or far too slow: the worker holds no state of ours
            for p in workers.values():
                p.kill()
            self._replace(pool)
            raise BrokenProcessPool(
                f"planning took longer than {self.timeout_s:g} s (service.planner_timeout_s); "
                "the planner worker was stopped and a new one is started") from None
        except BrokenProcessPool as exc:
            self._replace(pool)  # joins the dead worker: its exit code is known after this
            died = ", ".join(_ended(p) for p in workers.values()) or "not started"
            raise BrokenProcessPool(f"the planner worker process died ({died}); a new one is "
                                    "started, retry the request") from exc

    def _replace(self, broken) -> None:
        """Swap in a fresh pool and shut the broken one down, unless another caller already did
        (or the service stops: then ``close`` shuts it down)."""
        with self._lock:
            if self._closed or self._pool is not broken:
                return
            self._pool = self._new_pool()
        broken.shutdown(wait=True, cancel_futures=True)

    def worker_pids(self) -> list[int]:
        """Pids of the current worker processes (none before the first plan). For tests and
        diagnostics."""
        with self._lock:
            return sorted(_workers(self._pool))

    def close(self) -> None:
        """Shut the worker down and wait for it (lifespan exit)."""
        with self._lock:
            self._closed = True
            pool = self._pool
        pool.shutdown(wait=True, cancel_futures=True)


def _workers(pool: ProcessPoolExecutor) -> dict:
    """pid → ``multiprocessing.Process`` of the pool's workers (a copy). The executor keeps
    them in the private ``_processes``; an executor without it yields none."""
    return dict(getattr(pool, "_processes", None) or {})


def _ended(process) -> str:
    code = process.exitcode
    if code is None:
        return f"pid {process.pid}"
    if code < 0:
        try:
            return f"pid {process.pid}, killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"pid {process.pid}, killed by signal {-code}"
    return f"pid {process.pid}, exit code {code}"
