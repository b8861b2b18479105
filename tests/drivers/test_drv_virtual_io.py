"""VirtualIO delivers what python-can's VirtualBus.send delivers, without deepcopy."""
from __future__ import annotations

import uuid

import can
import pytest

from drivers.transport.virtual_io import VirtualIO


def fields(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.dlc,
            bytes(m.data), m.channel, m.is_rx, m.is_fd)


def test_same_frames_as_virtual_bus_send_and_a_copy_each():
    ch = f"vio-{uuid.uuid4().hex[:8]}"
    a, b, c = (can.Bus(interface="virtual", channel=ch) for _ in range(3))
    try:
        assert VirtualIO.usable(a)
        io = VirtualIO(a)
        msg = can.Message(arbitration_id=0x201, data=bytearray(b"\x0f\x00\x01\x02\x03\x04"),
                          is_extended_id=False)
        a.send(msg)
        want_b, want_c = b.recv(1), c.recv(1)
        io.send(msg)
        msg.data[0] = 0xFF  # the cycle thread rewrites its frames in place: receivers keep theirs
        got_b, got_c = b.recv(1), c.recv(1)
        assert fields(got_b) == fields(want_b) and fields(got_c) == fields(want_c)
        assert got_b is not got_c and got_b.data[0] == 0x0F
        assert abs(got_b.timestamp - want_b.timestamp) < 5
        assert io.recv_internal(0) == (None, False)  # not echoed to the sender
        b.send(msg)
        got, filtered = io.recv_internal(0)
        assert fields(got) == fields(a.recv(0) or got) and got.data[0] == 0xFF and not filtered
    finally:
        for bus in (a, b, c):
            bus.shutdown()


def test_full_receiver_and_closed_bus_are_send_failures():
    ch = f"vio-{uuid.uuid4().hex[:8]}"
    a = can.Bus(interface="virtual", channel=ch)
    b = can.Bus(interface="virtual", channel=ch, rx_queue_size=1)
    try:
        io = VirtualIO(a)
        msg = can.Message(arbitration_id=0x80, data=b"", is_extended_id=False)
        io.send(msg)
        with pytest.raises(can.CanOperationError, match="one or more recipients"):
            io.send(msg)
        a.shutdown()
        with pytest.raises(can.CanOperationError, match="closed"):
            io.send(msg)
    finally:
        a.shutdown()
        b.shutdown()


def test_only_python_cans_own_virtual_bus_is_usable():
    from can.interfaces.virtual import VirtualBus

    class Wrapped(VirtualBus):  # a subclass may override send/recv: left to python-can
        pass

    bus = Wrapped(channel=f"vio-{uuid.uuid4().hex[:8]}")
    try:
        assert not VirtualIO.usable(bus)
    finally:
        bus.shutdown()
