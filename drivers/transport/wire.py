"""The wire between the cycle thread and a simulated bus, so the native cycle core
(:mod:`drivers.native`) drives the embedded default and the benches too.

On a real bus the core writes and reads the CAN_RAW socket itself. The in-process bus
(:class:`~drivers.transport.virtual_io.InProcessBus`, the embedded default's simulated drives) and the
benches' null bus are Python objects in the same process instead — no kernel between them and
the cycle thread — and the wire keeps it that way: two in-memory :class:`~drivers.native.Ring` s.

Both carry records of the 16-byte Linux ``can_frame`` and the time the frame went on the
wire [s, ``time.time()`` clock, double] — what a bus stamps a frame with.

* out (tx): written by the native core, which then rings the wire's doorbell (an eventfd: one
  write a cycle); the bridge thread ``drivers-wire`` wakes on it, takes what is there and sends
  it on the bus with the time it was sent at (:meth:`~drivers.transport.virtual_io.InProcessBus.send_stamped`),
  so a late bridge delays a frame but does not re-time it. A Python cycle (the core handed back)
  delivers its frames itself, at once, after whatever the core left in the ring — as without a
  wire;
* in (rx): the cycle thread's in-process endpoint is redirected
  (:meth:`~drivers.transport.virtual_io.InProcessBus.redirect`) into the ring, so a simulated drive's frame
  lands in the ring from the drive's own thread, stamped as the bus stamps it; a bus that
  declares ``native_wire`` (frames only in answer to sends) is drained by the bridge right after
  each send.

The bridge is part of the simulated world: its CPU is spent where the drives' CPU is, not in
the cycle thread. :class:`WireIO` is the cycle thread's Python-side I/O on the rings (used
whenever the core hands a cycle back), with :class:`~drivers.transport.socketcan_io.SocketcanIO`'s
error mapping: a full ring is "Transmit buffer full".
"""
from __future__ import annotations

import ctypes
import os
import select
import struct
import threading
import time

import can

from ..native import Ring
from .virtual_io import InProcessBus

_FRAME = struct.Struct("=IB3x8s")  # struct can_frame (classic)
_RECORD = struct.Struct("=IB3x8sd")  # the frame + its timestamp [s]
_TS = struct.Struct("=d")
EFF, RTR, ERR = 0x80000000, 0x40000000, 0x20000000
TX_CAPACITY, RX_CAPACITY = 1024, 4096


def _can_id(msg: can.Message) -> int:
    cid = msg.arbitration_id
    if msg.is_extended_id:
        cid |= EFF
    if msg.is_remote_frame:
        cid |= RTR
    if msg.is_error_frame:
        cid |= ERR
    return cid


def build_frame(msg: can.Message) -> bytes:
    """The 16-byte can_frame of ``msg`` (classic frames)."""
    return _FRAME.pack(_can_id(msg), msg.dlc, bytes(msg.data))


def record_of(msg: can.Message, timestamp: float | None = None) -> bytes:
    """``msg`` as a wire record: its can_frame and its timestamp (or ``timestamp``)."""
    return _RECORD.pack(_can_id(msg), msg.dlc, bytes(msg.data[:8]),
                        msg.timestamp if timestamp is None else timestamp)


def parse_record(rec: bytes, is_rx: bool = True) -> can.Message:
    """A record (the native core's rx layout too) as a python-can message: received, or
    (``is_rx`` False) one the cycle thread sent, to be put on the bus."""
    cid, dlc, data, ts = _RECORD.unpack(rec)
    return can.Message(timestamp=ts, arbitration_id=cid & 0x1FFFFFFF, is_extended_id=bool(cid & EFF),
                       is_remote_frame=bool(cid & RTR), is_error_frame=bool(cid & ERR),
                       dlc=dlc, data=data[:dlc], is_rx=is_rx)


def wire_usable(bus: can.BusABC) -> bool:
    """A bus the wire serves: the in-process bus, or one that declares ``native_wire``."""
    return type(bus) is InProcessBus or bool(getattr(bus, "native_wire", False))


class Wire:
    """The rings and the bridge thread in front of ``bus`` (see the module).

    Parameters
    ----------
    bus : the cycle thread's :class:`~drivers.transport.virtual_io.InProcessBus`, or a bus with
        ``native_wire``
    lib : the native core's library (:func:`drivers.native.load`)
    cycle_s : float — the cycle (the bridge also looks at the ring every 10 cycles unrung)
    """

    def __init__(self, bus: can.BusABC, lib: ctypes.CDLL, cycle_s: float):
        self.bus = bus
        self.tx = Ring(lib, TX_CAPACITY, _RECORD.size)
        self.rx = Ring(lib, RX_CAPACITY, _RECORD.size)  # the core's RX_RECORD layout
        self._rx_lock = threading.Lock()  # simulated drives' threads write rx one at a time
        self._tx_lock = threading.Lock()  # tx is delivered in order, by one thread at a time
        self.rx_dropped = 0
        self.doorbell = os.eventfd(0, os.EFD_CLOEXEC)
        self._poll_s = max(0.01, 10 * cycle_s)
        #: the project's in-process bus (its own calls), or None for any other bus
        self._in_process = bus if type(bus) is InProcessBus else None
        if self._in_process is not None:  # frames already queued for the cycle thread go first
            self._in_process.redirect(self.put_rx)
        self._stop = threading.Event()
        self._closed = False
        self._thread = threading.Thread(target=self._bridge, name="drivers-wire", daemon=True)
        self._thread.start()

    def put_rx(self, msg: can.Message, timestamp: float | None = None) -> None:
        """``msg`` (stamped ``timestamp``, default its own) into the rx ring, or counted lost."""
        rec = record_of(msg, timestamp)
        with self._rx_lock:
            if not self.rx.push(rec):
                self.rx_dropped += 1  # like a receive overrun: the cycle thread's checks see it

    def ring(self) -> None:
        """Wake the bridge (after frames were pushed to ``tx``)."""
        os.eventfd_write(self.doorbell, 1)

    def _deliver(self, raw: bytes) -> None:
        """Put one tx record on the bus (caller holds ``_tx_lock``)."""
        msg = parse_record(raw, is_rx=False)
        bus = self.bus
        try:
            if self._in_process is not None:
                self._in_process.send_stamped(msg, msg.timestamp)
                return
            bus.send(msg)
        except can.CanError:
            return  # a frame lost on the wire: the cycle thread's checks see it
        while True:  # a native_wire bus: frames that exist only in answer to a send
            got = bus.recv(0.0)
            if got is None:
                break
            self.put_rx(got)

    def _flush(self) -> None:
        """Deliver everything in ``tx``, in order (caller holds ``_tx_lock``)."""
        pop, deliver = self.tx.pop, self._deliver
        while True:
            raw = pop()
            if raw is None:
                return
            deliver(raw)

    def send_now(self, raw: bytes) -> None:
        """The Python cycle's send: what the core left in ``tx`` first, then ``raw``, delivered
        by the calling (cycle) thread itself, at once — as on the bus without a wire."""
        with self._tx_lock:
            self._flush()
            self._deliver(raw)

    def _bridge(self) -> None:
        bell, poll_s = self.doorbell, self._poll_s
        while not self._stop.is_set():
            ready, _, _ = select.select([bell], [], [], poll_s)
            if ready:
                os.eventfd_read(bell)
            with self._tx_lock:
                self._flush()

    def close(self, timeout: float = 2.0) -> None:
        """Stop the bridge (idempotent); call only once the cycle thread has ended."""
        if self._closed:
            return
        self._stop.set()
        self.ring()
        self._thread.join(timeout)
        if not self._thread.is_alive():
            self._closed = True
            os.close(self.doorbell)
            if self._in_process is not None:
                self._in_process.redirect(None)


class WireIO:
    """The cycle thread's Python-side send/receive on a :class:`Wire`: a Python cycle delivers
    its frames itself (:meth:`Wire.send_now`, after what the core left in the ring), as it
    would on the bus directly; receives come off the rx ring."""

    def __init__(self, wire: Wire):
        self._send_now = wire.send_now
        self._rx_pop = wire.rx.pop
        self.build = build_frame

    def send(self, frame) -> None:
        self._send_now(bytes(frame) + _TS.pack(time.time()))

    def poll(self) -> can.Message | None:
        """The next received frame or None (never waits)."""
        rec = self._rx_pop()
        return None if rec is None else parse_record(rec)
