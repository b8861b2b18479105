"""The cycle thread's fast paths keep the exact behaviour: reused RPDO frames, dict dispatch,
statusword memo, pure-Python path scaling, GC/GIL guard restored after every kind of stream end."""
from __future__ import annotations

import errno
import gc
import math
import socket
import struct
import sys
import time

import can
import numpy as np
import pytest
from drv_support import SIM_SYNC_LOSS_PERIODS, WrappedBus, make_config, ramp, running

from drivers.cycle import rt
from drivers.cycle.scaling import MIN_BUDGET, PathScaler
from drivers.lifecycle import open_bus
from drivers.protocol.cia402 import decode_statusword, state_of
from drivers.system import DriveSystem


class NumpyScaler:
    """PathScaler without a jerk limit, written with numpy per cycle: the reference."""

    def __init__(self, targets, a_max, cycle_s):
        self.targets = np.ascontiguousarray(targets, dtype=np.int64)
        self.n = int(self.targets.shape[0])
        self._tf = self.targets.astype(np.float64)
        self._a = np.asarray(a_max, dtype=np.float64) * cycle_s * cycle_s
        self.u, self.r, self.goal = 0.0, 1.0, 1.0

    def set_goal(self, goal):
        self.goal = 1.0 if goal >= 1.0 else 0.0

    def _rate_step(self, k):
        tf = self._tf
        k1, k0, k2 = min(k + 1, self.n - 1), max(k - 1, 0), min(k + 2, self.n - 1)
        d = tf[k1] - tf[k]
        dd = tf[k1] - 2.0 * tf[k] + tf[k0]
        dd1 = tf[k2] - 2.0 * tf[k1] + tf[k]  # the next sample's: the curve uses both
        direction = 1.0 if self.goal > self.r else -1.0
        sd = direction * np.sign(d)
        aligned = np.maximum(0.0, np.maximum(sd * dd, sd * dd1))
        floor = MIN_BUDGET * self._a if direction < 0 else 0.0  # only a stop must progress
        budget = np.maximum(self._a - self.r * self.r * aligned, floor)
        ad = np.abs(d)
        moving = ad > 1e-12
        if not moving.any():
            return 1.0
        return float(min(1.0, np.min(budget[moving] / ad[moving])))

    def next(self):
        n, u = self.n, self.u
        k = int(u)
        if k >= n - 1:
            self.u = float(n - 1)
            out = self.targets[n - 1].tolist()
        else:
            f = u - k
            if f == 0.0:
                out = self.targets[k].tolist()
            else:
                # Catmull–Rom: central-difference tangents, one-sided at the ends
                tf = self._tf
                p1, p2 = tf[k], tf[k + 1]
                m0 = (p2 - tf[k - 1]) * 0.5 if k > 0 else p2 - p1
                m1 = (tf[k + 2] - p1) * 0.5 if k + 2 < n else p2 - p1
                f2, f3 = f * f, f * f * f
                row = ((2 * f3 - 3 * f2 + 1) * p1 + (f3 - 2 * f2 + f) * m0
                       + (-2 * f3 + 3 * f2) * p2 + (f3 - f2) * m1)
                out = [int(math.floor(x + 0.5)) for x in row.tolist()]
        if self.r != self.goal:
            step = self._rate_step(min(k, n - 1))
            self.r = min(self.goal, self.r + step) if self.goal > self.r else max(self.goal, self.r - step)
        self.u = min(u + self.r, float(n - 1))
        return out


@pytest.mark.parametrize("seed", range(12))
def test_scaler_is_bit_identical_to_the_numpy_reference(seed):
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 200))
    path = np.cumsum(rng.integers(-60, 61, size=(n, 4)), axis=0) + rng.integers(-10**6, 10**6, 4)
    path[rng.integers(0, n, 5) % n] = path[0]  # some standstill rows / jumps back
    a = rng.uniform(1e4, 5e6, 4)
    new, ref = PathScaler(path, a, 0.002), NumpyScaler(path, a, 0.002)
    toggles = set(rng.integers(0, 2 * n, 6).tolist())
    for i in range(3 * n + 50):
        if i in toggles:
            g = 0.0 if new.goal == 1.0 else 1.0
            new.set_goal(g)
            ref.set_goal(g)
        assert new.next() == ref.next(), i
        assert (new.r, new.u) == (ref.r, ref.u)
    assert all(type(x) is int for x in new.next())


def test_statusword_memo_matches_the_table():
    for sw in range(1 << 16):
        assert state_of(sw) is decode_statusword(sw)


class RecordingBus(WrappedBus):
    """Wraps a bus; records (id, bytes, object id) of every frame *at send time*."""

    def __init__(self, inner):
        self.sent: list[tuple[int, bytes, int]] = []
        super().__init__(inner)

    def send(self, msg, timeout=None):
        self.sent.append((msg.arbitration_id, bytes(msg.data), id(msg)))
        self.inner.send(msg, timeout)


# these tests are about frames and restored state, not the miss rule: a loaded host must not stop them
PATIENT = 1000


def test_reused_rpdo_frames_carry_every_cycles_target(can_channel):
    cfg = make_config(*can_channel, max_consecutive_misses=PATIENT)
    from drivers.sim import SimulatedDrives
    bus = RecordingBus(open_bus(cfg.interface, cfg.channel))
    try:
        with SimulatedDrives(can_channel, (1, 2, 3, 4), sync_loss_periods=SIM_SYNC_LOSS_PERIODS) as sim, \
                DriveSystem(cfg, bus=bus) as ds:
            ds.commission()
            ds.enable()
            tg = ramp(ds.actual_positions(), [7, -5, 3, 11], 120)
            h = ds.start_stream(tg)
            assert h.wait(10).reason == "completed"
            rows = {r[0]: r[2:] for r in sim.trace()}
            assert (np.array([rows[h.first_sync + k] for k in range(len(tg))]) == tg).all()
        for i, node in enumerate((1, 2, 3, 4)):
            frames = [(d, o) for cid, d, o in bus.sent if cid == 0x200 + node]
            assert len({o for _, o in frames}) == 1  # one Message object, rewritten in place
            sent = [struct.unpack("<Hi", d)[1] for d, _ in frames]
            col = tg[:, i].tolist()
            starts = [j for j in range(len(sent) - len(col) + 1) if sent[j:j + len(col)] == col]
            assert starts, f"node {node}: the streamed targets are not in the RPDO frames"
            assert all(struct.unpack("<Hi", d)[0] == 0x000F for d, _ in frames[starts[0]:][:len(col)])
    finally:
        bus.shutdown()


class RecvOverrideBus(can.BusABC):
    """A bus that implements recv() itself (no _recv_internal): the cycler must use recv()."""

    def __init__(self, inner):
        self.inner = inner
        self.recv_calls = 0
        super().__init__(channel=inner.channel_info)

    def send(self, msg, timeout=None):
        self.inner.send(msg, timeout)

    def recv(self, timeout=None):
        self.recv_calls += 1
        return self.inner.recv(timeout)

    def shutdown(self):
        super().shutdown()
        self.inner.shutdown()


def test_bus_with_its_own_recv_is_honoured(can_channel):
    cfg = make_config(*can_channel, max_consecutive_misses=PATIENT)
    from drivers.sim import SimulatedDrives
    bus = RecvOverrideBus(open_bus(cfg.interface, cfg.channel))
    try:
        with SimulatedDrives(can_channel, (1, 2, 3, 4), sync_loss_periods=SIM_SYNC_LOSS_PERIODS), \
                DriveSystem(cfg, bus=bus) as ds:
            ds.commission()
            ds.enable()
            h = ds.start_stream(ramp(ds.actual_positions(), [5, 5, 5, 5], 40))
            assert h.wait(10).reason == "completed"
        assert bus.recv_calls > 0
    finally:
        bus.shutdown()


def _gc_state():
    return gc.isenabled(), sys.getswitchinterval(), gc.get_freeze_count()


@pytest.mark.parametrize("ending", ["completed", "aborted", "faulted", "closed"])
def test_gc_and_switch_interval_restored_after_the_stream(can_channel, ending):
    config = make_config(*can_channel, max_consecutive_misses=PATIENT)
    before = _gc_state()
    assert before[0], "the test process must start with the collector enabled"
    with running(config) as (sim, ds):
        cy = ds.cycler
        h = ds.start_stream(ramp(ds.actual_positions(), [20, 20, 20, 20], 400))
        assert not gc.isenabled() and sys.getswitchinterval() == pytest.approx(0.0005)
        assert rt.GcGuard.active_count() == 1
        assert cy.wait_for(lambda: h.snapshot().cycle_sent >= 10, 5)
        if ending == "completed":
            assert h.wait(10).reason == "completed"
        elif ending == "aborted":
            h.abort()
            assert h.wait(10).reason == "aborted"
        elif ending == "faulted":
            sim.raise_emcy(2, 0x2310)
            assert h.wait(10).reason == "faulted"
        else:
            ds.close()
            assert h.done
        assert _gc_state() == before
        assert rt.GcGuard.active_count() == 0
    assert _gc_state() == before


def test_gc_guards_overlapping_restore_only_after_the_last():
    before = _gc_state()
    a, b = rt.GcGuard(), rt.GcGuard()
    a.__enter__()
    b.__enter__()
    a.__exit__(None, None, None)
    assert not gc.isenabled() and sys.getswitchinterval() == pytest.approx(0.0005)
    a.__exit__(None, None, None)  # idempotent: does not release b's hold
    assert not gc.isenabled()
    b.__exit__(None, None, None)
    assert _gc_state() == before


def test_abs_sleeper_waits_for_the_deadline_and_skips_a_past_one():
    s = rt.AbsSleeper()
    for _ in range(5):
        deadline = time.monotonic_ns() + 1_000_000
        s.sleep_until_ns(deadline)
        assert time.monotonic_ns() >= deadline
    t0 = time.monotonic_ns()
    s.sleep_until_ns(t0 - 10_000_000)
    assert time.monotonic_ns() - t0 < 5_000_000


def test_cycle_thread_cpu_is_measurable_from_outside(config):
    with running(config) as (_sim, ds):
        cy = ds.cycler
        c0 = cy.thread_cpu_ns()
        cy.measure_work = True
        n0 = cy.work_cycles
        assert c0 is not None
        # CPU clocks tick coarsely on some kernels (UML: per scheduler tick): wait for a change
        assert cy.wait_for(lambda: cy.thread_cpu_ns() > c0 and cy.work_ns_total > 0, 5)
        assert cy.work_cycles > n0
    assert cy.thread_cpu_ns() is None  # thread gone


class FakeSock:
    """Stands in for the raw CAN socket: records frames, raises what it is told to."""

    def __init__(self, fail=(), frames=()):
        self.sent: list[tuple[bytes, int]] = []
        self.fail = list(fail)
        self.frames = list(frames)
        self.closed = False

    def send(self, frame, flags=0):
        if self.fail:
            raise self.fail.pop(0)
        self.sent.append((bytes(frame), flags))
        return len(frame)

    def recvmsg(self, bufsize, ancbufsize=0, flags=0):
        assert flags & socket.MSG_DONTWAIT
        if not self.frames:
            raise BlockingIOError(errno.EAGAIN, "Resource temporarily unavailable")
        return self.frames.pop(0)

    def close(self):
        self.closed = True


def fake_socketcan_io(sock: FakeSock):
    from drivers.transport.socketcan_io import SocketcanIO
    from drivers.transport.wire import build_frame

    io = SocketcanIO.__new__(SocketcanIO)  # no AF_CAN on this kernel: inject the socket
    io.sock, io._send, io._recvmsg, io.build, io._channel = sock, sock.send, sock.recvmsg, build_frame, "can0"
    return io


def test_socketcan_io_frames_and_errors_map_like_python_can():
    import errno as e

    io = fake_socketcan_io(FakeSock([OSError(e.ENOBUFS, "No buffer space available"),
                                     BlockingIOError(e.EAGAIN, "x"), OSError(e.ENETDOWN, "Network is down")]))
    msg = can.Message(arbitration_id=0x203, data=bytearray(6), is_extended_id=False)
    frame = bytearray(io.build(msg))
    struct.pack_into("<Hi", frame, 8, 0x000F, -123456)  # what the cycle thread patches
    assert bytes(frame) == struct.pack("=IB3x8s", 0x203, 6, struct.pack("<Hi", 0x000F, -123456))
    with pytest.raises(can.CanOperationError) as enobufs:
        io.send(frame)
    assert enobufs.value.error_code == e.ENOBUFS  # retried within the cycle, counted
    with pytest.raises(can.CanOperationError) as full:
        io.send(frame)
    assert full.value.error_code is None and "Transmit buffer full" in str(full.value)
    with pytest.raises(can.CanOperationError) as down:
        io.send(frame)
    assert down.value.error_code == e.ENETDOWN
    io.send(frame)
    assert io.sock.sent == [(bytes(frame), socket.MSG_DONTWAIT)]  # never waits, socket untouched
    io.close()
    assert io.sock.closed


def test_socketcan_io_receives_what_python_can_recv_returns():
    from drivers.transport.socketcan_io import SO_TIMESTAMPNS

    stamp = [(socket.SOL_SOCKET, SO_TIMESTAMPNS, struct.pack("@ll", 1_700_000_000, 250_000_000))]
    tpdo = struct.pack("=IB3x8s", 0x181, 6, b"\x37\x12\x01\x02\x03\x04")
    ext_rtr = struct.pack("=IB3x8s", 0x80000000 | 0x40000000 | 0x1ABCDE, 0, b"")
    err = struct.pack("=IB3x8s", 0x20000000 | 0x004, 8, bytes(range(8)))
    io = fake_socketcan_io(FakeSock(frames=[(tpdo, stamp, 0, ("can0",)),
                                            (ext_rtr, stamp, socket.MSG_DONTROUTE, ("can0",)),
                                            (err, [], 0, ("can0",))]))
    m = io.poll()
    assert (m.arbitration_id, m.is_extended_id, m.dlc, bytes(m.data), m.is_rx, m.channel) == \
        (0x181, False, 6, b"\x37\x12\x01\x02\x03\x04", True, "can0")
    assert m.timestamp == pytest.approx(1_700_000_000.25)
    m = io.poll()
    assert (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_rx) == (0x1ABCDE, True, True, False)
    m = io.poll()
    assert m.is_error_frame and m.arbitration_id == 0x004 and bytes(m.data) == bytes(range(8))
    assert abs(m.timestamp - time.time()) < 5  # no kernel stamp: received now
    assert io.poll() is None
