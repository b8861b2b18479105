"""The project's in-process CAN bus: what ``interface = "virtual"`` opens (:func:`open_can`).

The embedded default, the host tests and the benches run the cycle thread and the simulated
drives in one process on this bus. It is a python-can ``BusABC`` of our own, so everything that
takes a python-can bus (``send``, ``recv(timeout)``, ``can_filters``, ``shutdown``, iteration,
``send_periodic``) takes it, but it is built from public primitives only (a ``deque`` per
endpoint, a ``threading.Lock`` and ``threading.Condition`` per channel) and has this contract:

* every frame sent on an endpoint reaches every *other* open endpoint on the same channel name,
  never the sender; all endpoints see all frames in one order (a send delivers to every
  receiver under the channel's lock, as a real bus puts one frame on the wire at a time);
* each receiver gets a new ``can.Message`` built from the sent one's fields (no ``deepcopy``,
  ≈ 1 µs; its ``data`` a copy, so a sender may rewrite its message in place right after
  ``send``), with ``timestamp`` = ``time.time()`` at the send (or the time given to
  :meth:`InProcessBus.send_stamped`), ``channel`` = the channel name and ``is_rx`` True;
* receive queues are unbounded; one thread at a time receives on an endpoint (a ``recv`` with
  a timeout sleeps on the channel's condition and is woken by the next frame for it, or by
  ``shutdown``); :meth:`InProcessBus.poll` takes the next frame without waiting or locking;
* ``can_filters`` act like a controller's acceptance filters: a frame they reject is never
  queued (``recv`` reports its frames as already filtered);
* :meth:`InProcessBus.redirect` hands an endpoint's frames to a function in the sender's thread
  instead of queueing them (:mod:`drivers.wire` writes them to the native core's ring);
* a send or receive on a shut-down endpoint raises ``can.CanOperationError`` (a ``recv`` that
  was waiting when it was shut down too).

python-can's own ``virtual`` interface is a different bus (its channels are not ours): a
``can.Bus(interface="virtual")`` handed to the drive layer is driven as any other python-can bus.
"""
from __future__ import annotations

import collections
import threading
import time
from collections.abc import Callable

import can

INTERFACE = "virtual"  # the config value (``[bus] interface``) that selects this bus

Sink = Callable[[can.Message, float], None]


class _Channel:
    """The endpoints open on one channel name and the lock every delivery on it holds."""

    __slots__ = ("name", "lock", "endpoints")

    def __init__(self, name: str):
        self.name = name
        self.lock = threading.Lock()
        self.endpoints: tuple[InProcessBus, ...] = ()


_channels: dict[str, _Channel] = {}
_channels_lock = threading.Lock()


def _compile_filters(filters) -> tuple | None:
    """python-can filter dicts as ``(can_id, can_mask, extended or None)`` tuples (None = all)."""
    if not filters:
        return None
    return tuple((f["can_id"], f["can_mask"], f.get("extended")) for f in filters)


def _accepts(rules: tuple, cid: int, ext: bool) -> bool:
    for can_id, mask, extended in rules:
        if (extended is None or extended == ext) and not (can_id ^ cid) & mask:
            return True
    return False


class InProcessBus(can.BusABC):
    """One endpoint on an in-process channel (see the module for the contract)."""

    def __init__(self, channel: str, can_filters=None):
        self._rx: collections.deque[can.Message] = collections.deque()
        self._rules: tuple | None = None
        self._sink: Sink | None = None
        self._sleeping = False
        self._closed = False
        super().__init__(channel=channel, can_filters=can_filters)
        self.channel = channel
        self.channel_info = f"in-process channel {channel!r}"
        with _channels_lock:  # joins last: a frame sent from now on is this endpoint's too
            chan = _channels.get(channel)
            if chan is None:
                chan = _channels[channel] = _Channel(channel)
            self._chan = chan
            self._lock = chan.lock
            self._ready = threading.Condition(chan.lock)
            with chan.lock:
                chan.endpoints += (self,)

    # --- python-can's BusABC ------------------------------------------------------------
    def _apply_filters(self, filters) -> None:
        self._rules = _compile_filters(filters)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self._deliver(msg, time.time())

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        rx = self._rx
        if rx:
            return rx.popleft(), True
        if self._closed:
            raise can.CanOperationError("Cannot operate on a closed bus")
        if timeout is not None and timeout <= 0:
            return None, True
        with self._lock:
            if not rx and not self._closed:
                self._sleeping = True
                try:
                    self._ready.wait(timeout)
                finally:
                    self._sleeping = False
        if rx:
            return rx.popleft(), True
        if self._closed:
            raise can.CanOperationError("Cannot operate on a closed bus")
        return None, True

    def shutdown(self) -> None:
        if not self._closed:
            chan = self._chan
            with _channels_lock:
                with chan.lock:
                    self._closed = True
                    chan.endpoints = tuple(e for e in chan.endpoints if e is not self)
                    self._ready.notify_all()
                    if not chan.endpoints and _channels.get(chan.name) is chan:
                        del _channels[chan.name]
        super().shutdown()

    # --- our own --------------------------------------------------------------------------
    def poll(self) -> can.Message | None:
        """The next frame for this endpoint, or None; never waits, takes no lock."""
        rx = self._rx
        return rx.popleft() if rx else None

    def send_stamped(self, msg: can.Message, timestamp: float) -> None:
        """``send`` with the receivers' timestamp given (when the frame went on a wire)."""
        self._deliver(msg, timestamp)

    def redirect(self, sink: Sink | None) -> None:
        """Hand every frame for this endpoint to ``sink(msg, timestamp)`` instead of queueing it
        (None: queue again). The frames queued so far go to ``sink`` first, in order. ``sink``
        runs in the sender's thread under the channel's lock and gets the *sender's* message:
        it must copy what it keeps and not send on this channel."""
        with self._lock:
            if sink is not None:
                rx = self._rx
                while rx:
                    m = rx.popleft()
                    sink(m, m.timestamp)
            self._sink = sink

    def _deliver(self, msg: can.Message, ts: float) -> None:
        if self._closed:
            raise can.CanOperationError("Cannot operate on a closed bus")
        cid, ext, rtr, err, dlc = (msg.arbitration_id, msg.is_extended_id, msg.is_remote_frame,
                                   msg.is_error_frame, msg.dlc)
        data, fd, brs, esi = msg.data, msg.is_fd, msg.bitrate_switch, msg.error_state_indicator
        name = self._chan.name
        message = can.Message
        with self._lock:
            for ep in self._chan.endpoints:
                if ep is self:
                    continue
                rules = ep._rules
                if rules is not None and not _accepts(rules, cid, ext):
                    continue
                sink = ep._sink
                if sink is not None:
                    sink(msg, ts)
                    continue
                ep._rx.append(message(
                    timestamp=ts, arbitration_id=cid, is_extended_id=ext, is_remote_frame=rtr,
                    is_error_frame=err, channel=name, dlc=dlc, data=bytearray(data), is_fd=fd,
                    is_rx=True, bitrate_switch=brs, error_state_indicator=esi))
                if ep._sleeping:
                    ep._sleeping = False
                    ep._ready.notify()


def open_can(interface: str, channel: str, **kwargs) -> can.BusABC:
    """The bus for ``(interface, channel)``: :class:`InProcessBus` for ``"virtual"`` (only
    ``can_filters`` applies there), otherwise python-can's ``can.Bus`` with ``kwargs``."""
    if interface == INTERFACE:
        return InProcessBus(channel, can_filters=kwargs.get("can_filters"))
    return can.Bus(interface=interface, channel=channel, **kwargs)
