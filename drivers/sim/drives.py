"""SimulatedDrives: several :class:`SimNode` drives as one node-set on any python-can bus
(``("virtual", channel)``: the in-process bus of :mod:`drivers.transport.virtual_io`).

One thread receives every frame, feeds the nodes, sends their answers, and runs their
time-driven behaviour. Every applied target is recorded per SYNC (:meth:`trace`).
"""
from __future__ import annotations

import csv
import errno
import threading
import time
from collections.abc import Callable, Iterable

import can

from ..protocol import codec
from ..protocol.cia402 import State
from ..transport.virtual_io import open_can
from . import control
from .node import SimNode

TRACE_COLUMNS_PREFIX = ("sync", "t_s")
SIM_THREAD = "drivers-sim"  # the simulator thread's name (what SCHED_FIFO is given to)
MAX_FRAMES_PER_TICK = 32  # a simulator that falls behind still sends its heartbeats


class SimulatedDrives:
    """CiA 402 drives on ``bus`` (borrowed) or on ``(interface, channel)`` (owned).

    ``positions``: initial position per node; ``node_options``: per node keyword overrides for
    :class:`SimNode` (e.g. ``{2: {"step_limit": 50}}``); other keywords apply to every node.
    ``control_base``: answer the remote control protocol of :mod:`drivers.sim.control` on
    29-bit IDs ``control_base | cmd << 8 | node`` (None = off). ``tx_retry_s``: like a CAN
    controller that keeps a frame until it wins the bus, a send refused for a full queue
    (ENOBUFS under a qdisc, full socket buffer) is retried for up to this long (counted in
    ``tx_retries``; frames given up are counted in ``tx_dropped``).
    """

    def __init__(self, bus: can.BusABC | tuple[str, str], nodes: Iterable[int] = (1, 2, 3, 4), *,
                 positions: dict[int, float] | None = None,
                 node_options: dict[int, dict] | None = None, control_base: int | None = None,
                 tx_retry_s: float = 0.005, **options):
        if isinstance(bus, tuple):
            self._spec: tuple[str, str] | None = bus
            self.bus: can.BusABC | None = None
        else:
            self._spec = None
            self.bus = bus
        self.node_ids = tuple(nodes)
        positions = positions or {}
        node_options = node_options or {}
        self.nodes = {n: SimNode(n, position=positions.get(n, 0.0),
                                 **{**options, **node_options.get(n, {})}) for n in self.node_ids}
        self._rows: list[tuple] = []
        self._sync_index = -1
        self._t0: float | None = None
        self._lock = threading.Lock()
        self._cond = threading.Condition(self._lock)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._commands: list[Callable[[float], list]] = []
        self.error: BaseException | None = None
        self.frames_in = 0
        self.frames_out = 0
        self.control_base = None if control_base is None else control.validate_base(control_base)
        self.tx_retry_s = tx_retry_s
        self.tx_retries = 0
        self.tx_dropped = 0

    # --- lifecycle ----------------------------------------------------------------------
    def start(self) -> SimulatedDrives:
        if self._thread is not None:
            return self
        if self.bus is None:
            assert self._spec is not None  # no bus given: the spec to open one was
            interface, channel = self._spec
            self.bus = open_can(interface, channel)
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=SIM_THREAD, daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None
        if self._spec is not None and self.bus is not None:
            self.bus.shutdown()
            self.bus = None

    def __enter__(self) -> SimulatedDrives:
        return self.start()

    def __exit__(self, *exc) -> None:
        self.stop()

    # --- the thread ---------------------------------------------------------------------
    def _send(self, frames: list[tuple[int, bytes]], extended: bool = False) -> None:
        bus = self.bus
        assert bus is not None  # the thread runs only while the bus is open
        retry = self.tx_retry_s > 0
        for cid, data in frames:
            msg = can.Message(arbitration_id=cid, data=data, is_extended_id=extended)
            deadline = time.monotonic() + self.tx_retry_s
            while True:
                try:
                    bus.send(msg)
                    self.frames_out += 1
                    break
                except can.CanOperationError as exc:
                    full = exc.error_code in (errno.ENOBUFS, None)  # None: socket buffer full
                    if not (retry and full and time.monotonic() < deadline):
                        self.tx_dropped += 1
                        retry = retry and not full  # the queue stays full: no more waiting now
                        break
                    self.tx_retries += 1
                    time.sleep(0.0002)
                except can.CanError:
                    self.tx_dropped += 1  # the bus layer shows the loss
                    break

    def _run(self) -> None:
        bus = self.bus
        assert bus is not None  # start() opened it
        try:
            now = time.monotonic()
            for n in self.nodes.values():
                self._send(n.boot(now))
            wait = 0.0
            while not self._stop.is_set():
                msg = bus.recv(timeout=wait)
                with self._lock:
                    handled = 0
                    while msg is not None:
                        self._handle(msg)
                        handled += 1
                        if handled == MAX_FRAMES_PER_TICK:  # tick even when behind
                            break
                        msg = bus.recv(timeout=0)
                    backlog = handled == MAX_FRAMES_PER_TICK
                    now = time.monotonic()
                    while self._commands:
                        self._send(self._commands.pop(0)(now))
                    for n in self.nodes.values():
                        self._send(n.tick(now))
                    due = min(n.next_due(now) for n in self.nodes.values())
                    self._cond.notify_all()
                # sleep in recv until a frame arrives or a node has time-driven work (<= 20 ms,
                # so stop() and queued commands are seen quickly)
                wait = 0.0 if self._commands or backlog else \
                    min(max(due - time.monotonic(), 0.0), 0.02)
            with self._lock:  # stopped: what had arrived is still handled and recorded
                for _ in range(100_000):
                    msg = bus.recv(timeout=0)
                    if msg is None:
                        break
                    self._handle(msg)
        except BaseException as exc:  # surfaced through .error and wait_for
            self.error = exc
            with self._lock:
                self._cond.notify_all()

    def _handle(self, msg: can.Message) -> None:
        if (msg.is_extended_id and self.control_base is not None and not msg.is_error_frame
                and msg.arbitration_id & control.BASE_MASK == self.control_base
                and not (msg.arbitration_id >> 8) & control.REPLY_FLAG):
            frames, reply = control.handle(self.nodes, self._sync_index, msg.arbitration_id,
                                           bytes(msg.data), time.monotonic())
            self._send(frames)
            self._send([reply], extended=True)
            return
        if msg.is_error_frame or msg.is_extended_id or msg.is_remote_frame:
            return
        self.frames_in += 1
        now = time.monotonic()
        cid = msg.arbitration_id
        data = bytes(msg.data)
        for n in self.nodes.values():
            self._send(n.handle(cid, data, now))
        if cid == codec.SYNC_ID and any(n.nmt == codec.NmtState.OPERATIONAL for n in self.nodes.values()):
            self._sync_index += 1
            if self._t0 is None:
                self._t0 = msg.timestamp
            self._rows.append((self._sync_index, msg.timestamp - self._t0,
                               *(getattr(self.nodes[k], "trace_value", None) for k in self.node_ids)))

    # --- observation --------------------------------------------------------------------
    def wait_for(self, predicate: Callable[[], bool], timeout: float) -> bool:
        """Wait (on the sim thread's progress) until ``predicate()`` holds; False on timeout."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate():
                left = deadline - time.monotonic()
                if left <= 0 or self.error is not None:
                    return predicate()
                self._cond.wait(min(left, 0.05))
            return True

    @property
    def sync_index(self) -> int:
        """Index of the last SYNC recorded in the trace (-1 before the first)."""
        return self._sync_index

    def node(self, node_id: int) -> SimNode:
        return self.nodes[node_id]

    def state(self, node_id: int) -> State:
        return self.nodes[node_id].state

    def actual(self, node_id: int) -> int:
        return self.nodes[node_id].actual

    def trace(self) -> list[tuple]:
        """Rows ``(sync, t_s, target_<node>...)``: the target each node applied at that SYNC."""
        with self._lock:
            return list(self._rows)

    @property
    def trace_origin(self) -> float | None:
        """The receive timestamp of the first SYNC (the trace's ``t_s`` counts from it; the
        bus's clock: ``time.time()`` on the in-process bus, the kernel's on SocketCAN)."""
        return self._t0

    def trace_columns(self) -> tuple[str, ...]:
        return TRACE_COLUMNS_PREFIX + tuple(f"target_{n}" for n in self.node_ids)

    def write_trace(self, path: str) -> int:
        rows = self.trace()
        with open(path, "w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(self.trace_columns())
            for r in rows:
                w.writerow((r[0], f"{r[1]:.6f}", *r[2:]))
        return len(rows)

    # --- fault injection (thread-safe) -------------------------------------------------
    def _do(self, fn: Callable[[float], list]) -> None:
        with self._lock:
            self._commands.append(fn)

    def silence(self, node_id: int, silent: bool = True) -> int:
        """No heartbeat, TPDO, EMCY or SDO answer from the node (it still listens). Takes
        effect between two frames the simulator handles (never inside one SYNC's answers);
        returns the SYNC index handled last before it: the node answered that SYNC, no later
        one (as :meth:`drivers.sim.control.SimControl.silence`)."""
        with self._lock:
            self.nodes[node_id].inject.silent = silent
            return self._sync_index

    def mute_sdo(self, node_id: int, muted: bool = True) -> None:
        """No SDO answers from the node; PDOs, EMCY and heartbeat go on."""
        self.nodes[node_id].inject.mute_sdo = muted

    def delay_sdo(self, node_id: int, seconds: float) -> None:
        """Answer SDO requests ``seconds`` late (a slow SDO server; 0 = at once)."""
        self.nodes[node_id].inject.sdo_delay_s = seconds

    def abort_sdo(self, node_id: int, code: int | None = 0x08000020) -> None:
        """Answer every SDO request with abort ``code`` (default "cannot be transferred");
        None = normal."""
        self.nodes[node_id].inject.sdo_abort = code

    def drop_tpdo(self, node_id: int, count: int = -1) -> None:
        """Drop the next ``count`` TPDO1 frames (-1 = all until cleared with 0)."""
        self.nodes[node_id].inject.drop_tpdo = count

    def delay_tpdo(self, node_id: int, syncs: int) -> None:
        self.nodes[node_id].inject.delay_tpdo = syncs

    def refuse_transition(self, node_id: int, state: State | None) -> None:
        """The node ignores every controlword while in ``state`` (None = normal)."""
        self.nodes[node_id].inject.refuse_from = state

    def stuck_statusword(self, node_id: int, value: int | None) -> None:
        self.nodes[node_id].inject.stuck_statusword = value

    def raise_emcy(self, node_id: int, code: int, register: int | None = None,
                   vendor: bytes = b"\0" * 5, fault: bool = True) -> None:
        """Send EMCY ``code`` from the node; with ``fault`` the drive enters Fault Reaction/Fault."""
        node = self.nodes[node_id]
        self._do(lambda now: node.fault(code, now, register, vendor, enter_fault=fault))

    def set_step_limit(self, node_id: int, counts: int | None) -> None:
        self.nodes[node_id].step_limit = counts
