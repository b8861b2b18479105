"""Helpers shared by the drive-layer tests (imported as ``drv_support``)."""
from __future__ import annotations

import contextlib
import errno
import os
import re

import can
import numpy as np

from drivers.config import AxisDriveConfig, BusConfig
from drivers.sim import SimulatedDrives
from drivers.system import DriveSystem

CYCLE_S = float(os.environ.get("MOLDCLEAN_TEST_CYCLE_S", "0.004"))
NODES = (1, 2, 3, 4)
START = {1: 1000, 2: -2000, 3: 0, 4: 12345}
# The host running the tests is shared (2 vCPUs, other sessions, a busy loop in CI): its VM
# freezes every process for 20-190 ms now and then (bench/bench_platform.py), and a loaded run
# measured the cycle thread held off for 520 ms (130 deadlines at 4 ms). The simulator is a
# thread (or process) of its own and is scheduled late as well, while the host runs on: a healthy
# simulated drive then answers a SYNC several cycles late, and the host (rightly, for a real
# drive) reports a TPDO timeout, or compares the late position with a newer target (a following
# error of up to v x lag). No wall-clock bound holds on such a machine, so the tests that are not
# about a timing monitor run with every such monitor widened to STALL_TOLERANCE_S (deadline
# misses, the drives' SYNC-loss watchdog, heartbeat time-outs, TPDO freshness, the host's
# following-error window). Each monitor is still tested with its production rule by the test
# that injects its fault (the miss rule with 2, TPDO freshness with 3: strict_tpdo_timeout).
STALL_TOLERANCE_S = float(os.environ.get("MOLDCLEAN_TEST_STALL_TOLERANCE_S", "2.0"))
_STALL_CYCLES = max(1, round(STALL_TOLERANCE_S / CYCLE_S))
MAX_MISSES = int(os.environ.get("MOLDCLEAN_TEST_MAX_MISSES", str(_STALL_CYCLES)))
SIM_SYNC_LOSS_PERIODS = float(os.environ.get("MOLDCLEAN_TEST_SYNC_LOSS_PERIODS",
                                             str(_STALL_CYCLES + 5)))
HEARTBEAT_TIMEOUT_MS = int(os.environ.get("MOLDCLEAN_TEST_HEARTBEAT_TIMEOUT_MS",
                                          str(round(STALL_TOLERANCE_S * 1000))))
TPDO_TIMEOUT_CYCLES = int(os.environ.get("MOLDCLEAN_TEST_TPDO_TIMEOUT_CYCLES", str(_STALL_CYCLES)))
FOLLOWING_ERROR_WINDOW = int(os.environ.get("MOLDCLEAN_TEST_FOLLOWING_ERROR_WINDOW", "1000000"))
PRODUCTION_TPDO_TIMEOUT = 3
# The tests that run the production TPDO rule (3 cycles, strict_tpdo_timeout) on a simulator that
# is a Python thread: a healthy simulated drive scheduled > 3 cycles late trips the rule before
# the injected fault does. With the native cycle core the host's SYNCs keep real time while the
# simulator waits for the GIL and a CPU, so at 4 ms a loaded machine (4 busy loops on 2 vCPUs)
# failed 5-6 of 30 runs, 0 of 30 at 12 ms. The rule counts cycles; the cycle length is not what
# these tests are about, so they run at STRICT_CYCLE_S (make_config(..., cycle_s=STRICT_CYCLE_S)).
STRICT_CYCLE_S = max(CYCLE_S, 0.012)


def axis(name: str, node: int, **kw) -> AxisDriveConfig:
    base = dict(max_step=400, v_max=100_000.0, a_max=2_000_000.0,
                following_error_window=FOLLOWING_ERROR_WINDOW,
                following_error_timeout_ms=20, quick_stop_decel=5_000_000, homing_method=35)
    base.update(kw)
    return AxisDriveConfig(name, node, **base)


def make_config(interface: str, channel: str, **kw) -> BusConfig:
    axes = kw.pop("axes", None) or tuple(axis(n, i) for n, i in zip("xyzc", NODES))
    kw.setdefault("max_consecutive_misses", MAX_MISSES)
    kw.setdefault("heartbeat_timeout_ms", HEARTBEAT_TIMEOUT_MS)
    kw.setdefault("tpdo_timeout_cycles", TPDO_TIMEOUT_CYCLES)
    return BusConfig(interface=interface, channel=channel, bitrate=1_000_000,
                     cycle_s=kw.pop("cycle_s", CYCLE_S), axes=axes, **kw)


@contextlib.contextmanager
def running(config: BusConfig, *, enable: bool = True, sim_kw: dict | None = None):
    """Simulated drives + a commissioned (and enabled) DriveSystem on the test's channel."""
    sim_kw = dict(sim_kw or {})
    sim_kw.setdefault("positions", START)
    sim_kw.setdefault("sync_loss_periods", SIM_SYNC_LOSS_PERIODS)
    sim = SimulatedDrives((config.interface, config.channel), [a.node_id for a in config.axes],
                          **sim_kw)
    with sim, DriveSystem(config) as ds:
        ds.commission(timeout_s=5.0)
        if enable:
            ds.enable()
        yield sim, ds


def ramp(start: np.ndarray, velocity_per_cycle, n: int, rest: int = 0) -> np.ndarray:
    """A move that accelerates linearly to ``velocity_per_cycle`` and back (int64 counts)."""
    v = np.asarray(velocity_per_cycle, dtype=float)
    k = np.arange(n, dtype=float)
    acc = max(n // 4, 1)
    prof = np.minimum(np.minimum(k / acc, 1.0), np.maximum((n - 1 - k) / acc, 0.0))
    pos = np.concatenate([[0.0], np.cumsum(prof[1:])])
    out = start[None, :].astype(float) + pos[:, None] * v[None, :]
    out = np.rint(out).astype(np.int64)
    if rest:
        out = np.vstack([out, np.repeat(out[-1:], rest, axis=0)])
    return out


class WrappedBus(can.BusABC):
    """A python-can bus that forwards to ``inner``; subclasses override what they test."""

    def __init__(self, inner: can.BusABC):
        self.inner = inner
        super().__init__(channel=inner.channel_info)

    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout):
        return self.inner._recv_internal(timeout)

    def shutdown(self):
        super().shutdown()
        self.inner.shutdown()


class EnobufsBus(WrappedBus):
    """The first ``fail`` sends raise ENOBUFS like a full SocketCAN TX queue (qdisc).

    ``spaced``: every refused send is followed by one that passes, so each refused frame goes
    out at its first retry, however late the retry runs (the retry budget of half a cycle is a
    wall-clock window: on a loaded machine five refusals in a row can outlast it)."""

    def __init__(self, inner: can.BusABC, fail: int, spaced: bool = False):
        self.fail = fail
        self.spaced = spaced
        self._passed = True
        super().__init__(inner)

    def send(self, msg, timeout=None):
        if self.fail and (self._passed or not self.spaced):
            self.fail -= 1
            self._passed = False
            raise can.CanOperationError("Failed to transmit: No buffer space available",
                                        errno.ENOBUFS)
        self._passed = True
        self.inner.send(msg, timeout)


def wait_state(handle, state: str, timeout: float = 5.0):
    """The next event of ``handle`` whose state is ``state`` (fails on a quiet stream)."""
    q = handle.events()
    while True:
        ev = q.get(timeout)
        assert ev is not None, f"no {state!r} event (stream is {handle.state})"
        if ev.state == state:
            return ev


def strict_tpdo_timeout(ds) -> int:
    """Switch the running host to the production TPDO-timeout rule (3 cycles) right before a
    test silences a drive: the rule is then exercised exactly, while a simulator scheduled late
    before that moment raises no false alarm (see TPDO_TIMEOUT_CYCLES). Run such a test at
    STRICT_CYCLE_S."""
    ds.cycler.tpdo_timeout_cycles = PRODUCTION_TPDO_TIMEOUT
    return PRODUCTION_TPDO_TIMEOUT


def last_answered_sync(fault) -> int:
    """The SYNC a tpdo-timeout fault says the drive answered last (the host credits a TPDO to
    the newest SYNC sent before it arrived, so a late answer counts for a later SYNC)."""
    return int(re.search(r"last answered SYNC (-?\d+)", fault.text).group(1))


def applied_rows(sim, first: int, n: int, timeout: float = 5.0) -> np.ndarray:
    """Targets the simulated drives applied at SYNCs ``first .. first+n-1`` (int64, n x axes),
    once the simulator has processed all of them (it may run behind the host)."""
    assert sim.wait_for(lambda: sim.sync_index >= first + n - 1, timeout), \
        f"simulator at SYNC {sim.sync_index}, waiting for {first + n - 1}"
    rows = {r[0]: r[2:] for r in sim.trace()}
    return np.array([rows[first + k] for k in range(n)], dtype=np.int64)


def feedback_reaches(ds, positions, timeout: float = 5.0) -> bool:
    """Wait (on the host's received TPDOs) until every drive reports ``positions``."""
    want = np.asarray(positions)
    return ds.cycler.wait_for(lambda: (ds.actual_positions() == want).all(), timeout)
