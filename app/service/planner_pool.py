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
from concurrent.futures import CancelledError, Future, ProcessPoolExecutor

PARENT_POLL_S = 0.5  # how often a worker checks that the service is still its parent [s]
WAIT_POLL_S = 0.1    # how often a waiting request checks its cancel event [s]
#: longest a new worker may take to start and import the planner before it takes a request [s]
#: (spawn + numpy/scipy: ≈ 1 s on a quiet machine, several on a loaded one); not counted into
#: ``planner_timeout_s``, which bounds the request's own work
WARMUP_TIMEOUT_S = 120.0
#: address space the worker may map beyond its size after start-up plus ``memory_bytes``
#: (allocator arenas, thread stacks are mapped but mostly not resident)
ADDRESS_SLACK_BYTES = 512 * 2**20


def _plan_in_worker(job, machine):
    """``make_plan`` in the worker; running out of the address-space backstop is a refusal
    naming the limit, not a dead worker."""
    from ..planning.errors import InfeasiblePlan
    from ..planning.plan import make_plan

    try:
        return make_plan(job, machine)
    except MemoryError:
        raise InfeasiblePlan("planning needs more memory than service.planner_memory_mb "
                             "allows; use fewer layers or a higher feed_mm_s",
                             field="cleaning") from None


def _warm() -> int:
    """The first task of every worker: import the planner, so a request's time-out counts its
    own work and never the worker's start-up. Returns the worker's pid."""
    from ..planning import plan  # noqa: F401 - numpy, scipy and the core

    return os.getpid()


def _init_worker(service_pid: int, memory_bytes: int | None) -> None:
    """Pool initializer: the memory backstop (RLIMIT_AS) and the parent watch. The planner's
    libraries are imported first, so what they map (BLAS buffers per core, …) counts as the
    start-up size and the cap is that plus ``memory_bytes``, on any number of cores."""
    if memory_bytes:
        import resource

        from ..planning import plan  # noqa: F401 - numpy, scipy and the core, mapped now

        limit = _vm_size() + memory_bytes + ADDRESS_SLACK_BYTES
        try:
            resource.setrlimit(resource.RLIMIT_AS, (limit, limit))
        except (ValueError, OSError):  # a lower hard limit is already set: keep it
            pass
    _watch_parent(service_pid)


def _vm_size() -> int:
    """This process's mapped address space [bytes] (VmSize)."""
    with open("/proc/self/status") as fh:
        for line in fh:
            if line.startswith("VmSize:"):
                return int(line.split()[1]) * 1024
    return 0


def _watch_parent(service_pid: int) -> None:
    """Runs in the worker: exit as soon as ``service_pid`` is no longer the
    parent. Polling ``getppid`` works for any way the parent ends; PR_SET_PDEATHSIG would fire
    when the *thread* that spawned the worker ends, which is not the service ending."""

    def watch() -> None:
        while os.getppid() == service_pid:
            time.sleep(PARENT_POLL_S)
        os._exit(0)  # no cleanup to do: the worker holds no files and no locks of the service

    if os.getppid() != service_pid:
        os._exit(0)
    threading.Thread(target=watch, name="planner-parent-watch", daemon=True).start()


class _WarmupFailed(Exception):
    """A new worker did not finish its warm-up (internal to :class:`PlannerPool`)."""


class PlannerPool:
    """Planning in one spawned worker process: numpy/scipy calls that hold the GIL for tens of
    ms would otherwise delay the cycle thread (the drives see SYNC loss).

    Calling it plans ``make_plan(job, machine)`` in the worker. If the worker dies (killed, OOM)
    the pool is broken: the call raises ``BrokenProcessPool`` naming the worker and how it
    ended (→ 503 ``planner_unavailable``; nothing was stored) and a fresh pool replaces the
    broken one, so the next call plans again. The request is not retried here: the request
    itself may be what killed the worker. A plan that takes longer than ``timeout_s`` kills the
    worker the same way (a hung worker would otherwise hold every later request).

    Requests queue *here*, one at a time, so the timeout counts from the start of the work,
    not from the queue. A new worker (the first, or one that replaced a dead or hung one) first
    runs a warm-up task — spawn and the planner's imports, at most ``WARMUP_TIMEOUT_S`` — and a
    request waits for it outside its own time-out. ``cancel`` (a ``threading.Event``, set when
    the HTTP client has gone) ends the wait in the queue or for the warm-up (which goes on for
    the next request), or kills the worker mid-plan; the call then raises
    ``concurrent.futures.CancelledError`` and nothing is stored.
    """

    def __init__(self, timeout_s: float = 120.0, memory_bytes: int | None = None) -> None:
        #: longest a plan may take [s] (``[service] planner_timeout_s``); a slower (hung) worker
        #: is killed and replaced, and the request gets 503 ``planner_unavailable``
        self.timeout_s = timeout_s
        #: ``[service] planner_memory_mb`` in bytes: the worker's RLIMIT_AS is this plus slack
        self.memory_bytes = memory_bytes
        self._lock = threading.Lock()
        self._turn = threading.Lock()  # one plan in the worker at a time; the rest queue here
        self._pool = self._new_pool()
        self._warmup: Future | None = None  # the current pool's warm-up, once a request asked
        self._closed = False

    def _new_pool(self):
        return ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn"),
                                   initializer=_init_worker,
                                   initargs=(os.getpid(), self.memory_bytes))

    def __call__(self, job, machine, cancel: threading.Event | None = None):
        while not self._turn.acquire(timeout=WAIT_POLL_S):
            if cancel is not None and cancel.is_set():
                raise CancelledError("the client went away while the request was queued")
        try:
            return self._plan(job, machine, cancel)
        finally:
            self._turn.release()

    def _plan(self, job, machine, cancel):
        from concurrent.futures.process import BrokenProcessPool

        with self._lock:
            if self._closed:
                raise BrokenProcessPool("the planner is shut down (service stopping)")
            pool = self._pool
            if self._warmup is None:
                self._warmup = pool.submit(_warm)
            warmup = self._warmup
        workers = _workers(pool)
        try:
            self._wait_warm(pool, warmup, workers, cancel)
            with self._lock:
                if self._closed:
                    raise BrokenProcessPool("the planner is shut down (service stopping)")
                future = pool.submit(_plan_in_worker, job, machine)
            workers.update(_workers(pool))
            deadline = time.monotonic() + self.timeout_s
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError
                try:
                    return future.result(timeout=min(left, WAIT_POLL_S))
                except TimeoutError:
                    if cancel is not None and cancel.is_set():
                        self._stop(pool, workers)
                        raise CancelledError("the client went away; planning was stopped") from None
        except _WarmupFailed as exc:
            raise BrokenProcessPool(f"the planner worker did not start ({exc}); a new one is "
                                    "started, retry the request") from None
        except TimeoutError:  # hung or far too slow: the worker holds no state of ours
            self._stop(pool, workers)
            raise BrokenProcessPool(
                f"planning took longer than {self.timeout_s:g} s (service.planner_timeout_s); "
                "the planner worker was stopped and a new one is started") from None
        except BrokenProcessPool as exc:
            if self._closed:
                raise
            self._replace(pool)  # joins the dead worker: its exit code is known after this
            died = ", ".join(_ended(p) for p in workers.values()) or "not started"
            raise BrokenProcessPool(f"the planner worker process died ({died}); a new one is "
                                    "started, retry the request") from exc

    def _wait_warm(self, pool, warmup: Future, workers: dict, cancel) -> None:
        """Wait until ``pool``'s worker has started and imported the planner (not counted into
        the request's time-out). A client that goes away leaves the warm-up running for the
        next request; a worker that does not get there in ``WARMUP_TIMEOUT_S``, or whose
        imports fail, is stopped (``_WarmupFailed``); a dead one raises ``BrokenProcessPool``."""
        from concurrent.futures.process import BrokenProcessPool

        deadline = time.monotonic() + WARMUP_TIMEOUT_S
        while True:
            try:
                warmup.result(timeout=WAIT_POLL_S)
                workers.update(_workers(pool))
                return
            except TimeoutError:
                workers.update(_workers(pool))
                if cancel is not None and cancel.is_set():
                    raise CancelledError("the client went away while the planner started") \
                        from None
                if time.monotonic() > deadline:
                    self._stop(pool, workers)
                    raise _WarmupFailed(f"no warm-up within {WARMUP_TIMEOUT_S:g} s") from None
            except (BrokenProcessPool, CancelledError):
                raise
            except Exception as exc:  # the imports failed: this worker is of no use
                self._stop(pool, workers)
                raise _WarmupFailed(f"its warm-up raised {exc!r}") from exc

    def _stop(self, pool, workers: dict) -> None:
        """Kill the pool's worker (it holds no state of ours) and start a fresh pool."""
        for p in workers.values():
            p.kill()
        self._replace(pool)

    def _replace(self, broken) -> None:
        """Swap in a fresh pool and shut the broken one down, unless another caller already did
        (or the service stops: then ``close`` shuts it down)."""
        with self._lock:
            if self._closed or self._pool is not broken:
                return
            self._pool = self._new_pool()
            self._warmup = None
        broken.shutdown(wait=True, cancel_futures=True)

    def worker_pids(self) -> list[int]:
        """Pids of the current worker processes (none before the first plan). For tests and
        diagnostics."""
        with self._lock:
            return sorted(_workers(self._pool))

    def close(self) -> None:
        """Shut the worker down and wait for it (lifespan exit); a worker still warming up is
        killed first (it holds nothing of ours, and a hung import would hold the exit)."""
        with self._lock:
            self._closed = True
            pool, warmup = self._pool, self._warmup
        if warmup is not None and not warmup.done():
            for p in _workers(pool).values():
                p.kill()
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
