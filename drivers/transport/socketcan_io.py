"""Direct, non-blocking I/O on a python-can ``SocketcanBus``'s raw socket, for the cycle thread.

The cycle thread (:mod:`drivers.cycle.cycler`) talks to the bus's raw socket itself, through the
bus's public ``fileno()``: one ``send`` of a prebuilt 16-byte ``can_frame``
(:func:`drivers.wire.build_frame`) per CAN frame and one ``recvmsg`` per received frame, both
with ``MSG_DONTWAIT`` (the socket itself stays as python-can set it). python-can's
``send``/``recv`` add a ``select`` and clock reads per frame, which is half of the syscalls of a
cycle (each costs ≈ 20 µs in UML). A received frame becomes the ``can.Message`` python-can's
``recv`` makes of it: the kernel's receive time (``SO_TIMESTAMPNS``), the EFF/RTR/ERR flags,
``is_rx`` False for a frame this host sent (``MSG_DONTROUTE``), the bus's channel. Errors map
exactly as python-can maps them: ENOBUFS → ``CanOperationError(error_code=ENOBUFS)`` (retried
within the cycle), a full socket buffer → "Transmit buffer full" (``error_code`` None, a send
failure).
"""
from __future__ import annotations

import socket
import struct
import time

import can

from .wire import EFF, ERR, RTR, build_frame

SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)  # Linux <asm-generic/socket.h>
_HEADER = struct.Struct("=IBBBB")  # can_id, len, flags, __res0, len8_dlc
_TIMESPEC = struct.Struct("@ll")
_ANC_SIZE = socket.CMSG_SPACE(_TIMESPEC.size)
_MTU = 72  # CANFD_MTU: a longer frame than asked for is still read whole
_DONTWAIT = socket.MSG_DONTWAIT


def parse_frame(frame: bytes, ancillary: list, flags: int, channel) -> can.Message:
    """A classic ``can_frame`` read from a raw socket (with its ancillary data and message
    flags) as the ``can.Message`` python-can's SocketCAN ``recv`` returns for it."""
    cid, length, _fd_flags, _res, len8_dlc = _HEADER.unpack_from(frame)
    dlc = len8_dlc if length == 8 and 8 < len8_dlc <= 15 else length
    ts = None
    for level, kind, data in ancillary:
        if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS:
            sec, nsec = _TIMESPEC.unpack_from(data)
            ts = sec + nsec * 1e-9
    ext = bool(cid & EFF)
    return can.Message(
        timestamp=time.time() if ts is None else ts, channel=channel,
        arbitration_id=cid & (0x1FFFFFFF if ext else 0x7FF), is_extended_id=ext,
        is_remote_frame=bool(cid & RTR), is_error_frame=bool(cid & ERR), is_fd=False,
        is_rx=not flags & socket.MSG_DONTROUTE, dlc=dlc, data=frame[8:8 + length])


class SocketcanIO:
    """Direct, non-blocking I/O on a python-can ``SocketcanBus`` (classic frames only), for the
    cycle thread, on a handle of its own (a ``dup`` of ``bus.fileno()``) to the bus's socket;
    python-can's own send/recv keep working on the bus."""

    def __init__(self, bus: can.BusABC):
        self.bus = bus
        self.sock = socket.fromfd(bus.fileno(), socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
        self.sock.setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)  # as python-can sets it
        self.build = build_frame
        self._send = self.sock.send
        self._recvmsg = self.sock.recvmsg
        self._channel = getattr(bus, "channel", None)

    @staticmethod
    def usable(bus: can.BusABC) -> bool:
        try:
            from can.interfaces.socketcan import SocketcanBus
        except ImportError:  # pragma: no cover - python-can without socketcan support
            return False
        return type(bus) is SocketcanBus and bus.protocol is can.CanProtocol.CAN_20

    def fileno(self) -> int:
        """The cycle thread's handle on the socket (what the native core writes and reads)."""
        return self.sock.fileno()

    def send(self, frame) -> None:
        """Send one prebuilt frame (bytes/bytearray from :attr:`build`) at once."""
        try:
            self._send(frame, _DONTWAIT)
        except BlockingIOError:
            raise can.CanOperationError("Transmit buffer full") from None
        except OSError as error:
            raise can.CanOperationError(f"Failed to transmit: {error.strerror}", error.errno) from error

    def poll(self) -> can.Message | None:
        """The next pending frame or None (never waits)."""
        try:
            frame, ancillary, flags, _addr = self._recvmsg(_MTU, _ANC_SIZE, _DONTWAIT)
        except BlockingIOError:
            return None
        except OSError as error:
            raise can.CanOperationError(f"Error receiving: {error.strerror}", error.errno) from error
        return parse_frame(frame, ancillary, flags, self._channel)

    def close(self) -> None:
        self.sock.close()
