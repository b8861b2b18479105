"""Drive conformance: the simulated CiA 402 drive against an independent CANopen master.

The master is the ``canopen`` package (not our code), loading the drive's shipped EDS
(drivers/sim/moldclean-sim.eds). The drives run as their own process (``moldclean drives-sim``)
on a vcan interface of the test's own. Every wait is on frames (boot-up, heartbeat, SDO answer,
TPDO reception, EMCY), never on a sleep.

Known canopen 2.4 pitfalls handled here: ``nmt.wait_for_bootup`` / ``wait_for_heartbeat`` and
``TPDO.wait_for_reception`` wait for the *next* frame after the call, so a frame that arrives
between the request and the call is missed and the wait runs into its time-out: the tests
register a callback first and wait on what it recorded. A heartbeat right after an NMT command
may still carry the old state. canopen has no heartbeat *consumer* time-out: the master's own
heartbeat is a periodic frame, the drive's reaction is watched as an EMCY.
``pdo.read()`` needs every mapped object in the EDS. ``BaseNode402`` is not used (its 0.4 s
per-step time-outs are wall-clock windows).
"""
from __future__ import annotations

import struct
import threading

import numpy as np
import pytest

canopen = pytest.importorskip("canopen", reason="the canopen package is a dev dependency")

from canopen.sdo.exceptions import SdoAbortedError  # noqa: E402

from drivers.protocol.cia402 import State  # noqa: E402
from drivers.sim.control import SimControl, reply_filters  # noqa: E402
from drivers.sim.eds import EDS_PATH  # noqa: E402

from .drives_hil import NODES, START, SimProcess  # noqa: E402

NODE = 2
MASTER_ID = 100            # the master's heartbeat COB-ID 0x700 + 100
CYCLE_MS = 10
TIMEOUT_S = 10.0           # upper bound for one awaited frame on a loaded UML
SW_MASK, SW_READY, SW_ON, SW_ENABLED, SW_DISABLED, SW_FAULT = 0x6F, 0x21, 0x23, 0x27, 0x40, 0x08


@pytest.fixture
def bench(private_vcan, snippet, open_bus, tmp_path):
    """(canopen network, canopen RemoteNode for NODE, SimControl, simulator process)."""
    channel = private_vcan.channel
    sim = SimProcess(snippet, channel, tmp_path / "trace.csv", sync_loss_periods=1000,
                     rpdo_loss_syncs=1000)
    ctl = SimControl(open_bus(channel=channel, can_filters=reply_filters()), timeout_s=5)
    assert ctl.ping() == -1
    network = canopen.Network()
    network.connect(interface="socketcan", channel=channel)
    try:
        node = canopen.RemoteNode(NODE, str(EDS_PATH))
        node.sdo.RESPONSE_TIMEOUT = 2.0  # a loaded UML answers late now and then
        network.add_node(node)
        yield network, node, ctl, sim
    finally:
        network.disconnect()
    sim.stop()


NMT_CODES = {"BOOT-UP": 0x00, "STOPPED": 0x04, "OPERATIONAL": 0x05, "PRE-OPERATIONAL": 0x7F}


class Received:
    """Frames recorded by a callback (registered before the request that causes them)."""

    def __init__(self):
        self.items: list = []
        self._cond = threading.Condition()

    def add(self, item) -> None:
        with self._cond:
            self.items.append(item)
            self._cond.notify_all()

    def mark(self) -> int:
        with self._cond:
            return len(self.items)

    def wait(self, pred, since: int, timeout: float = TIMEOUT_S):
        """The first item after ``since`` for which ``pred`` holds (None after ``timeout``)."""
        with self._cond:
            found: list = []

            def hit():
                found[:] = [x for x in self.items[since:] if pred(x)][:1]
                return bool(found)

            self._cond.wait_for(hit, timeout)
            return found[0] if found else None


def emcys(node) -> Received:
    rec = Received()
    node.emcy.add_callback(rec.add)  # canopen EmcyError: .code, .register, .data
    return rec


def heartbeats(node) -> Received:
    rec = Received()
    node.nmt.add_heartbeat_callback(rec.add)  # the state byte, toggle bit masked
    return rec


def nmt(node, beats: Received, command: str, expect: str) -> None:
    """Send an NMT command and wait for a heartbeat (or the boot-up) showing ``expect``."""
    since = beats.mark()
    node.nmt.state = command
    assert beats.wait(lambda st: st == NMT_CODES[expect], since) is not None, \
        f"no {expect} heartbeat after {command} (got {beats.items[since:]})"


def sdo_abort(fn) -> int:
    with pytest.raises(SdoAbortedError) as ei:
        fn()
    return ei.value.code


def walk(node, controlword: int, want: int) -> int:
    node.sdo["Controlword"].raw = controlword
    sw = node.sdo["Statusword"].raw
    assert sw & (0x4F if want in (SW_DISABLED, SW_FAULT) else SW_MASK) == want, hex(sw)
    return sw


# --- boot-up, NMT, heartbeat ------------------------------------------------------------
def test_boot_up_nmt_states_and_heartbeat(bench):
    network, node, ctl, _ = bench
    beats = heartbeats(node)
    node.sdo["Modes of operation"].raw = 7  # an application object: kept by a comm. reset
    node.sdo["Producer heartbeat time"].raw = 200
    since = beats.mark()
    nmt(node, beats, "RESET COMMUNICATION", "BOOT-UP")  # 0x700 + node, data 0x00
    assert beats.wait(lambda st: st == 0x7F, since) is not None  # then pre-operational
    assert node.sdo["Producer heartbeat time"].raw == 50  # communication objects: defaults
    assert node.sdo["Modes of operation"].raw == 7
    nmt(node, beats, "OPERATIONAL", "OPERATIONAL")
    assert ctl.report(NODE).nmt.name == "OPERATIONAL"
    nmt(node, beats, "STOPPED", "STOPPED")
    node.sdo.RESPONSE_TIMEOUT = 0.3
    with pytest.raises(canopen.SdoCommunicationError):  # no SDO server while stopped
        _ = node.sdo["Device type"].raw
    node.sdo.RESPONSE_TIMEOUT = 2.0
    nmt(node, beats, "PRE-OPERATIONAL", "PRE-OPERATIONAL")
    nmt(node, beats, "RESET", "BOOT-UP")  # reset node: every object to its default
    assert node.sdo["Modes of operation"].raw == 8
    # heartbeat production follows 0x1017, read back as written
    node.sdo["Producer heartbeat time"].raw = 120
    assert node.sdo["Producer heartbeat time"].raw == 120
    since = beats.mark()
    assert beats.wait(lambda st: st == 0x7F, since) is not None
    assert beats.wait(lambda st: st == 0x7F, since + 1) is not None
    # the other nodes were not addressed: they stayed pre-operational throughout
    assert all(ctl.report(n).nmt.name == "PRE_OPERATIONAL" for n in NODES if n != NODE)


def test_heartbeat_consumer_reacts_to_the_masters_silence(bench):
    """0x1016:01 = (master id << 16) | time-out; the drive watches the master's heartbeat from
    the first one it hears and, when it stops, reacts per 0x6007 (1 = fault) with EMCY 0x8130."""
    network, node, ctl, _ = bench
    errors = emcys(node)
    node.sdo["Abort connection option code"].raw = 1
    node.sdo["Consumer heartbeat time"][1].raw = (MASTER_ID << 16) | 300
    assert node.sdo["Consumer heartbeat time"][1].raw == (MASTER_ID << 16) | 300
    beat = network.send_periodic(0x700 + MASTER_ID, b"\x05", 0.05)
    try:
        beats = heartbeats(node)
        nmt(node, beats, "OPERATIONAL", "OPERATIONAL")
        for cw, want in ((0x06, SW_READY), (0x07, SW_ON), (0x0F, SW_ENABLED)):
            walk(node, cw, want)
        # while the master beats, nothing happens (two more heartbeats of the drive's own)
        since = beats.mark()
        assert beats.wait(lambda st: True, since + 1) is not None
        assert errors.items == []
    finally:
        beat.stop()
    emcy = errors.wait(lambda e: e.code == 0x8130, 0)
    assert emcy is not None and emcy.code == 0x8130 and emcy.register & 0x11 == 0x11
    assert node.sdo["Statusword"].raw & 0x4F in (SW_FAULT, 0x0F)  # fault (reaction)
    assert node.sdo["Error register"].raw & 0x10  # communication
    assert node.sdo["Pre-defined error field"][0].raw >= 1
    assert node.sdo["Pre-defined error field"][1].raw & 0xFFFF == 0x8130
    assert node.sdo["Error code"].raw == 0x8130


# --- SDO --------------------------------------------------------------------------------
def test_sdo_reads_writes_and_abort_codes(bench):
    _, node, _, _ = bench
    assert node.sdo["Device type"].raw == 0x00020192  # CiA 402, servo drive
    identity = node.sdo["Identity object"]
    assert identity[0].raw == 4 and identity[2].raw == 0x4D430402 and identity[4].raw == NODE
    assert node.sdo["Supported drive modes"].raw & 0xC0 == 0xC0  # IP and CSP
    node.sdo["Following error window"].raw = 1234
    assert node.sdo["Following error window"].raw == 1234
    node.sdo["Software position limit"][1].raw = -100_000
    node.sdo["Software position limit"][2].raw = 100_000
    assert node.sdo["Software position limit"][1].raw == -100_000
    assert node.sdo["Quick stop option code"].raw == 2
    assert node.sdo["Interpolation time period"][2].raw == -3
    assert node.sdo["Position actual value"].raw == START[NODE]
    # the abort codes a master relies on (CiA 301)
    assert sdo_abort(lambda: node.sdo.download(0x6041, 0, b"\x00\x00")) == 0x06010002  # ro
    assert sdo_abort(lambda: node.sdo.download(0x1000, 0, b"\0" * 4)) == 0x06010002
    assert sdo_abort(lambda: node.sdo.upload(0x2345, 0)) == 0x06020000  # no such object
    assert sdo_abort(lambda: node.sdo.upload(0x1018, 9)) == 0x06090011  # no such sub-index
    assert sdo_abort(lambda: node.sdo.download(0x6060, 0, b"\x63")) == 0x06090030  # mode 99
    assert sdo_abort(lambda: node.sdo.download(0x1017, 0, b"\0" * 4)) == 0x06070010  # length
    assert sdo_abort(lambda: node.sdo.download(0x1A00, 1, b"\0" * 4)) == 0x08000022  # PDO on
    # 0x1003: only 0 may be written (clears the history)
    assert sdo_abort(lambda: node.sdo.download(0x1003, 0, b"\x02")) == 0x06090030
    node.sdo["Pre-defined error field"][0].raw = 0


# --- CiA 402 state machine by SDO ------------------------------------------------------
def test_state_walk_by_sdo_and_fault_reset(bench):
    _, node, ctl, _ = bench
    errors = emcys(node)
    assert node.sdo["Statusword"].raw & 0x4F == SW_DISABLED
    walk(node, 0x06, SW_READY)        # shutdown
    walk(node, 0x07, SW_ON)           # switch on
    sw = walk(node, 0x0F, SW_ENABLED)  # enable operation
    assert sw & 0x1000  # CSP: the drive follows the target
    assert ctl.report(NODE).state == State.OPERATION_ENABLED
    walk(node, 0x07, SW_ON)           # disable operation
    walk(node, 0x06, SW_READY)
    walk(node, 0x00, SW_DISABLED)     # disable voltage
    # a fault, then the reset edge of bit 7 by SDO: the same as by RPDO
    ctl.raise_emcy(NODE, 0x2310)
    assert errors.wait(lambda e: e.code == 0x2310, 0) is not None
    for _ in range(200):  # fault reaction (a ramp in the drive's own time) ends in Fault
        if node.sdo["Statusword"].raw & 0x4F == SW_FAULT:
            break
    assert node.sdo["Statusword"].raw & 0x4F == SW_FAULT
    node.sdo["Controlword"].raw = 0x00
    node.sdo["Controlword"].raw = 0x80  # rising edge
    assert node.sdo["Statusword"].raw & 0x4F == SW_DISABLED
    assert node.sdo["Error code"].raw == 0 and node.sdo["Error register"].raw == 0
    assert node.sdo["Pre-defined error field"][1].raw & 0xFFFF == 0x2310  # history kept


# --- PDO mapping -----------------------------------------------------------------------
def test_pdo_mapping_read_back_and_rewritten(bench):
    network, node, _, _ = bench
    node.tpdo.read()
    node.rpdo.read()
    assert [v.name for v in node.rpdo[1].map] == ["Controlword", "Target position"]
    assert [v.name for v in node.tpdo[1].map] == ["Statusword", "Position actual value"]
    assert node.rpdo[1].cob_id == 0x200 + NODE and node.tpdo[1].cob_id == 0x180 + NODE
    assert node.tpdo[1].enabled and not node.rpdo[2].enabled
    # a new TPDO2: mode display + error code + following error, every SYNC
    node.tpdo[2].clear()
    node.tpdo[2].add_variable("Modes of operation display")
    node.tpdo[2].add_variable("Error code")
    node.tpdo[2].add_variable("Following error actual value")
    node.tpdo[2].trans_type = 1
    node.tpdo[2].enabled = True
    node.tpdo[2].save()
    fresh = canopen.RemoteNode(NODE, str(EDS_PATH))  # knows nothing but the EDS
    network.add_node(fresh)  # (takes the node id over from ``node``)
    fresh.tpdo.read()
    assert [v.name for v in fresh.tpdo[2].map] == ["Modes of operation display", "Error code",
                                                  "Following error actual value"]
    assert fresh.tpdo[2].trans_type == 1 and fresh.tpdo[2].enabled
    assert fresh.tpdo[2].cob_id == 0x280 + NODE
    # a map the drive cannot carry is refused: an object that is not PDO-mappable
    fresh.tpdo[3].clear()
    fresh.tpdo[3].add_variable("Following error window")
    fresh.tpdo[3].enabled = False
    with pytest.raises(SdoAbortedError) as ei:
        fresh.tpdo[3].save()
    assert ei.value.code == 0x06040041


# --- a short CSP motion driven by the master ---------------------------------------------
def test_csp_motion_driven_by_the_master(bench):
    """The master configures the drive by SDO (mode 8, cycle, PDOs), starts it, and sends SYNC
    + RPDO1 itself each cycle; every cycle waits for the drive's TPDO1."""
    network, node, ctl, sim = bench
    node.nmt.state = "PRE-OPERATIONAL"
    node.sdo["Modes of operation"].raw = 8
    assert node.sdo["Modes of operation display"].raw == 8
    node.sdo["Communication cycle period"].raw = CYCLE_MS * 1000
    node.sdo["Interpolation time period"][1].raw = CYCLE_MS
    node.sdo["Interpolation time period"][2].raw = -3
    node.rpdo.read()
    node.tpdo.read()
    node.rpdo[1].clear()
    node.rpdo[1].add_variable("Controlword")
    node.rpdo[1].add_variable("Target position")
    node.rpdo[1].trans_type = 1
    node.rpdo[1].enabled = True
    node.tpdo[1].clear()
    node.tpdo[1].add_variable("Statusword")
    node.tpdo[1].add_variable("Position actual value")
    node.tpdo[1].trans_type = 1
    node.tpdo[1].enabled = True
    for k in (2, 3, 4):
        node.tpdo[k].enabled = False
    node.rpdo.save()
    node.tpdo.save()
    beats = heartbeats(node)
    nmt(node, beats, "OPERATIONAL", "OPERATIONAL")
    rpdo, tpdo = node.rpdo[1], node.tpdo[1]
    answers = Received()
    tpdo.add_callback(lambda m: answers.add(struct.unpack("<Hi", bytes(m.data))))

    syncs = []

    def cycle(controlword: int, target: int) -> tuple[int, int]:
        syncs.append(target)
        rpdo["Controlword"].raw = controlword
        rpdo["Target position"].raw = target
        since = answers.mark()
        rpdo.transmit()
        network.sync.transmit()
        answer = answers.wait(lambda a: True, since)
        assert answer is not None, "no TPDO1 after SYNC"
        return answer

    here = START[NODE]
    for cw, want in ((0x06, SW_READY), (0x07, SW_ON), (0x0F, SW_ENABLED)):
        for _ in range(5):  # acts at the SYNC; its TPDO shows the new state
            sw, actual = cycle(cw, here)
            if sw & SW_MASK == want:
                break
        assert sw & SW_MASK == want, hex(sw)
        assert actual == here
    assert sw & 0x1000  # following the target
    # a smooth move of 2000 counts over 80 cycles, then rest
    k = np.arange(81)
    path = np.rint(here + 2000 * (0.5 - 0.5 * np.cos(np.pi * k / 80))).astype(int)
    seen = [cycle(0x0F, int(t))[1] for t in path]
    assert seen == list(path)  # each TPDO answers its SYNC with the target just applied
    assert cycle(0x0F, int(path[-1]))[1] == path[-1]
    report = ctl.report(NODE)
    assert report.state == State.OPERATION_ENABLED and report.actual == path[-1]
    assert node.sdo["Position actual value"].raw == path[-1]
    sw, _ = cycle(0x06, int(path[-1]))
    assert sw & SW_MASK == SW_READY
    assert len(answers.items) == len(syncs)  # one TPDO1 per SYNC, none extra
    nmt(node, beats, "PRE-OPERATIONAL", "PRE-OPERATIONAL")
