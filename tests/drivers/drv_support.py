"""Helpers shared by the drive-layer tests (imported as ``drv_support``)."""
from __future__ import annotations

import contextlib
import errno
import os

import can
import numpy as np

from drivers.config import AxisDriveConfig, BusConfig
from drivers.sim import SimulatedDrives
from drivers.system import DriveSystem

CYCLE_S = float(os.environ.get("MOLDCLEAN_TEST_CYCLE_S", "0.004"))
NODES = (1, 2, 3, 4)
START = {1: 1000, 2: -2000, 3: 0, 4: 12345}
# The host running the tests is shared: its VM freezes every process for 20-190 ms now and then
# (bench/bench_platform.py, docs/benchmarks.md), host and in-process simulator alike, so the
# protocol tests tolerate 200 ms of it (the deadline-miss rule itself is tested with the
# production default of 2, each monitor by the test that injects its fault).
MAX_MISSES = int(os.environ.get("MOLDCLEAN_TEST_MAX_MISSES", "50"))
SIM_SYNC_LOSS_PERIODS = float(os.environ.get("MOLDCLEAN_TEST_SYNC_LOSS_PERIODS", "55"))
HEARTBEAT_TIMEOUT_MS = int(os.environ.get("MOLDCLEAN_TEST_HEARTBEAT_TIMEOUT_MS", "500"))


def axis(name: str, node: int, **kw) -> AxisDriveConfig:
    base = dict(max_step=400, v_max=100_000.0, a_max=2_000_000.0, following_error_window=2000,
                following_error_timeout_ms=20, quick_stop_decel=5_000_000, homing_method=35)
    base.update(kw)
    return AxisDriveConfig(name, node, **base)


def make_config(interface: str, channel: str, **kw) -> BusConfig:
    axes = kw.pop("axes", None) or tuple(axis(n, i) for n, i in zip("xyzc", NODES))
    kw.setdefault("max_consecutive_misses", MAX_MISSES)
    kw.setdefault("heartbeat_timeout_ms", HEARTBEAT_TIMEOUT_MS)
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
    """The first ``fail`` sends raise ENOBUFS like a full SocketCAN TX queue (qdisc)."""

    def __init__(self, inner: can.BusABC, fail: int):
        self.fail = fail
        super().__init__(inner)

    def send(self, msg, timeout=None):
        if self.fail:
            self.fail -= 1
            raise can.CanOperationError("Failed to transmit: No buffer space available",
                                        errno.ENOBUFS)
        self.inner.send(msg, timeout)


def wait_state(handle, state: str, timeout: float = 5.0):
    """The next event of ``handle`` whose state is ``state`` (fails on a quiet stream)."""
    q = handle.events()
    while True:
        ev = q.get(timeout)
        assert ev is not None, f"no {state!r} event (stream is {handle.state})"
        if ev.state == state:
            return ev
