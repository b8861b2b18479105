"""Smoke tests of the real SocketCAN stack on vcan0: the facts the drive-layer HIL tests build on.

They prove that python-can's socketcan Bus talks over the kernel's vcan0 between processes,
that receive filters are applied by the kernel, that a tbf qdisc produces ENOBUFS (and that a
retry loop gets every frame through, in order), and that SIGKILL of a process holding a bus,
even with a kernel (BCM) cyclic task running, leaves vcan0 usable and silent.
"""
from __future__ import annotations

import errno
import os
import socket
import struct
import subprocess
import sys
import time
from pathlib import Path

import can

REPO_ROOT = Path(__file__).resolve().parents[2]
# <asm-generic/socket.h>; the socket module has no names for them
SO_SNDBUFFORCE, SO_RCVBUFFORCE = 32, 33

ECHO = """
    bus = open_bus(can_filters=[{"can_id": 0x101, "can_mask": 0x7FF, "extended": False}])
    ready()
    while True:
        msg = bus.recv(timeout=30)
        if msg is None or msg.data == b"quit":
            break
        bus.send(can.Message(arbitration_id=0x102, is_extended_id=False,
                             data=bytes(b ^ 0xFF for b in msg.data)))
    bus.shutdown()
"""


def test_frames_cross_between_processes(socketcan, open_bus, snippet, recv_until):
    bus = open_bus(can_filters=[{"can_id": 0x102, "can_mask": 0x7FF, "extended": False}])
    echo = snippet(ECHO)
    sent = [bytes([i, i >> 1, 0x5A, 0, 0, 0, 0, i]) for i in range(64)]
    got = []
    for data in sent:
        bus.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=data))
        reply = recv_until(bus, lambda m: True, timeout=10)
        assert reply, f"no echo for {data.hex()}; echo output:\n{echo.output}"
        got.append(reply[0])
    bus.send(can.Message(arbitration_id=0x101, is_extended_id=False, data=b"quit"))
    assert echo.wait(30) == 0, echo.output
    assert [m.arbitration_id for m in got] == [0x102] * len(sent)
    assert [bytes(m.data) for m in got] == [bytes(b ^ 0xFF for b in d) for d in sent]
    assert all(m.channel == socketcan.channel and not m.is_extended_id for m in got)


def test_kernel_receive_filters(open_bus, recv_until):
    flt = [{"can_id": 0x180, "can_mask": 0x7F0, "extended": False}]
    rx = open_bus(can_filters=flt)
    tx = open_bus()
    # The kernel holds the filter: read it back from the socket (struct can_filter: id, mask).
    raw = rx.socket.getsockopt(socket.SOL_CAN_RAW, socket.CAN_RAW_FILTER, 64)
    ids_masks = [struct.unpack_from("=II", raw, i) for i in range(0, len(raw), 8)]
    assert len(ids_masks) == 1
    can_id, mask = ids_masks[0]
    assert can_id & socket.CAN_SFF_MASK == 0x180 and mask & socket.CAN_SFF_MASK == 0x7F0
    assert mask & socket.CAN_EFF_FLAG, "a standard-ID filter must reject extended frames"

    frames = [(0x17F, False), (0x180, False), (0x185, True), (0x185, False), (0x190, False),
              (0x280, False), (0x18A, False), (0x18F, False)]
    for arb_id, ext in frames:
        tx.send(can.Message(arbitration_id=arb_id, is_extended_id=ext, data=[arb_id & 0xFF]))
    got = recv_until(rx, lambda m: m.arbitration_id == 0x18F, timeout=10)
    assert [(m.arbitration_id, m.is_extended_id) for m in got] == \
        [(0x180, False), (0x185, False), (0x18A, False), (0x18F, False)]
    assert rx.recv(timeout=0.2) is None


def _big_buffer(sock: socket.socket, force: int, plain: int, size: int) -> int:
    """Ask for ``size`` bytes of socket buffer past rmem/wmem_max (root: the FORCE option), else
    as much as the plain option gives; returns what the kernel reports."""
    try:
        sock.setsockopt(socket.SOL_SOCKET, force, size)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, plain, size)
    return sock.getsockopt(socket.SOL_SOCKET, plain)


def test_enobufs_under_tbf_and_retry_delivers_all(open_bus, netctl, send_retrying):
    """A full tbf queue makes send() raise CanOperationError(errno 105) at once; retrying on
    ENOBUFS delivers every frame, in order, through the same qdisc.

    No timing is assumed: the sender runs alone (no reader thread taking turns with it under
    the GIL, which in UML made it slower than the qdisc's drain on one CI day), the queue is
    full when part 2 starts, and the receiver reads afterwards from its own large buffer (on
    vcan the kernel loops a frame back to local sockets once the qdisc has taken it)."""
    n = 400
    rx = open_bus(can_filters=[{"can_id": 0x321, "can_mask": 0x7FF, "extended": False}])
    rcvbuf = _big_buffer(rx.socket, SO_RCVBUFFORCE, socket.SO_RCVBUF, 8 << 20)
    tx = open_bus()
    # a send buffer far above the qdisc's limit: a full queue must answer ENOBUFS, not make
    # send() wait for buffer space (on a slow day in UML the socket buffer filled first)
    _big_buffer(tx.socket, SO_SNDBUFFORCE, socket.SO_SNDBUF, 4 << 20)
    # 20 kbit/s: a classic frame (16 bytes to the qdisc) leaves every 6.4 ms
    with netctl.tbf(rate="20kbit", burst="1kb", limit="1kb") as qdisc:
        assert qdisc.startswith("qdisc tbf"), qdisc
        # 1) A burst with no pause overruns 1 kB of queue (64 classic frames).
        err = None
        for i in range(20_000):
            try:
                tx.send(can.Message(arbitration_id=0x320, is_extended_id=False,
                                    data=i.to_bytes(4, "little")), timeout=1.0)
            except can.CanOperationError as exc:
                err = exc
                break
        assert err is not None, "20 000 back-to-back frames never filled the tbf queue"
        assert err.error_code == errno.ENOBUFS == 105, repr(err)
        assert i >= 16, f"ENOBUFS after only {i} frames: the queue is smaller than configured"

        # 2) From that full queue, the same load with retry-on-ENOBUFS goes out complete.
        retries = 0
        deadline = time.monotonic() + 30 + n * 0.0064 * 2
        for k in range(n):
            msg = can.Message(arbitration_id=0x321, is_extended_id=False,
                              data=k.to_bytes(4, "little"))
            retries += send_retrying(tx, msg, deadline)
    received: list[int] = []
    while len(received) < n:
        msg = rx.recv(timeout=10)
        if msg is None:
            break
        received.append(int.from_bytes(msg.data, "little"))
    assert received == list(range(n)), \
        (len(received), received[:5], received[-5:], f"rcvbuf {rcvbuf}")
    assert retries > 0, "the retry loop was never exercised"


HOLDER = """
    import time
    bus = open_bus()
    # A kernel-side cyclic task (BCM) and user-space sends, both from this process.
    task = bus.send_periodic(can.Message(arbitration_id=0x3A1, is_extended_id=False,
                                         data=b"bcm"), 0.005)
    ready()
    k = 0
    while True:
        bus.send(can.Message(arbitration_id=0x3A0, is_extended_id=False,
                             data=k.to_bytes(4, "little")))
        k += 1
        time.sleep(0.004)
"""


def test_kill9_of_a_bus_holder_leaves_vcan0_usable(socketcan, open_bus, snippet, netctl,
                                                   recv_until):
    watch = open_bus(can_filters=[{"can_id": 0x3A0, "can_mask": 0x7FE, "extended": False}])
    holder = snippet(HOLDER)
    seen = recv_until(watch, lambda m: False, timeout=1.0)
    ids = {m.arbitration_id for m in seen}
    assert ids == {0x3A0, 0x3A1}, f"holder frames not seen ({ids}); output:\n{holder.output}"

    holder.kill9()
    # Whatever was in flight drains; then silence: the BCM task died with the socket.
    time.sleep(0.05)
    while watch.recv(timeout=0) is not None:
        pass
    assert recv_until(watch, lambda m: False, timeout=0.5) == []

    assert netctl.is_up(socketcan.channel)
    a = open_bus(receive_own_messages=False)
    b = open_bus(can_filters=[{"can_id": 0x3B0, "can_mask": 0x7FF, "extended": False}])
    for k in range(10):
        a.send(can.Message(arbitration_id=0x3B0, is_extended_id=False, data=[k]))
    got = recv_until(b, lambda m: m.data[0] == 9, timeout=10)
    assert [m.data[0] for m in got] == list(range(10))


def test_private_vcan_is_isolated(private_vcan, open_bus, socketcan, recv_until):
    mine = open_bus(channel=private_vcan.channel)
    other = open_bus()
    other.send(can.Message(arbitration_id=0x111, is_extended_id=False, data=[1]))
    sender = private_vcan.bus()
    try:
        sender.send(can.Message(arbitration_id=0x222, is_extended_id=False, data=[2]))
    finally:
        sender.shutdown()
    got = recv_until(mine, lambda m: m.arbitration_id == 0x222, timeout=5)
    assert [m.arbitration_id for m in got] == [0x222]
    assert private_vcan.channel != socketcan.channel


def test_without_vcan_the_tests_fail_and_say_how_to_run(tmp_path):
    """On a channel that does not exist the harness fails (not skips) and names scripts/hil."""
    env = dict(os.environ, MOLDCLEAN_HIL_CHANNEL="vcan-missing9")
    proc = subprocess.run(
        [sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", "-m", "hil",
         f"{__file__}::test_kernel_receive_filters", "--rootdir", str(REPO_ROOT)],
        cwd=REPO_ROOT, env=env, capture_output=True, text=True, timeout=120)
    out = proc.stdout + proc.stderr
    assert proc.returncode == 1, out
    assert "1 error" in out and "skipped" not in out, out
    assert "scripts/hil" in out and "vcan-missing9" in out, out
