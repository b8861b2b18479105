"""The cycle thread: the one owner of the CAN socket once the system is open.

Every cycle, at the absolute deadline ``start + k·cycle``: SYNC (when cycling), one RPDO1 per
drive with the controlword and the target for the *next* SYNC, the host heartbeat when due, at
most a few queued frames (NMT/SDO from the control thread), then a non-blocking drain of every
pending frame (TPDO1, EMCY, heartbeat, SDO answers, error frames), then the stop checks.
A late wake-up skips the missed deadlines, never bursts.

Per-cycle cost (the loop must stay far below the cycle): the transmit frames are built once
and their data rewritten in place (:mod:`drivers.cycle.tx_frames`). Received frames are
dispatched through one dict lookup by COB-ID, pulled without waiting (the I/O path's ``poll``),
statuswords are decoded through a memo, and configuration values are resolved once.
The status tuple is replaced (one reference store) every cycle; readers never take a lock the
cycle thread needs.

Which I/O the thread uses on its bus (the raw SocketCAN socket, the native core's wire, the
in-process bus's own calls, or python-can's public ``send``/``recv``) is chosen once, by
:func:`drivers.transport.cycle_io.cycle_io`.
"""
from __future__ import annotations

import collections
import errno
import queue
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

import can

from .. import native
from ..config import BusConfig
from ..protocol.cia402 import CW_OMS4
from ..protocol.codec import PDO1_LAYOUT as _CW_POS
from ..transport.cycle_io import cycle_io
from . import rt
from .cycle_signal import CycleSignal
from .cycle_state import CycleState
from .diagnosis import FaultDiagnosis
from .live import RING, AxisLive
from .monitor import Monitor
from .native_cycles import NativeCycles
from .stream import EventQueue, StreamEvent, StreamRun
from .stream_end import StreamEnding
from .tx_frames import TxFrames

MAX_RX_PER_CYCLE = 256
MAX_QUEUED_PER_CYCLE = 4
IDLE_NS = 500_000
#: pre-operational: after each poll the thread sleeps at least this many times the CPU the poll
#: took (at most a quarter of a CPU however slow the machine)
IDLE_DUTY_REST = 3


class Cycler:
    """The cycle thread of one bus, its state, and the control-thread calls into it. Receive
    dispatch and stop checks are its :attr:`monitor`, a stream's end its :attr:`ending`, the
    native core's cycles its :attr:`in_core` (None without a core)."""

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
        self.sched = "other"
        self.timer_slack = False
        self.hist = rt.Histogram()
        # opt-in (benchmarks): thread CPU of the per-cycle work only, excluding the sleep/wake
        self.measure_work = False
        self.work_ns_total = 0
        self.work_cycles = 0
        #: frames from the control thread (NMT, SDO), sent a few per cycle
        self.tx_queue: collections.deque[can.Message] = collections.deque()
        #: wall time each SYNC went out, by SYNC index % RING (TPDO1 -> SYNC matching)
        self.sync_wall = [0.0] * RING
        #: wakes the control threads waiting for a cycle (:meth:`wait_for`)
        self.cycle_done = CycleSignal()
        self.sync_fail_streak = 0  # consecutive cycles whose SYNC could not be sent
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._hb_period_ns = config.host_heartbeat_ms * 1_000_000
        self.next_hb = 0
        #: TPDO freshness rule [cycles]; read every cycle (tests tighten it live)
        self._tpdo_timeout_cycles = config.tpdo_timeout_cycles
        self.half_cycle_ns = self.cycle_ns // 2
        # transmit "frames": can.Message, or can_frames on SocketCAN and the wire (cycle_io)
        lib = native.load()
        self.io = io = cycle_io(bus, lib, config.cycle_s)
        self._bus_send = io.send
        self._poll = io.poll
        self._frame_of = io.frame_of
        #: SYNC, host heartbeat and RPDO1s, built once for this I/O path
        self.tx = tx = TxFrames(io, [a.node_id for a in self.axes], config.host_node_id)
        self.diagnosis: FaultDiagnosis | None = None  # reads 0x603F after an alarm (its thread)
        self.monitor = Monitor(self)
        self.ending = StreamEnding(self)
        self.in_core = NativeCycles.attach(self, lib, io, tx, self.monitor, self._hb_period_ns)
        #: counters for the benches: cycles run in the core; with ``measure_work``, the core's
        #: own CPU, the calls, and the CPU of going in and out of it (Python, per call)
        self.native_cycles = 0
        self.native_work_ns = 0
        self.native_work_cycles = 0
        self.native_calls = 0
        self.handback_ns = 0
        self.native_reasons: dict[int, int] = {}  # R_* -> calls that ended so
        self.error: BaseException | None = None
        self.published: tuple[int, tuple[tuple[int | None, int | None, int, int], ...]] = (-1, ())
        self.on_bootup: Callable[[AxisLive], None] | None = None

    @property
    def tpdo_timeout_cycles(self) -> int:
        return self._tpdo_timeout_cycles

    @tpdo_timeout_cycles.setter
    def tpdo_timeout_cycles(self, value: int) -> None:
        self._tpdo_timeout_cycles = value
        self.kick()

    @property
    def cycle_core(self) -> str:
        """Which cycle runs a steady stream: "native" (drivers.native) or "python"."""
        return "native" if self.core is not None else "python"

    @property
    def cycle_core_detail(self) -> str:
        """:attr:`cycle_core` with the library or the reason: "native (_cyclecore….so)",
        "python (disabled by MOLDCLEAN_NATIVE=0)", …."""
        why = native.status()
        if self.core is not None or why.startswith("python"):
            return why
        return "python (this bus is neither SocketCAN nor a simulated bus)"

    @property
    def core(self) -> native.Core | None:
        """The native core's arrays, while its cycles run (:attr:`in_core`)."""
        in_core = self.in_core
        return in_core.core if in_core is not None else None

    def drop_core(self) -> None:
        """Stop using the native core (it refused its arguments): every cycle runs in Python."""
        self.in_core = None

    def kick(self) -> None:
        """A control-thread change the native core must see (controlwords, requests, queued
        frames, rules): it hands back after its current cycle. Any thread; free without a core."""
        core = self.core
        if core is not None:
            core.kick()

    # --- lifecycle ----------------------------------------------------------------------
    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, name="drivers-cycle", daemon=True)
        self._thread.start()

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self.kick()
        t = self._thread
        if t is not None:
            t.join(timeout)
            self._thread = None
        if t is None or not t.is_alive():
            self.io.close(timeout)

    @property
    def alive(self) -> bool:
        return self._thread is not None and self._thread.is_alive()

    @property
    def thread_id(self) -> int | None:
        """The cycle thread's kernel id (``ps -L``, ``chrt -p``), None before it started."""
        t = self._thread
        return t.native_id if t is not None else None

    def thread_cpu_ns(self) -> int | None:
        """CPU time the cycle thread has used so far (read from outside: free for the loop)."""
        t = self._thread
        return rt.thread_cpu_ns(t.ident if t is not None else None)

    # --- control-thread API -------------------------------------------------------------
    def enqueue(self, msg: can.Message) -> None:
        self.tx_queue.append(msg)
        self.kick()

    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Re-evaluate ``predicate`` after every cycle (outside any lock the cycle thread
        needs) until it holds; False after ``timeout`` s or when the thread has stopped."""
        return self.cycle_done.wait_for(predicate, timeout, lambda: self.cycles,
                                        lambda: self.alive)

    def wait_syncs(self, n: int, timeout: float) -> bool:
        target = self.sync_index + n
        return self.wait_for(lambda: self.sync_index >= target, timeout)

    # --- the thread ---------------------------------------------------------------------
    def _run(self) -> None:
        self.timer_slack = rt.set_timer_slack_ns(1)
        rt.set_thread_name("drivers-cycle")  # findable from outside (ps -L, chrt -p, /proc)
        if self.cfg.sched_fifo:
            self.sched = rt.try_sched_fifo(self.cfg.sched_priority)
        cyc = self.cycle_ns
        sleep_until = rt.AbsSleeper().sleep_until_ns
        mono = time.monotonic_ns
        cpu = time.thread_time_ns
        hist_add = self.hist.add
        notify = self.cycle_done.notify
        stop = self._stop
        next_ns = mono() + cyc
        try:
            while not stop.is_set():
                in_core = self.in_core
                if in_core is not None and self.sync_enabled and in_core.ready():
                    next_ns, now = in_core.step(next_ns)
                    if now is None:
                        notify()
                        continue
                    # a late wake-up, a SYNC not sent or a kick while the core slept: this
                    # cycle runs in Python from here
                    late = now - next_ns
                else:
                    sleep_until(next_ns)
                    now = mono()
                    late = now - next_ns
                if not self.sync_enabled:  # pre-operational: poll fast for SDO/NMT, no deadlines
                    c0 = cpu()
                    self._cycle(now)
                    notify()
                    # every IDLE_NS, but never more than a share of a CPU: on a slow CPU a poll
                    # costs more than IDLE_NS, and a SCHED_FIFO thread polling back to back
                    # starves the rest of the process and the machine
                    rest = IDLE_DUTY_REST * (cpu() - c0)
                    next_ns = max(next_ns + IDLE_NS, mono() + rest)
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
                measure = self.measure_work
                if measure:
                    t0 = cpu()
                late_us = late // 1000
                hist_add(late_us)
                run = self.stream
                if run is not None:
                    run.hist.add(late_us)
                self._cycle(now)
                if measure:
                    self.work_ns_total += cpu() - t0
                    self.work_cycles += 1
                self.cycles += 1
                notify()  # uncontended: waiters hold it only between their checks
                next_ns += cyc
        except BaseException as exc:  # reported, never silent
            self.error = exc
            self.events.put(StreamEvent("bus", time.monotonic(), self.sync_index,
                                        f"cycle thread died: {exc!r}"))
            run = self.stream
            if run is not None and not run.done.is_set():
                run.fault = None
                run.finish("stopped", f"cycle thread died: {exc!r}")
        finally:
            self.cycle_done.notify(always=True)

    def _on_miss(self, missed: int) -> None:
        self.events.put(StreamEvent("miss", time.monotonic(), self.sync_index,
                                    f"{missed} deadline(s) missed ({self.consecutive_misses} in a row)"))
        run = self.stream
        if run is not None and self.consecutive_misses > self.cfg.max_consecutive_misses:
            run.stop("stopped", f"{self.consecutive_misses} consecutive deadline misses")

    def _send(self, msg, budget_end_ns: int) -> bool:
        """Send ``msg`` (a transmit frame: see ``_frame_of``) now; on ENOBUFS retry until
        ``budget_end_ns`` (counted), at least once: a frame refused in a cycle that began late
        (the thread was preempted) gets the 50 µs back-off before it is given up. False = not
        sent."""
        retried = False
        while True:
            try:
                self._bus_send(msg)
                return True
            except can.CanOperationError as exc:
                if exc.error_code != errno.ENOBUFS:
                    self.send_failures += 1
                    self.bus_problem(f"send failed: {exc}")
                    return False
                self.enobufs_retries += 1
                if retried and time.monotonic_ns() >= budget_end_ns:
                    self.send_failures += 1
                    return False
                retried = True
                rt.sleep_until_ns(time.monotonic_ns() + 50_000)

    def bus_problem(self, message: str) -> None:
        self.events.put(StreamEvent("bus", time.monotonic(), self.sync_index, message))
        run = self.stream
        if run is not None:
            run.stop("stopped", message)

    def _cycle(self, now_ns: int) -> None:
        budget_end = now_ns + self.half_cycle_ns
        failures_before = self.send_failures
        run = self.stream
        send = self._send
        if self.sync_enabled:
            wall = time.time()
            if not send(self.tx.sync, budget_end):
                self.sync_fail_streak += 1
                if run is not None and run.result is None and \
                        self.sync_fail_streak > self.cfg.max_consecutive_misses:
                    self.ending.abandon(run)
                    run = None
            else:
                self.sync_fail_streak = 0
                s = self.sync_index = self.sync_index + 1
                self.sync_wall[s % RING] = wall
                row = run.next_row(s) if run is not None and run.result is None else None
                nxt = (s + 1) % RING
                pack = _CW_POS.pack_into
                tx_frames = self.tx
                for ax, tx, (buf, off) in zip(self.axes, tx_frames.rpdo, tx_frames.rpdo_data):
                    if row is not None:
                        tgt = row[ax.index]
                    else:
                        if (ax.track_actual or ax.hold_target is None) and ax.actual is not None:
                            ax.hold_target = ax.actual
                        tgt = ax.hold_target if ax.hold_target is not None else 0
                    cw = ax.controlword
                    if ax.ip_mode and cw & 0x0F == 0x0F and not ax.homing:
                        cw |= CW_OMS4  # IP: enable interpolation (homing makes its own edge)
                    ax.ring[nxt] = tgt
                    pack(buf, off, cw, tgt)  # == codec.encode_rpdo1(cw, tgt), in place
                    send(tx, budget_end)
        if now_ns >= self.next_hb:
            self.next_hb = now_ns + self._hb_period_ns
            send(self.tx.heartbeat, budget_end)
        self.cycle_rest(run, failures_before, budget_end)

    def cycle_rest(self, run: StreamRun | None, failures_before: int, budget_end: int,
                   received: tuple[can.Message, ...] = ()) -> None:
        """The cycle after its SYNC, RPDO1s and heartbeat: queued frames, the drain (first the
        frames ``received`` already), the checks, the published status, the stream step."""
        send = self._send
        q = self.tx_queue
        if q:
            for _ in range(MAX_QUEUED_PER_CYCLE):
                if not q:
                    break
                send(self._frame_of(q.popleft()), budget_end)
        if self.send_failures - failures_before:
            self.bus_problem(f"persistent ENOBUFS / send failure "
                              f"({self.send_failures - failures_before} frame(s) this cycle)")
        monitor = self.monitor
        for msg in received:
            monitor.dispatch(msg, self.sync_index)
        self._drain()
        diag = self.diagnosis
        if diag is not None and diag.results:
            monitor.apply_diagnosis(diag)
        if self.monitoring:
            monitor.check(time.monotonic_ns())
        # published before the stream step so a reader woken by finish() sees this cycle's data
        self.publish()
        if run is not None and run.result is None:
            self.ending.after_cycle(run)

    def publish(self) -> None:
        """Replace the status tuple readers see (one reference store; they take no lock)."""
        self.published = (self.sync_index, tuple([(a.statusword, a.actual, a.fe, a.tpdo_sync)
                                                  for a in self.axes]))

    def _drain(self) -> None:
        poll = self._poll
        dispatch = self.monitor.dispatch
        s = self.sync_index
        for _ in range(MAX_RX_PER_CYCLE):
            msg = poll()
            if msg is None:
                return
            dispatch(msg, s)


if TYPE_CHECKING:  # mypy checks that the cycler is what its parts see
    _parts_see: type[CycleState] = Cycler
