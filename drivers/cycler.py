"""The cycle thread: the one owner of the CAN socket once the system is open.

Every cycle, at the absolute deadline ``start + k·cycle``: SYNC (when cycling), one RPDO1 per
drive with the controlword and the target for the *next* SYNC, the host heartbeat when due, at
most a few queued frames (NMT/SDO from the control thread), then a non-blocking drain of every
pending frame (TPDO1, EMCY, heartbeat, SDO answers, error frames), then the stop checks.
A late wake-up skips the missed deadlines, never bursts.
"""
from __future__ import annotations

import collections
import errno
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import can

from . import codec, rt
from .cia402 import CW_OMS4, State, decode_statusword
from .config import BusConfig
from .errors import FaultInfo
from .stream import EventQueue, StreamEvent, StreamRun

RING = 8
MAX_RX_PER_CYCLE = 256
MAX_QUEUED_PER_CYCLE = 4
IDLE_NS = 500_000


def position_losing(code: int) -> bool:
    """EMCY codes after which the drive's position reference can no longer be trusted
    (sensor/encoder 0x73xx, device hardware 0x5xxx, device software 0x6xxx)."""
    return code & 0xFF00 == 0x7300 or code & 0xF000 in (0x5000, 0x6000)


@dataclass
class AxisLive:
    """Per-drive live data. Written by the cycle thread; ``controlword``, ``hold_target`` and
    ``track_actual`` are also written by the control thread (single int assignments)."""

    index: int
    name: str
    node_id: int
    ip_mode: bool
    controlword: int = 0x0000
    hold_target: int | None = None
    track_actual: bool = True
    homing: bool = False
    statusword: int | None = None
    actual: int | None = None
    tpdo_sync: int = -1
    tpdo_rx: int = 0
    hb_state: codec.NmtState | None = None
    hb_ns: int = 0
    bootups: int = 0
    emcy: codec.Emcy | None = None
    emcy_count: int = 0
    fault: FaultInfo | None = None
    alarm: bool = False
    referenced: bool = False
    fe: int = 0
    ring: list[int] = field(default_factory=lambda: [0] * RING)


class Cycler:
    def __init__(self, bus: can.BusABC, config: BusConfig, events: EventQueue):
        self.bus = bus
        self.cfg = config
        self.events = events
        self.axes = [AxisLive(i, a.name, a.node_id, a.mode == "ip") for i, a in enumerate(config.axes)]
        self.by_node = {a.node_id: a for a in self.axes}
        self.sdo_responses: dict[int, queue.Queue[bytes]] = {a.node_id: queue.Queue() for a in self.axes}
        self.cycle_ns = round(config.cycle_s * 1e9)
        self.sync_enabled = False
        self.monitoring = False
        self.stream: StreamRun | None = None
        self.sync_index = -1
        self.cycles = 0
        self.deadline_misses = 0
        self.consecutive_misses = 0
        self.enobufs_retries = 0
        self.send_failures = 0
        self.bus_condition = codec.BusCondition(False, False, False)
        self.sched = "other"
        self.timer_slack = False
        self.hist = rt.Histogram()
        self.cpu_ns_total = 0
        self._queue: collections.deque[can.Message] = collections.deque()
        self._sync_wall = [0.0] * RING
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._hb_period_ns = config.host_heartbeat_ms * 1_000_000
        self._next_hb = 0
        self._sync_msg = can.Message(arbitration_id=codec.SYNC_ID, data=b"", is_extended_id=False)
        self._hb_msg = can.Message(arbitration_id=codec.HEARTBEAT_BASE + config.host_node_id,
                                   data=codec.encode_heartbeat(codec.NmtState.OPERATIONAL),
                                   is_extended_id=False)
        self._rpdo_ids = [codec.RPDO1_BASE + a.node_id for a in self.axes]
        self.error: BaseException | None = None
        self.published: tuple = ()
        self.on_bootup: Callable[[AxisLive], None] | None = None

    # --- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="drivers-cycle", daemon=True)
        self._thread.start()

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    # --- control-thread API -------------------------------------------------------------
    def enqueue(self, msg: can.Message) -> None:
        self._queue.append(msg)

    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Re-evaluate ``predicate`` after every cycle (outside any lock the cycle thread
        needs) until it holds; False after ``timeout`` s or when the thread has stopped."""
        deadline = time.monotonic() + timeout
        while True:
            if predicate():
                return True
            if not self.alive:
                return predicate()
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            with self._cond:
                seen = self.cycles
                self._cond.wait_for(lambda: self.cycles != seen or not self.alive, min(left, 0.05))

    def wait_syncs(self, n: int, timeout: float) -> bool:
        target = self.sync_index + n
        return self.wait_for(lambda: self.sync_index >= target, timeout)

    # --- the thread ---------------------------------------------------------------------
    def _run(self) -> None:
        self.timer_slack = rt.set_timer_slack_ns(1)
        if self.cfg.sched_fifo:
            self.sched = rt.try_sched_fifo(self.cfg.sched_priority)
        cyc = self.cycle_ns
        next_ns = time.monotonic_ns() + cyc
        try:
            while not self._stop.is_set():
                rt.sleep_until_ns(next_ns)
                now = time.monotonic_ns()
                late = now - next_ns
                if not self.sync_enabled:  # pre-operational: poll fast for SDO/NMT, no deadlines
                    self._cycle(now)
                    with self._cond:
                        self._cond.notify_all()
                    next_ns = max(next_ns + IDLE_NS, now)
                    continue
                if late >= cyc:  # missed at least one deadline: skip, never burst
                    missed = late // cyc
                    self.deadline_misses += missed
                    self.consecutive_misses += missed
                    next_ns += missed * cyc
                    late -= missed * cyc
                    self._on_miss(missed)
                else:
                    self.consecutive_misses = 0
                t0 = time.thread_time_ns()
                self.hist.add(late // 1000)
                run = self.stream
                if run is not None:
                    run.hist.add(late // 1000)
                self._cycle(now)
                self.cpu_ns_total += time.thread_time_ns() - t0
                self.cycles += 1
                with self._cond:
                    self._cond.notify_all()
                next_ns += cyc
        except BaseException as exc:  # noqa: BLE001 - reported, never silent (F7)
            self.error = exc
            self.events.put(StreamEvent("bus", time.monotonic(), self.sync_index,
                                        f"cycle thread died: {exc!r}"))
            run = self.stream
            if run is not None and not run.done.is_set():
                run.fault = None
                run.finish("stopped", f"cycle thread died: {exc!r}")
        finally:
            with self._cond:
                self._cond.notify_all()

    def _on_miss(self, missed: int) -> None:
        self.events.put(StreamEvent("miss", time.monotonic(), self.sync_index,
                                    f"{missed} deadline(s) missed ({self.consecutive_misses} in a row)"))
        run = self.stream
        if run is not None and self.consecutive_misses > self.cfg.max_consecutive_misses:
            run.stop("stopped", f"{self.consecutive_misses} consecutive deadline misses")

    def _send(self, msg: can.Message, budget_end_ns: int) -> bool:
        """Send now; on ENOBUFS retry until ``budget_end_ns`` (counted). False = not sent."""
        while True:
            try:
                self.bus.send(msg)
                return True
            except can.CanOperationError as exc:
                if exc.error_code != errno.ENOBUFS:
                    self.send_failures += 1
                    self._bus_problem(f"send failed: {exc}")
                    return False
                self.enobufs_retries += 1
                if time.monotonic_ns() >= budget_end_ns:
                    self.send_failures += 1
                    return False
                rt.sleep_until_ns(time.monotonic_ns() + 50_000)

    def _bus_problem(self, message: str) -> None:
        self.events.put(StreamEvent("bus", time.monotonic(), self.sync_index, message))
        run = self.stream
        if run is not None:
            run.stop("stopped", message)

    def _cycle(self, now_ns: int) -> None:
        budget_end = now_ns + self.cycle_ns // 2
        failures_before = self.send_failures
        run = self.stream
        if self.sync_enabled:
            wall = time.time()
            if self._send(self._sync_msg, budget_end):
                s = self.sync_index = self.sync_index + 1
                self._sync_wall[s % RING] = wall
                row = run.next_row(s) if run is not None and run.result is None else None
                nxt = (s + 1) % RING
                for ax, cob in zip(self.axes, self._rpdo_ids):
                    if row is not None:
                        tgt = row[ax.index]
                    else:
                        if (ax.track_actual or ax.hold_target is None) and ax.actual is not None:
                            ax.hold_target = ax.actual
                        tgt = ax.hold_target if ax.hold_target is not None else 0
                    cw = ax.controlword
                    if ax.ip_mode and cw & 0x0F == 0x0F:
                        cw |= CW_OMS4
                    ax.ring[nxt] = tgt
                    self._send(can.Message(arbitration_id=cob, data=codec.encode_rpdo1(cw, tgt),
                                           is_extended_id=False), budget_end)
        if now_ns >= self._next_hb:
            self._next_hb = now_ns + self._hb_period_ns
            self._send(self._hb_msg, budget_end)
        for _ in range(MAX_QUEUED_PER_CYCLE):
            if not self._queue:
                break
            self._send(self._queue.popleft(), budget_end)
        if self.send_failures - failures_before:
            self._bus_problem(f"persistent ENOBUFS / send failure "
                              f"({self.send_failures - failures_before} frame(s) this cycle)")
        self._drain()
        if self.monitoring:
            self._check(time.monotonic_ns())
        if run is not None and run.result is None:
            self._after_stream_cycle(run)
        self.published = (self.sync_index, tuple((a.statusword, a.actual, a.fe, a.tpdo_sync)
                                                 for a in self.axes))

    def _drain(self) -> None:
        bus = self.bus
        s = self.sync_index
        for _ in range(MAX_RX_PER_CYCLE):
            msg = bus.recv(timeout=0)
            if msg is None:
                return
            if msg.is_error_frame:
                cond = codec.decode_error_frame(msg.arbitration_id, bytes(msg.data))
                self.bus_condition = cond
                if cond.error_passive or cond.bus_off:
                    self._bus_problem(f"bus {'off' if cond.bus_off else 'error-passive'}")
                continue
            cid = msg.arbitration_id
            if msg.is_extended_id:
                continue
            base, node = codec.split_cob_id(cid)
            ax = self.by_node.get(node)
            if ax is None:
                continue
            data = bytes(msg.data)
            if base == codec.TPDO1_BASE and len(data) == 6:
                ax.statusword, ax.actual = codec.decode_tpdo1(data)
                ts = msg.timestamp
                answered = s - RING + 1
                for back in range(0, 3):
                    if s - back >= 0 and ts >= self._sync_wall[(s - back) % RING]:
                        answered = s - back
                        break
                if answered >= ax.tpdo_sync:
                    ax.tpdo_sync = answered
                    ax.fe = ax.ring[answered % RING] - ax.actual if answered >= 0 else 0
                ax.tpdo_rx += 1
            elif base == codec.EMCY_BASE and len(data) == 8:
                em = codec.decode_emcy(data)
                ax.emcy = em
                ax.emcy_count += 1
                if em.code != 0:
                    self._alarm(ax, "emcy", f"EMCY 0x{em.code:04X} {em.text}", emcy=em)
                    if position_losing(em.code):
                        ax.referenced = False
            elif base == codec.HEARTBEAT_BASE and len(data) == 1:
                st = codec.decode_heartbeat(data)
                ax.hb_state = st
                ax.hb_ns = time.monotonic_ns()
                if st == codec.NmtState.BOOTUP:
                    ax.bootups += 1
                    ax.referenced = False
                    if self.monitoring:
                        self._alarm(ax, "nmt", "unexpected boot-up (drive reset)")
            elif base == codec.SDO_TX_BASE and len(data) == 8:
                self.sdo_responses[node].put(data)

    def _alarm(self, ax: AxisLive, source: str, text: str, emcy: codec.Emcy | None = None) -> None:
        em = emcy or ax.emcy if source in ("emcy", "statusword") else emcy
        info = FaultInfo(
            node_id=ax.node_id, source=source,
            emcy_code=em.code if em else None, error_register=em.register if em else None,
            register_bits=em.register_bits if em else (), vendor=em.vendor if em else b"",
            statusword=ax.statusword, text=text)
        ax.fault = info
        if ax.alarm and source != "emcy":
            return
        ax.alarm = True
        self.events.put(StreamEvent("fault", time.monotonic(), self.sync_index, info.describe(),
                                    node_id=ax.node_id, fault=info))
        run = self.stream
        if run is not None:
            run.stop("faulted", info.describe(), info)

    def _check(self, now_ns: int) -> None:
        s = self.sync_index
        hb_limit = self.cfg.heartbeat_timeout_ms * 1_000_000
        run = self.stream
        streaming = run is not None and run.result is None and run.stop_kind is None
        for ax in self.axes:
            if ax.alarm:
                continue
            if self.sync_enabled and s - ax.tpdo_sync > self.cfg.tpdo_timeout_cycles:
                self._alarm(ax, "tpdo-timeout",
                            f"no TPDO1 for {s - ax.tpdo_sync} cycles (last answered SYNC {ax.tpdo_sync})")
                continue
            if ax.hb_ns and now_ns - ax.hb_ns > hb_limit:
                self._alarm(ax, "heartbeat-timeout",
                            f"no heartbeat for {(now_ns - ax.hb_ns) / 1e6:.0f} ms")
                continue
            if ax.statusword is not None:
                st = decode_statusword(ax.statusword)
                if st in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                    self._alarm(ax, "statusword", f"drive in {st.value}")
                    continue
                if streaming and st == State.OPERATION_ENABLED and \
                        abs(ax.fe) > self.cfg.axes[ax.index].following_error_window:
                    self._alarm(ax, "following-error",
                                f"following error {ax.fe} counts above window "
                                f"{self.cfg.axes[ax.index].following_error_window}")
                elif streaming and st != State.OPERATION_ENABLED:
                    self._alarm(ax, "statusword", f"drive left operation enabled ({st.value})")

    def _after_stream_cycle(self, run: StreamRun) -> None:
        s = self.sync_index
        acked_sync = min(a.tpdo_sync for a in self.axes)
        if run.sync0 is not None:
            run.acked = max(run.acked, min(acked_sync - run.sync0, run.sent - 1))
        if run.stop_kind is None:
            if run.final_sync is not None and acked_sync >= run.final_sync:
                self._release(run, keep_enabled=True)
                run.finish("completed", "all targets sent and acknowledged")
            return
        if not run.standstill():
            return
        if run.disable_sync is None:
            run.disable_sync = s
            for ax in self.axes:
                ax.controlword = 0x0006  # shutdown -> Ready to Switch On (known state)
            self._release(run, keep_enabled=False)
            return
        healthy_left = all(a.statusword is None or decode_statusword(a.statusword) != State.OPERATION_ENABLED
                           for a in self.axes if not a.alarm)
        if healthy_left or s - run.disable_sync > max(10, round(self.cfg.step_timeout_s / self.cfg.cycle_s)):
            run.finish(run.stop_kind, run.message)
            self.stream = None

    def _release(self, run: StreamRun, keep_enabled: bool) -> None:
        row = run.last_row
        for ax in self.axes:
            if row is not None:
                ax.hold_target = row[ax.index]
            ax.track_actual = not keep_enabled
        if keep_enabled:
            self.stream = None
