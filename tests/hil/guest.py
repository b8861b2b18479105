"""What the HIL guest delivers, measured once per test session, and the limits derived from it.

Inside User-Mode Linux one vCPU is shared by pytest, the host process, the simulated drives and
whatever those import, and the UML process itself shares the host's two cores with the rest of
the machine. The scenarios therefore do not assume a speed: at the start of a session this
module measures

* ``slowness``: how many times slower than usual a system call is (a clock read, ≈ 25 µs in
  UML on an ordinary day), the guest's CPU speed;
* the **scheduling stall**: how late a sleeping thread wakes from an absolute-deadline sleep
  while a CPU-bound process competes with it, once at normal priority (``cfs_*``: what a
  walking or waiting caller thread sees) and once under SCHED_FIFO (``rt_*``: what the
  simulated drives and the host's cycle thread see, which run SCHED_FIFO in the HIL suite;
  this part is the host machine preempting the guest, which no priority inside it can
  prevent),

and derives the cycle, the tolerances of the monitors a scenario is not about, and the waiting
time-outs (``bus.sdo_timeout_ms``, ``bus.state_step_timeout_ms``, ``bus.boot_timeout_ms``).
The measurement is handed to every process the tests start through ``MOLDCLEAN_HIL_GUEST``
(JSON), so a host snippet or a simulator process runs exactly what the test expects; set it to
skip the measurement. ``MOLDCLEAN_HIL_CYCLE_S`` and the other ``MOLDCLEAN_HIL_*`` knobs of
:mod:`tests.hil.drives_hil` still override single values.
"""
from __future__ import annotations

import dataclasses
import json
import math
import os
import subprocess
import sys
import time

ENV = "MOLDCLEAN_HIL_GUEST"
USUAL_CLOCK_READ_S = 25e-6  # a clock read in UML on an ordinary day here
SIM_PRIORITY = 90   # SCHED_FIFO of the simulated drives' thread: above the host (real drives
                    # have CPUs of their own and never wait for the host)
HOST_PRIORITY = 80  # SCHED_FIFO of the host's cycle thread (BusConfig.sched_priority default)
MAX_CYCLE_S = 0.1   # BusConfig's longest cycle
MAX_WAIT_S = 600.0  # BusConfig's longest waiting time-out


@dataclasses.dataclass(frozen=True)
class GuestTiming:
    """One session's measurement [ms, except ``slowness``]."""

    slowness: float
    cfs_p99_ms: float
    cfs_max_ms: float
    rt_p99_ms: float
    rt_max_ms: float
    #: SCHED_FIFO was granted (root, or CAP_SYS_NICE on a native vcan host): the simulated
    #: drives and the host's cycle thread then run with it, and the scenarios check that
    fifo: bool = False

    # ---- derived ------------------------------------------------------------------------
    @property
    def cycle_s(self) -> float:
        """The scenarios' cycle: 10 ms while a real-time thread is rarely (1 %) more than half
        a cycle late and system calls cost at most 3 times the usual, 20 ms up to 10 ms late,
        else 40 ms."""
        if self.rt_p99_ms <= 5.0 and self.slowness <= 3.0:
            return 0.01
        if self.rt_p99_ms <= 10.0:
            return 0.02
        return 0.04

    @property
    def strict_cycle_s(self) -> float:
        """The cycle of the scenarios whose rule counts cycles (TPDO silence, SYNC loss in
        3 cycles): at least 20 ms and at least twice the worst real-time stall measured, so
        that a stall the guest is known to deliver cannot pass for a missed cycle."""
        return min(MAX_CYCLE_S,
                   max(0.02, self.cycle_s, math.ceil(2 * self.rt_max_ms / 10.0) / 100.0))

    @property
    def heartbeat_timeout_ms(self) -> int:
        """The host's heartbeat rule in the scenarios that are not about it: 500 ms, or 20 of
        the worst real-time stall, in 100 ms steps."""
        return int(min(60_000, max(500, math.ceil(20 * self.rt_max_ms / 100.0) * 100)))

    @property
    def step_timeout_s(self) -> float:
        """One CiA 402 state-machine step: the walk runs in a normal-priority caller thread,
        so 5 s or 100 of the worst normal-priority stall (production default 0.5 s)."""
        return min(MAX_WAIT_S, max(5.0, 100 * self.cfs_max_ms / 1000))

    @property
    def sdo_timeout_s(self) -> float:
        """One SDO transfer: 2 s or 50 of the worst normal-priority stall (default 0.5 s)."""
        return min(MAX_WAIT_S, max(2.0, 50 * self.cfs_max_ms / 1000))

    @property
    def boot_timeout_s(self) -> float:
        """Each commissioning wait: 20 s or 200 of the worst stall (default 5 s)."""
        return min(MAX_WAIT_S, max(20.0, 200 * self.cfs_max_ms / 1000))

    def describe(self) -> str:
        rt = "SCHED_FIFO" if self.fifo else "SCHED_FIFO refused, normal priority"
        return (f"guest: syscalls {self.slowness:.1f}x usual; wake-up stall with a CPU hog "
                f"p99/max {self.cfs_p99_ms:.1f}/{self.cfs_max_ms:.1f} ms normal, "
                f"{self.rt_p99_ms:.1f}/{self.rt_max_ms:.1f} ms {rt} -> cycle "
                f"{self.cycle_s * 1e3:g} ms (strict rules {self.strict_cycle_s * 1e3:g} ms), "
                f"heartbeat rule {self.heartbeat_timeout_ms} ms, state step "
                f"{self.step_timeout_s:g} s, SDO {self.sdo_timeout_s:g} s, boot "
                f"{self.boot_timeout_s:g} s")


def _slowness() -> float:
    """Median of 7 batches of 200 clock reads, against the usual cost (≥ 1)."""
    per_call = []
    for _ in range(7):
        t0 = time.perf_counter()
        for _ in range(200):
            time.monotonic()
        per_call.append((time.perf_counter() - t0) / 200)
    return max(1.0, sorted(per_call)[3] / USUAL_CLOCK_READ_S)


def _wakeups(n: int, period_s: float) -> list[float]:
    """Lateness [s] of ``n`` sleeps to absolute deadlines ``period_s`` apart, sorted."""
    late = []
    t = time.monotonic()
    for _ in range(n):
        t += period_s
        d = t - time.monotonic()
        if d > 0:
            time.sleep(d)
        now = time.monotonic()
        late.append(max(0.0, now - t))
        t = max(t, now)  # a stall is counted once, not again by every deadline it passed
    return sorted(late)


def _stall(fifo: bool, n: int = 600, period_s: float = 0.002) -> tuple[float, float, bool]:
    """p99 and max wake-up lateness [ms] with a CPU-bound process competing, and whether
    SCHED_FIFO was granted when asked for."""
    if fifo:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(SIM_PRIORITY))
        except (AttributeError, OSError):
            fifo = False
    try:
        late = _wakeups(n, period_s)
    finally:
        if fifo:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    return late[int(0.99 * (len(late) - 1))] * 1e3, late[-1] * 1e3, fifo


def measure() -> GuestTiming:
    """Measure this guest (≈ 3 s): clock-read cost, then wake-up stalls beside a CPU hog."""
    slowness = _slowness()
    hog = subprocess.Popen([sys.executable, "-c", "while True: pass"],
                           stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL)
    try:
        time.sleep(0.05)
        cfs = _stall(fifo=False)[:2]
        *rt, fifo = _stall(fifo=True)
    finally:
        hog.kill()
        hog.wait()
    return GuestTiming(round(slowness, 2), *(round(v, 2) for v in (*cfs, *rt)), fifo=fifo)


DEFAULT = GuestTiming(1.0, 0.0, 0.0, 0.0, 0.0, fifo=False)


def session_timing() -> GuestTiming:
    """The session's measurement: from ``MOLDCLEAN_HIL_GUEST`` when a parent process already
    measured; measured now inside the harness (``MOLDCLEAN_HIL`` set by scripts/hil); outside
    it (no vcan: the HIL tests fail with how to run them) the defaults, unmeasured."""
    known = os.environ.get(ENV)
    if known:
        return GuestTiming(**json.loads(known))
    if not os.environ.get("MOLDCLEAN_HIL"):
        return DEFAULT
    timing = measure()
    os.environ[ENV] = json.dumps(dataclasses.asdict(timing))
    return timing


TIMING = session_timing()
