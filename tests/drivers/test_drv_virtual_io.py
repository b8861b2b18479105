"""The in-process bus (drivers.transport.virtual_io): its contract, and which I/O path each bus gets."""
from __future__ import annotations

import threading
import time
import uuid

import can
import pytest
from drv_support import SIM_SYNC_LOSS_PERIODS, make_config, ramp

from drivers.lifecycle import open_bus
from drivers.sim import SimulatedDrives
from drivers.system import DriveSystem
from drivers.transport import virtual_io
from drivers.transport.cycle_io import cycle_io
from drivers.transport.virtual_io import InProcessBus, open_can


def fields(m: can.Message) -> tuple:
    return (m.arbitration_id, m.is_extended_id, m.is_remote_frame, m.is_error_frame, m.dlc,
            bytes(m.data), m.channel, m.is_rx, m.is_fd)


def channel() -> str:
    return f"vio-{uuid.uuid4().hex[:8]}"


@pytest.fixture
def buses():
    opened: list[can.BusABC] = []

    def make(ch: str, **kw) -> InProcessBus:
        bus = open_can("virtual", ch, **kw)
        opened.append(bus)
        return bus

    yield make
    for bus in opened:
        bus.shutdown()


def test_every_other_endpoint_gets_its_own_copy_in_order(buses):
    ch = channel()
    a, b, c = buses(ch), buses(ch), buses(ch)
    other = buses(channel())
    assert type(a) is InProcessBus and type(open_bus("virtual", ch)) is InProcessBus
    msg = can.Message(arbitration_id=0x201, data=bytearray(b"\x0f\x00\x01\x02\x03\x04"),
                      is_extended_id=False)
    t0 = time.time()
    for first in range(3):
        msg.data[0] = first
        a.send(msg)
    msg.data[0] = 0xFF  # the cycle thread rewrites its frames in place: receivers keep theirs
    got_b = [b.recv(1) for _ in range(3)]
    got_c = [c.recv(1) for _ in range(3)]
    assert [m.data[0] for m in got_b] == [0, 1, 2] == [m.data[0] for m in got_c]
    assert fields(got_b[0]) == (0x201, False, False, False, 6, b"\x00\x00\x01\x02\x03\x04", ch, True, False)
    assert all(x is not y for x, y in zip(got_b, got_c))
    assert t0 <= got_b[0].timestamp <= time.time()
    assert a.poll() is None and other.poll() is None  # never the sender, never another channel
    ext = can.Message(arbitration_id=0x1ABCDE, is_extended_id=True, is_remote_frame=True, dlc=2)
    b.send(ext)
    assert fields(a.recv(0)) == (0x1ABCDE, True, True, False, 2, b"", ch, True, False)


def test_all_receivers_see_concurrent_senders_in_one_order(buses):
    ch = channel()
    senders = [buses(ch) for _ in range(3)]
    r1, r2 = buses(ch), buses(ch)

    def blast(bus, base):
        for i in range(300):
            bus.send(can.Message(arbitration_id=base + i % 64, data=bytes([i % 256]),
                                 is_extended_id=False))

    threads = [threading.Thread(target=blast, args=(s, 0x100 * (k + 1))) for k, s in enumerate(senders)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    seq1 = [(m.arbitration_id, bytes(m.data)) for m in iter(r1.poll, None)]
    seq2 = [(m.arbitration_id, bytes(m.data)) for m in iter(r2.poll, None)]
    assert len(seq1) == 900 and seq1 == seq2


def test_recv_sleeps_until_a_frame_or_the_timeout(buses):
    ch = channel()
    a, b = buses(ch), buses(ch)
    t0 = time.monotonic()
    assert b.recv(0.05) is None and time.monotonic() - t0 >= 0.045
    timer = threading.Timer(0.05, a.send, (can.Message(arbitration_id=0x80, data=b"",
                                                       is_extended_id=False),))
    t0 = time.monotonic()
    timer.start()
    got = b.recv(5)
    timer.join()
    assert got is not None and got.arbitration_id == 0x80 and time.monotonic() - t0 < 2


def test_shutdown_wakes_a_waiting_receiver_and_closes_the_endpoint(buses):
    ch = channel()
    a = buses(ch)
    b = InProcessBus(ch)
    got: list = []

    def receive():
        try:
            got.append(b.recv(10))
        except can.CanOperationError as exc:
            got.append(exc)

    t = threading.Thread(target=receive)
    t.start()
    time.sleep(0.05)
    t0 = time.monotonic()
    b.shutdown()
    t.join(5)
    assert "closed" in str(got[0]) and time.monotonic() - t0 < 2
    a.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))  # b is gone
    with pytest.raises(can.CanOperationError, match="closed"):
        b.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))


def test_a_channel_is_forgotten_with_its_last_endpoint():
    ch = channel()
    a, b = InProcessBus(ch), InProcessBus(ch)
    a.shutdown()
    assert ch in virtual_io._channels
    b.shutdown()
    assert ch not in virtual_io._channels


def test_filters_reject_frames_before_they_are_queued(buses):
    ch = channel()
    a = buses(ch)
    only_sync = buses(ch, can_filters=[{"can_id": 0x80, "can_mask": 0x7FF, "extended": False}])
    for cid, ext in ((0x181, False), (0x80, True), (0x80, False)):
        a.send(can.Message(arbitration_id=cid, data=b"", is_extended_id=ext))
    got = only_sync.poll()
    assert (got.arbitration_id, got.is_extended_id) == (0x80, False) and only_sync.poll() is None
    only_sync.set_filters(None)
    a.send(can.Message(arbitration_id=0x181, data=b"", is_extended_id=False))
    assert only_sync.recv(0).arbitration_id == 0x181


def test_redirect_hands_queued_then_new_frames_to_the_sink(buses):
    ch = channel()
    a, b = buses(ch), buses(ch)
    for i in range(3):
        a.send(can.Message(arbitration_id=0x181 + i, data=b"", is_extended_id=False))
    seen: list[tuple[int, float]] = []
    b.redirect(lambda m, ts: seen.append((m.arbitration_id, ts)))
    a.send_stamped(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False), 12.5)
    assert [cid for cid, _ in seen] == [0x181, 0x182, 0x183, 0x80] and seen[-1][1] == 12.5
    assert b.poll() is None
    b.redirect(None)
    a.send(can.Message(arbitration_id=0x80, data=b"", is_extended_id=False))
    assert len(seen) == 4 and b.poll().arbitration_id == 0x80


def test_the_path_each_bus_gets():
    ch = channel()
    own = InProcessBus(ch)
    theirs = can.Bus(interface="virtual", channel=ch)
    try:
        io = cycle_io(own, None, 0.004)
        assert io.path == "in-process" and not io.frames
        assert cycle_io(theirs, None, 0.004).path == "python-can"
    finally:
        own.shutdown()
        theirs.shutdown()


def test_python_cans_own_virtual_bus_still_drives_the_simulated_drives():
    ch = channel()
    cfg = make_config("virtual", ch)
    host = can.Bus(interface="virtual", channel=ch)
    drives = can.Bus(interface="virtual", channel=ch)
    try:
        with SimulatedDrives(drives, (1, 2, 3, 4), sync_loss_periods=SIM_SYNC_LOSS_PERIODS), \
                DriveSystem(cfg, bus=host) as ds:
            assert ds.cycler.io.path == "python-can"
            ds.commission(timeout_s=5.0)
            ds.enable()
            h = ds.start_stream(ramp(ds.actual_positions(), [5, 5, 5, 5], 40))
            assert h.wait(10).reason == "completed"
    finally:
        host.shutdown()
        drives.shutdown()


def test_the_host_cycle_and_the_simulator_both_open_the_in_process_bus():
    from drivers import native

    cfg = make_config("virtual", channel())
    with SimulatedDrives((cfg.interface, cfg.channel), (1, 2, 3, 4),
                         sync_loss_periods=SIM_SYNC_LOSS_PERIODS) as sim, DriveSystem(cfg) as ds:
        assert type(sim.bus) is InProcessBus and type(ds.cycler.bus) is InProcessBus
        assert ds.cycler.io.path == ("wire" if native.load() is not None else "in-process")
        ds.commission(timeout_s=5.0)
        assert sim.frames_in > 0
