"""Which I/O the cycle thread gets on a bus: the one place that chooses among the paths.

=================  ==========================================================================
path               what it is
=================  ==========================================================================
``raw``            a python-can SocketCAN bus: the bus's socket directly (prebuilt can_frames,
                   :class:`~drivers.transport.socketcan_io.SocketcanIO`; the native core on its fd)
``wire``           the in-process bus or a ``native_wire`` bus with the native core: the
                   core's rings and their bridge thread (:class:`~drivers.wire.Wire`)
``in-process``     the in-process bus without the core: its own ``send`` and ``poll``
                   (:class:`~drivers.transport.virtual_io.InProcessBus`)
``python-can``     any other python-can bus (PCAN, Kvaser, python-can's own ``virtual``, a
                   wrapper): its public ``send`` and ``recv(0)``
=================  ==========================================================================

Every path sends what :attr:`CycleIO.frame_of` makes of a ``can.Message`` (the message itself,
or its can_frame on ``raw`` and ``wire``) and receives with :attr:`CycleIO.poll` (the next
frame or None, never waiting).
"""
from __future__ import annotations

import ctypes
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import can

from .. import native
from .socketcan_io import SocketcanIO
from .virtual_io import InProcessBus
from .wire import Wire, WireIO, wire_usable


def _same(msg: can.Message) -> can.Message:
    return msg


@dataclass
class CycleIO:
    """The cycle thread's send/receive on one bus (see the module)."""

    path: str
    #: sends one transmit frame of this path: what ``frame_of`` made of a ``can.Message`` (the
    #: message itself, or a can_frame's bytes on the raw socket and the wire); ``Any`` because
    #: the pairing is the path's, not a type's
    send: Callable[[Any], None]
    poll: Callable[[], can.Message | None]
    frame_of: Callable[[can.Message], Any] = _same
    raw_io: SocketcanIO | None = None
    wire: Wire | None = None
    core_mode: int = 0  # the native core's transport (0: none)
    core_fd: int = -1

    @property
    def frames(self) -> bool:
        """Transmit frames are can_frames (data at offset 8), not ``can.Message`` s."""
        return self.raw_io is not None or self.wire is not None

    def close(self, timeout: float) -> None:
        """After the cycle thread has ended: stop the wire's bridge or release the socket."""
        if self.wire is not None:
            self.wire.close(timeout)
        elif self.raw_io is not None:
            self.raw_io.close()


def cycle_io(bus: can.BusABC, lib: ctypes.CDLL | None, cycle_s: float) -> CycleIO:
    """The :class:`CycleIO` for ``bus`` (``lib``: the native core's library, or None)."""
    if SocketcanIO.usable(bus):
        io = SocketcanIO(bus)
        return CycleIO("raw", io.send, io.poll, io.build, raw_io=io,
                       core_mode=native.C.MODE_RAW, core_fd=io.fileno())
    if lib is not None and wire_usable(bus):
        wire = Wire(bus, lib, cycle_s)
        wio = WireIO(wire)
        return CycleIO("wire", wio.send, wio.poll, wio.build, wire=wire,
                       core_mode=native.C.MODE_WIRE)
    if type(bus) is InProcessBus:
        return CycleIO("in-process", bus.send, bus.poll)
    recv = bus.recv
    return CycleIO("python-can", bus.send, lambda: recv(0.0))
