"""Real-time helpers for the cycle thread: absolute sleeps, timer slack, SCHED_FIFO, GC guard,
and a fixed-bin lateness histogram. Linux via ctypes; portable fallbacks elsewhere.

Python 3.11 has no ``time.clock_nanosleep``; :func:`sleep_until_ns` calls libc's
``clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, …)`` (ctypes releases the GIL during the call),
or falls back to ``time.sleep`` of the remaining monotonic time.
"""
from __future__ import annotations

import ctypes
import ctypes.util
import gc
import os
import sys
import threading
import time
from dataclasses import dataclass

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
PR_SET_TIMERSLACK = 29
PR_SET_NAME = 15
EINTR = 4


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_libc: ctypes.CDLL | None = None
_libc_missing = False


def _lib() -> ctypes.CDLL | None:
    """The C library (loaded once), or None where it cannot be loaded."""
    global _libc, _libc_missing
    if _libc is None and not _libc_missing:
        try:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        except OSError:
            _libc_missing = True
    return _libc


def sleep_until_ns(deadline_ns: int) -> None:
    """Sleep until ``time.monotonic_ns() >= deadline_ns`` (absolute, no drift accumulation)."""
    lib = _lib()
    if lib and hasattr(lib, "clock_nanosleep"):
        ts = _Timespec(deadline_ns // 1_000_000_000, deadline_ns % 1_000_000_000)
        while lib.clock_nanosleep(CLOCK_MONOTONIC, TIMER_ABSTIME, ctypes.byref(ts), None) == EINTR:
            pass
        return
    remaining = deadline_ns - time.monotonic_ns()
    if remaining > 0:
        time.sleep(remaining / 1e9)


class AbsSleeper:
    """:func:`sleep_until_ns` for one thread, without per-call allocations: the timespec and
    the libc function are bound once. A deadline already past returns at once *without* a
    syscall (on virtualised hosts arming a timer costs tens of µs of CPU even when it has
    already expired). Not thread-safe: each thread owns its own sleeper."""

    def __init__(self) -> None:
        lib = _lib()
        self._fn = lib.clock_nanosleep if lib and hasattr(lib, "clock_nanosleep") else None
        self._ts = _Timespec(0, 0)
        self._ref = ctypes.byref(self._ts)

    def sleep_until_ns(self, deadline_ns: int) -> None:
        if time.monotonic_ns() >= deadline_ns:
            return
        fn = self._fn
        if fn is None:
            sleep_until_ns(deadline_ns)
            return
        ts = self._ts
        ts.tv_sec, ts.tv_nsec = divmod(deadline_ns, 1_000_000_000)
        ref = self._ref
        while fn(CLOCK_MONOTONIC, TIMER_ABSTIME, ref, None) == EINTR:
            pass


def thread_cpu_ns(thread_ident: int | None) -> int | None:
    """CPU time (user + system) consumed so far by the thread ``thread_ident``, read from
    another thread through its CPU-time clock (no cost inside the measured thread)."""
    if thread_ident is None or not hasattr(time, "pthread_getcpuclockid"):
        return None
    try:
        return time.clock_gettime_ns(time.pthread_getcpuclockid(thread_ident))
    except (OSError, ValueError):
        return None


def set_timer_slack_ns(slack_ns: int = 1) -> bool:
    """prctl(PR_SET_TIMERSLACK) for the calling thread; False where unavailable."""
    lib = _lib()
    if not lib or not hasattr(lib, "prctl"):
        return False
    return lib.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) == 0


def set_thread_name(name: str) -> bool:
    """The calling thread's kernel name (prctl PR_SET_NAME, ≤ 15 bytes): what ``ps -L``,
    ``top -H``, ``/proc/PID/task/TID/comm``, ``perf`` and ``py-spy`` show, so the cycle thread can
    be found (and given ``chrt -f -p``) from outside the process. False where unavailable."""
    lib = _lib()
    if not lib or not hasattr(lib, "prctl"):
        return False
    return lib.prctl(PR_SET_NAME, ctypes.c_char_p(name.encode()[:15]), 0, 0, 0) == 0


def try_sched_fifo(priority: int, tid: int = 0) -> str:
    """Switch thread ``tid`` (0: the calling thread) to SCHED_FIFO; return the policy actually
    in effect."""
    if not hasattr(os, "sched_setscheduler"):
        return "unsupported"
    try:
        os.sched_setscheduler(tid, os.SCHED_FIFO, os.sched_param(priority))
        return f"fifo:{priority}"
    except (PermissionError, OSError):
        return "other"


def thread_fifo(name: str, priority: int) -> str:
    """SCHED_FIFO for the thread called ``name`` in this process (Linux: a thread id is a valid
    ``sched_setscheduler`` target); the policy in effect afterwards, best effort like
    :func:`try_sched_fifo`. For a simulator's thread: real drives have CPUs of their own; under
    a saturated CPU a CFS simulator thread misses its TPDOs and heartbeats while the FIFO cycle
    thread is on time."""
    import threading

    for t in threading.enumerate():
        if t.name == name and t.native_id is not None:
            return try_sched_fifo(priority, t.native_id)
    return "other"


class GcGuard:
    """During motion: freeze and disable the garbage collector and shorten the GIL switch
    interval. Process-wide and reference-counted: the first active guard saves the state and
    applies it, the last one to exit restores it (two systems streaming at once must not
    re-enable the collector under each other); ``__exit__`` is idempotent.

    Why: a full collection over the service's objects pauses *every* thread (53 ms measured
    with 300 k objects), far beyond a 2 ms cycle, so ``gc.freeze()`` moves the objects that
    exist at stream start out of the collector's reach and ``gc.disable()`` stops allocation-
    triggered collections during the stream (the cycle thread itself allocates almost nothing).
    The cycle thread wakes from ``clock_nanosleep`` needing the GIL; if another thread runs pure
    Python it only drops the GIL every switch interval (default 5 ms), so 0.5 ms bounds that
    wait to a quarter of a 2 ms cycle. Both are restored after the stream so the service does
    not carry an unbounded heap or extra GIL hand-offs while idle. The collector is *not* run
    on exit: ``__exit__`` is called by the cycle thread, which must never pause for it."""

    _lock = threading.Lock()
    _depth = 0
    _saved: tuple[bool, float] = (True, 0.005)

    def __init__(self, switch_s: float = 0.0005) -> None:
        self._active = False
        self._switch_s = switch_s

    def __enter__(self) -> GcGuard:
        cls = GcGuard
        with cls._lock:
            if self._active:
                return self
            if cls._depth == 0:
                cls._saved = (gc.isenabled(), sys.getswitchinterval())
                gc.freeze()
                gc.disable()
            sys.setswitchinterval(min(self._switch_s, sys.getswitchinterval()))
            cls._depth += 1
            self._active = True
        return self

    def __exit__(self, *exc) -> None:
        cls = GcGuard
        with cls._lock:
            if not self._active:
                return
            self._active = False
            cls._depth -= 1
            if cls._depth == 0:
                was_enabled, old_switch = cls._saved
                sys.setswitchinterval(old_switch)
                gc.unfreeze()
                if was_enabled:
                    gc.enable()

    @classmethod
    def active_count(cls) -> int:
        return cls._depth


class Histogram:
    """Lateness histogram in µs: 1 µs bins up to 1 ms, 100 µs bins up to 100 ms, then overflow.

    ``add`` is O(1) and allocation-free (the cycle thread writes, readers copy ``bins``)."""

    FINE = 1000
    COARSE = 990

    def __init__(self) -> None:
        self.bins = [0] * (self.FINE + self.COARSE + 1)
        self.count = 0
        self.max_us = 0

    def add(self, us: int) -> None:
        if us < 0:
            us = 0
        if us < self.FINE:
            i = us
        else:
            i = min(self.FINE + (us - self.FINE) // 100, len(self.bins) - 1)
        self.bins[i] += 1
        self.count += 1
        if us > self.max_us:
            self.max_us = us

    @classmethod
    def _bin_value(cls, i: int) -> int:
        return i if i < cls.FINE else cls.FINE + (i - cls.FINE) * 100

    def cumulative(self, bounds_us: tuple[int, ...]) -> tuple[tuple[int, ...], int, int]:
        """(counts of samples ≤ each bound, total count, sum in µs at bin resolution) — the
        shape of a Prometheus histogram. ``bounds_us`` increasing."""
        bins = list(self.bins)
        out, acc, b = [], 0, 0
        for bound in bounds_us:
            while b < len(bins) and self._bin_value(b) <= bound:
                acc += bins[b]
                b += 1
            out.append(acc)
        total = sum(bins)
        return tuple(out), total, sum(self._bin_value(i) * c for i, c in enumerate(bins) if c)

    def percentiles(self, ps: tuple[float, ...], bins: list[int] | None = None) -> list[int]:
        """Values at the given percentiles, one pass over a copy of the bins."""
        bins = list(self.bins) if bins is None else bins
        total = sum(bins)
        out = [0] * len(ps)
        if not total:
            return out
        needs = sorted((p / 100 * total, i) for i, p in enumerate(ps))
        j = 0
        acc = 0
        for b, c in enumerate(bins):
            if not c:
                continue
            acc += c
            while j < len(needs) and acc >= needs[j][0]:
                out[needs[j][1]] = self._bin_value(b)
                j += 1
            if j == len(needs):
                break
        for k in range(j, len(needs)):
            out[needs[k][1]] = self._bin_value(len(bins) - 1)
        return out

    def percentile(self, p: float) -> int:
        return self.percentiles((p,))[0]

    def summary(self) -> dict[str, int]:
        bins = list(self.bins)
        p50, p99, p999 = self.percentiles((50, 99, 99.9), bins)
        return {"p50_us": p50, "p99_us": p99, "p999_us": p999, "max_us": self.max_us,
                "count": sum(bins)}


@dataclass(frozen=True, slots=True)
class CycleTiming:
    """The cycle thread's cumulative counters at one instant (for benchmarks: subtract two with
    :meth:`since` to get a window). bins : :class:`Histogram` bins of wake lateness, every cycle
    with deadlines; cycles : cycles run with deadlines; misses : deadlines skipped; cpu_ns : the
    thread's CPU clock (user + system, sleep/wake included); work_ns / work_cycles : CPU of the
    per-cycle work only (wake-up to end of the cycle), counted while ``measure_work`` is on;
    sched : policy in effect ("other", "fifo:80"); cycle_ns : the cycle; tid : kernel thread id;
    core : which cycle runs a steady stream ("native", "python"); native_cycles : cycles the
    native core ran (:mod:`drivers.native`); native_work_ns / native_work_cycles : the part of
    work_ns / work_cycles spent in the core (the steady cycles alone, while ``measure_work``)."""

    bins: tuple[int, ...]
    cycles: int
    misses: int
    cpu_ns: int
    work_ns: int
    work_cycles: int
    sched: str
    cycle_ns: int
    tid: int | None
    core: str = "python"
    native_cycles: int = 0
    native_work_ns: int = 0
    native_work_cycles: int = 0

    def since(self, earlier: CycleTiming) -> CycleTiming:
        return CycleTiming(tuple(a - b for a, b in zip(self.bins, earlier.bins)),
                           self.cycles - earlier.cycles, self.misses - earlier.misses,
                           self.cpu_ns - earlier.cpu_ns, self.work_ns - earlier.work_ns,
                           self.work_cycles - earlier.work_cycles, self.sched, self.cycle_ns,
                           self.tid, self.core, self.native_cycles - earlier.native_cycles,
                           self.native_work_ns - earlier.native_work_ns,
                           self.native_work_cycles - earlier.native_work_cycles)

    def lateness_us(self, ps: tuple[float, ...] = (50, 99, 99.9, 100)) -> list[int]:
        """Lateness [µs] at the percentiles ``ps`` (bin resolution: 1 µs below 1 ms)."""
        return Histogram().percentiles(ps, list(self.bins))
