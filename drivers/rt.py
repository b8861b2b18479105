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
import time

CLOCK_MONOTONIC = 1
TIMER_ABSTIME = 1
PR_SET_TIMERSLACK = 29
EINTR = 4


class _Timespec(ctypes.Structure):
    _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]


_libc = None


def _lib():
    global _libc
    if _libc is None:
        try:
            _libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        except OSError:
            _libc = False
    return _libc


def has_clock_nanosleep() -> bool:
    lib = _lib()
    return bool(lib) and hasattr(lib, "clock_nanosleep")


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


def set_timer_slack_ns(slack_ns: int = 1) -> bool:
    """prctl(PR_SET_TIMERSLACK) for the calling thread; False where unavailable."""
    lib = _lib()
    if not lib or not hasattr(lib, "prctl"):
        return False
    return lib.prctl(PR_SET_TIMERSLACK, ctypes.c_ulong(slack_ns), 0, 0, 0) == 0


def try_sched_fifo(priority: int) -> str:
    """Switch the calling thread to SCHED_FIFO; return the policy actually in effect."""
    if not hasattr(os, "sched_setscheduler"):
        return "unsupported"
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
        return f"fifo:{priority}"
    except (PermissionError, OSError):
        return "other"


class GcGuard:
    """Freeze and disable the garbage collector during motion; restores the previous state."""

    def __init__(self) -> None:
        self._was_enabled = False
        self._active = False

    def __enter__(self) -> GcGuard:
        self._was_enabled = gc.isenabled()
        gc.freeze()
        gc.disable()
        self._active = True
        return self

    def __exit__(self, *exc) -> None:
        if self._active:
            self._active = False
            gc.unfreeze()
            if self._was_enabled:
                gc.enable()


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

    def percentile(self, p: float, bins: list[int] | None = None) -> int:
        bins = list(self.bins) if bins is None else bins
        total = sum(bins)
        if not total:
            return 0
        need = p / 100 * total
        acc = 0
        for i, c in enumerate(bins):
            acc += c
            if acc >= need:
                return self._bin_value(i)
        return self._bin_value(len(bins) - 1)

    def summary(self) -> dict[str, int]:
        bins = list(self.bins)
        return {"p50_us": self.percentile(50, bins), "p99_us": self.percentile(99, bins),
                "p999_us": self.percentile(99.9, bins), "max_us": self.max_us,
                "count": sum(bins)}
