"""Cheaper I/O on a python-can ``VirtualBus`` (the embedded default's in-process bus), for the
cycle thread.

``VirtualBus.send`` hands every receiver a ``copy.deepcopy`` of the frame: 5–12 µs per frame
per receiver on this project's VM (``bench/bench_ratio.py``; 60–80 µs of the cycle thread's
CPU per cycle for SYNC + 4 RPDO1, cold), because ``deepcopy`` walks the message through the
generic copy protocol. :class:`VirtualIO` delivers the same frame — a fresh ``can.Message`` per
receiver, built directly (≈ 1 µs), with the same fields (timestamp = ``time.time()`` unless the
bus preserves timestamps, the channel id, ``is_rx``), to the same queues, in the same order — and
takes the next frame off its own queue without waiting. On the unbounded queues python-can makes
by default (``rx_queue_size=0``) it uses the queue's own lock and deque directly, the way
``queue.Queue.put``/``get`` do inside (append + notify a waiting receiver under the queue's
mutex; the owner pops without the lock, as the only consumer of its queue): half the CPU of
``put_nowait``/``get_nowait`` on a cold cache (35 → 16 µs for 5 frames sent and received).
A full bounded receiver queue is a send failure ("Could not send message to one or more
recipients", as python-can says) instead of blocking.
"""
from __future__ import annotations

import queue
import time

import can


class VirtualIO:
    """Send/receive on a python-can ``VirtualBus`` without ``deepcopy`` (see the module)."""

    def __init__(self, bus: can.BusABC):
        self.bus = bus
        self._own = own = bus.queue
        self._own_dq = own.queue if own.maxsize <= 0 else None

    @staticmethod
    def usable(bus: can.BusABC) -> bool:
        try:
            from can.interfaces.virtual import VirtualBus
        except ImportError:  # pragma: no cover
            return False
        return (type(bus) is VirtualBus and isinstance(getattr(bus, "channel", None), list)
                and type(getattr(bus, "queue", None)) is queue.Queue
                and hasattr(bus.queue.not_empty, "_waiters")
                and hasattr(bus, "channel_id") and hasattr(bus, "_open"))

    def send(self, msg: can.Message, keep_timestamp: bool = False) -> None:
        """``keep_timestamp``: deliver with ``msg.timestamp`` (when it went on a wire, see
        :mod:`drivers.transport.wire`) instead of now, as ``preserve_timestamps`` buses always do."""
        bus = self.bus
        if not bus._open:
            raise can.CanOperationError("Cannot operate on a closed bus")
        ts = msg.timestamp if keep_timestamp or bus.preserve_timestamps else time.time()
        own, echo, ch = self._own, bus.receive_own_messages, bus.channel_id
        cid, ext, rtr, err, dlc = (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
                                   msg.is_error_frame, msg.dlc)
        data, fd, brs, esi = msg.data, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator
        full = False
        for q in bus.channel:
            if q is own and not echo:
                continue
            m = can.Message(
                timestamp=ts, arbitration_id=cid, is_extended_id=ext, is_remote_frame=rtr,
                is_error_frame=err, channel=ch, dlc=dlc, data=bytearray(data), is_fd=fd,
                is_rx=q is not own, bitrate_switch=brs, error_state_indicator=esi)
            if q.maxsize <= 0:  # unbounded: Queue.put's own steps, without the not_full wait
                with q.mutex:
                    q.queue.append(m)
                    q.unfinished_tasks += 1
                    if q.not_empty._waiters:  # read under the mutex waiters register under
                        q.not_empty.notify()
            else:
                try:
                    q.put_nowait(m)
                except queue.Full:
                    full = True
        if full:
            raise can.CanOperationError("Could not send message to one or more recipients")

    def recv_internal(self, timeout: float) -> tuple[can.Message | None, bool]:
        """The next pending frame or None (never waits; ``timeout`` is ignored)."""
        dq = self._own_dq
        if dq is not None:  # the only consumer of its own queue: no lock needed to pop
            return (dq.popleft() if dq else None), False
        try:
            return self._own.get_nowait(), False
        except queue.Empty:
            return None, False
