"""Direct, non-blocking I/O on a python-can ``SocketcanBus``'s raw socket, for the cycle thread.

The cycle thread (:mod:`drivers.cycle.cycler`) talks to the bus's raw socket itself: one
non-blocking ``send`` of a prebuilt 16-byte frame per CAN frame and one non-blocking ``recvmsg`` per
received frame, parsed by python-can's own ``capture_message``
(same timestamps and flags). python-can's ``send``/``recv`` add a ``select`` and clock reads per
frame, which is half of the syscalls of a cycle (each costs ≈ 20 µs in UML). Errors map exactly
as python-can maps them: ENOBUFS → ``CanOperationError(error_code=ENOBUFS)`` (retried within
the cycle), a full socket buffer → "Transmit buffer full" (``error_code`` None, a send failure).
"""
from __future__ import annotations

import errno
import socket

import can


class SocketcanIO:
    """Direct, non-blocking I/O on a python-can ``SocketcanBus``'s bound raw socket (classic
    frames only), for the cycle thread. The socket is switched to non-blocking for the cycle
    thread's lifetime; python-can's own send/recv still work on it (they select first)."""

    def __init__(self, bus: can.BusABC):
        from can.interfaces.socketcan.socketcan import build_can_frame, capture_message

        self.bus = bus
        self.sock: socket.socket = bus.socket
        self.build = build_can_frame
        self._capture = capture_message
        self._was_blocking = self.sock.getblocking()
        self.sock.setblocking(False)
        self._send = self.sock.send

    @staticmethod
    def usable(bus: can.BusABC) -> bool:
        try:
            from can.interfaces.socketcan.socketcan import SocketcanBus
        except ImportError:  # pragma: no cover - python-can without socketcan support
            return False
        return (type(bus) is SocketcanBus and isinstance(getattr(bus, "socket", None), socket.socket)
                and bool(getattr(bus, "channel", "")) and not getattr(bus, "fd", False))

    def send(self, frame) -> None:
        """Send one prebuilt frame (bytes/bytearray from :attr:`build`) at once."""
        try:
            self._send(frame)
        except BlockingIOError:
            raise can.CanOperationError("Transmit buffer full") from None
        except OSError as error:
            raise can.CanOperationError(f"Failed to transmit: {error.strerror}", error.errno) from error

    def recv_internal(self, timeout: float) -> tuple[can.Message | None, bool]:
        """The next pending frame or None (never waits; ``timeout`` is ignored)."""
        try:
            msg = self._capture(self.sock, False)
        except can.CanOperationError as error:
            if error.error_code in (errno.EAGAIN, errno.EWOULDBLOCK):
                return None, True
            raise
        if msg is not None and not msg.channel:
            msg.channel = self.bus.channel
        return msg, True

    def close(self) -> None:
        try:
            self.sock.setblocking(self._was_blocking)
        except OSError:
            pass
