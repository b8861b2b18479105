"""drivers.scan: what a bus scan reads from simulated drives, by SDO only, and what it changes
(nothing: no NMT, no SYNC, no host heartbeat)."""
from __future__ import annotations

import can
import pytest
from polling import until

from drivers.protocol import codec
from drivers.scan import BusProbe, mode_names, read_node, scan
from drivers.sim import SimulatedDrives
from drivers.transport.virtual_io import open_can


def wait_heard(probe: BusProbe, nodes, timeout: float = 10.0) -> None:
    """Until every node's heartbeat (not only its boot-up) was received."""
    def heard_all() -> bool:
        heard = probe.heard()
        return all(any(s != codec.NmtState.BOOTUP for _, s in heard.get(n, ())) for n in nodes)

    until(heard_all, timeout, f"heartbeats of {nodes} heard", every_s=0.01)


@pytest.fixture
def bus(can_channel):
    interface, channel = can_channel
    b = open_can(interface, channel)
    yield b
    b.shutdown()


def test_scan_reads_every_drive(can_channel, bus):
    with SimulatedDrives(can_channel, (1, 2, 3)) as sim, BusProbe(bus) as probe:
        wait_heard(probe, (1, 2, 3))
        reports = scan(probe, expected=(1, 2, 3, 4), listen_s=0)
        assert [r.node_id for r in reports] == [1, 2, 3, 4]
        for r in reports[:3]:
            assert r.answered and r.heard
            assert r.nmt_state == codec.NmtState.PRE_OPERATIONAL
            assert r.device_type == 0x00020192
            assert r.supported_modes == 0xE1 and mode_names(0xE1) == ("pp", "hm", "ip", "csp")
            assert r.error_register == 0
            assert r.heartbeat_period_ms is None or r.heartbeat_period_ms > 0
        missing = reports[3]
        assert not missing.answered and not missing.heard and missing.heartbeats == 0
        assert missing.problems == ("no SDO answer",)
        # a scan is passive: the drives stayed pre-operational and saw no SYNC
        assert all(sim.node(n).nmt == codec.NmtState.PRE_OPERATIONAL for n in (1, 2, 3))
        assert all(sim.node(n).sync_count == 0 for n in (1, 2, 3))


def test_an_aborted_object_is_reported_not_fatal(can_channel, bus):
    with SimulatedDrives(can_channel, (5,)) as sim, BusProbe(bus) as probe:
        sim.node(5).od.pop((0x6502, 0))
        wait_heard(probe, (5,))
        r = read_node(probe.sdo, 5, probe.heard()[5])
        assert r.answered and r.device_type == 0x00020192 and r.supported_modes is None
        assert any(p.startswith("0x6502:00 aborted 0x06020000") for p in r.problems)


def test_error_register_and_history(can_channel, bus):
    with SimulatedDrives(can_channel, (2,)) as sim, BusProbe(bus) as probe:
        wait_heard(probe, (2,))
        sim.raise_emcy(2, 0x8611)
        until(lambda: sim.node(2).od[(0x1001, 0)][1], 5, "the error register set", every_s=0.01)
        r = read_node(probe.sdo, 2, probe.heard()[2])
        assert r.error_register is not None and r.error_register & 0x01
        if (0x1003, 0) in sim.node(2).od:  # the pre-defined error field, where the drive has it
            assert r.error_history and r.error_history[0] & 0xFFFF == 0x8611


def test_a_stopped_node_is_heard_but_silent(can_channel, bus):
    with SimulatedDrives(can_channel, (3,)), BusProbe(bus) as probe:
        wait_heard(probe, (3,))
        bus.send(can.Message(arbitration_id=codec.NMT_ID, is_extended_id=False,
                             data=codec.encode_nmt(codec.NmtCommand.STOP, 3)))
        until(lambda: probe.heard()[3][-1][1] == codec.NmtState.STOPPED, 5,
              "node 3 heard as stopped", every_s=0.01)
        r = read_node(probe.sdo, 3, probe.heard()[3])
        assert r.nmt_state == codec.NmtState.STOPPED and not r.answered
        assert "NMT stopped" in r.problems[0]


def test_probe_owns_and_closes_its_bus(can_channel):
    probe = BusProbe.open_channel(*can_channel)
    probe.close()
    assert not probe._thread.is_alive()
