"""The simulated drive's object dictionary (drivers/sim/objects.py): its EDS loads in an
independent CANopen stack with every object as the table says, the docs show the same table,
and a value behaves the same whether it arrives by SDO or by PDO."""
from __future__ import annotations

from pathlib import Path

import pytest

from drivers.protocol import codec
from drivers.protocol.cia402 import State
from drivers.sim.eds import EDS_PATH, render_eds
from drivers.sim.node import SimNode
from drivers.sim.objects import OBJECTS, markdown_table

ROOT = Path(__file__).resolve().parents[2]
N = 3
# every object a CiA 402 master reads or writes commissioning and operating a CSP/IP drive
REQUIRED = {0x1000: "u32", 0x1001: "u8", 0x1017: "u16", 0x6040: "u16", 0x6041: "u16",
            0x6060: "i8", 0x6061: "i8", 0x607A: "i32", 0x6064: "i32", 0x6065: "u32",
            0x6066: "u16", 0x606C: "i32", 0x6098: "i8", 0x605A: "i16", 0x6085: "u32",
            0x6502: "u32", 0x603F: "u16"}
READ_ONLY = {0x1000, 0x1001, 0x6041, 0x6061, 0x6064, 0x606C, 0x6502, 0x603F}


def by_key():
    return {(e.index, e.sub): e for e in OBJECTS}


def test_required_objects_with_types_and_access():
    od = by_key()
    for index, type_ in REQUIRED.items():
        e = od[(index, 0)]
        assert e.type == type_, hex(index)
        assert e.access == ("ro" if index in READ_ONLY else "rw"), hex(index)
    for index, subs in ((0x1003, range(0, 9)), (0x1016, (0, 1)), (0x1018, range(0, 5)),
                        (0x607D, (0, 1, 2)), (0x60C2, (0, 1, 2)), (0x60C1, (0, 1))):
        assert all((index, s) in od for s in subs), hex(index)
    for k in range(4):
        for base, subs in ((0x1400, (0, 1, 2)), (0x1800, (0, 1, 2, 3, 5)),
                           (0x1600, range(0, 9)), (0x1A00, range(0, 9))):
            assert all((base + k, s) in od for s in subs), hex(base + k)
    assert od[(0x607D, 1)].type == od[(0x607D, 2)].type == "i32"
    assert od[(0x6040, 0)].pdo and od[(0x607A, 0)].pdo and od[(0x6041, 0)].pdo


def test_shipped_eds_is_current_and_loads_in_canopen():
    canopen = pytest.importorskip("canopen")
    from canopen.objectdictionary import datatypes as dt

    assert EDS_PATH.read_text() == render_eds(), "re-render: python -m drivers.sim.eds"
    od = canopen.import_od(str(EDS_PATH), N)
    types = {"u8": dt.UNSIGNED8, "u16": dt.UNSIGNED16, "u32": dt.UNSIGNED32,
             "i8": dt.INTEGER8, "i16": dt.INTEGER16, "i32": dt.INTEGER32}
    for e in OBJECTS:
        obj = od[e.index]
        var = obj[e.sub] if hasattr(obj, "subindices") else obj
        assert (var.data_type, var.access_type, var.pdo_mappable) == (types[e.type], e.access, e.pdo)
        assert var.default == e.default + (N if e.node_relative else 0), (hex(e.index), e.sub)
    assert od[0x1800][1].default == 0x180 + N and od[0x1018][4].default == N
    assert od.device_information.nr_of_RXPDO == od.device_information.nr_of_TXPDO == 4


def test_docs_hold_the_object_dictionary_table():
    assert markdown_table() in (ROOT / "docs" / "drive-layer.md").read_text()


# --- SDO and PDO: the same behaviour --------------------------------------------------------
def booted(node_id=N) -> SimNode:
    node = SimNode(node_id, position=500.0, sync_loss_periods=None, rpdo_loss_syncs=None)
    node.boot(0.0)
    return node


def sdo_write(node, index, sub, value, type_, t=0.0) -> bytes:
    frames = node.handle(codec.SDO_RX_BASE + node.node_id,
                         codec.encode_sdo_download(index, sub, codec.pack_value(value, type_)), t)
    return frames[0][1]


def sdo_read(node, index, sub, type_, t=0.0) -> int:
    frames = node.handle(codec.SDO_RX_BASE + node.node_id,
                         codec.encode_sdo_upload_request(index, sub), t)
    resp = codec.decode_sdo_response(frames[0][1])
    assert resp.kind == "upload-ok", resp
    return codec.unpack_value(resp.data, type_)


WALK = (0x06, 0x07, 0x0F, 0x07, 0x06, 0x07, 0x0F, 0x02, 0x00, 0x06, 0x00)


def test_controlword_by_sdo_walks_the_same_states_as_by_rpdo():
    by_sdo, by_pdo = booted(), booted()
    by_pdo.handle(codec.NMT_ID, codec.encode_nmt(codec.NmtCommand.START, N), 0.0)
    states_sdo, states_pdo = [], []
    for k, cw in enumerate(WALK, 1):
        t = k * 0.004
        assert codec.decode_sdo_response(sdo_write(by_sdo, 0x6040, 0, cw, "u16", t)).kind == "download-ok"
        by_sdo.tick(t)  # time passes (a quick-stop ramp runs on SYNC or, without SYNC, on time)
        states_sdo.append((by_sdo.state, sdo_read(by_sdo, 0x6041, 0, "u16", t)))
        by_pdo.handle(codec.RPDO1_BASE + N, codec.encode_rpdo1(cw, 500), t)
        by_pdo.handle(codec.SYNC_ID, b"", t)  # a synchronous RPDO acts at the SYNC
        states_pdo.append((by_pdo.state, by_pdo.statusword()))
    assert states_sdo == states_pdo
    assert states_sdo[2][0] == State.OPERATION_ENABLED and states_sdo[-1][0] == State.SWITCH_ON_DISABLED
    assert by_sdo._get(0x6040) == by_pdo._get(0x6040) == WALK[-1]


def test_target_by_sdo_is_applied_at_the_next_sync_like_by_rpdo():
    node = booted()
    node.od[(0x1006, 0)][1] = 4000
    node.handle(codec.NMT_ID, codec.encode_nmt(codec.NmtCommand.START, N), 0.0)
    for k, cw in enumerate((0x06, 0x0F), 1):
        node.handle(codec.RPDO1_BASE + N, codec.encode_rpdo1(cw, 500), k * 0.004)
        node.handle(codec.SYNC_ID, b"", k * 0.004)
    assert node.state == State.OPERATION_ENABLED
    node.od[(0x1400, 1)][1] |= 0x80000000  # RPDO1 off: the master streams by SDO instead
    sdo_write(node, 0x607A, 0, 530, "i32", 0.010)
    assert node.actual == 500  # nothing moves before the SYNC
    node.handle(codec.SYNC_ID, b"", 0.012)
    assert node.actual == 530 == sdo_read(node, 0x6064, 0, "i32")
    assert sdo_read(node, 0x607A, 0, "i32") == 530
    assert sdo_read(node, 0x6062, 0, "i32") == 530  # position demand


def test_software_position_limits_clamp_the_target_and_show_bit_11():
    node = booted()
    node.od[(0x1006, 0)][1] = 4000
    node.handle(codec.NMT_ID, codec.encode_nmt(codec.NmtCommand.START, N), 0.0)
    sdo_write(node, 0x607D, 2, 520, "i32")
    for k, (cw, tgt) in enumerate(((0x06, 500), (0x0F, 500), (0x0F, 510), (0x0F, 540)), 1):
        node.handle(codec.RPDO1_BASE + N, codec.encode_rpdo1(cw, tgt), k * 0.004)
        node.handle(codec.SYNC_ID, b"", k * 0.004)
    assert node.actual == 520 and node.statusword() & 0x0800


def test_error_history_and_its_clearing():
    node = booted()
    for code in (0x2310, 0x8611, 0x3210):
        node.fault(code, 0.0)
    assert sdo_read(node, 0x1003, 0, "u8") == 3
    assert [sdo_read(node, 0x1003, s, "u32") for s in (1, 2, 3)] == [0x3210, 0x8611, 0x2310]
    resp = codec.decode_sdo_response(sdo_write(node, 0x1003, 0, 1, "u8"))
    assert resp.kind == "abort" and resp.abort_code == 0x06090030
    sdo_write(node, 0x1003, 0, 0, "u8")
    assert sdo_read(node, 0x1003, 0, "u8") == 0 and sdo_read(node, 0x1003, 1, "u32") == 0


def test_remapped_tpdo_and_event_tpdo():
    node = booted()
    node.od[(0x1006, 0)][1] = 4000
    # TPDO2: mode display + velocity actual, every 2nd SYNC; TPDO1 event-driven
    for index, sub, value, type_ in ((0x1801, 1, 0x80000280 + N, "u32"), (0x1A01, 0, 0, "u8"),
                                     (0x1A01, 1, 0x60610008, "u32"), (0x1A01, 2, 0x606C0020, "u32"),
                                     (0x1A01, 0, 2, "u8"), (0x1801, 2, 2, "u8"),
                                     (0x1801, 1, 0x280 + N, "u32")):
        assert codec.decode_sdo_response(sdo_write(node, index, sub, value, type_)).kind == "download-ok"
    node.handle(codec.NMT_ID, codec.encode_nmt(codec.NmtCommand.START, N), 0.0)
    sent = [f for k in (1, 2) for f in node.handle(codec.SYNC_ID, b"", k * 0.004)]
    assert [(cid, data) for cid, data in sent if cid == 0x280 + N] == [(0x280 + N, b"\x08" + b"\0" * 4)]
    first = node.tick(0.01)  # TPDO1 (type 255): sent when its data change
    assert (0x180 + N, codec.encode_tpdo1(node.statusword(), 500)) in first
    assert not [f for f in node.tick(0.02) if f[0] == 0x180 + N]  # unchanged: not again
    resp = codec.decode_sdo_response(sdo_write(node, 0x1A01, 3, 0x60650020, "u32"))
    assert resp.kind == "abort" and resp.abort_code == 0x08000022  # PDO on: map is locked


def test_nmt_reset_communication_keeps_application_objects():
    node = booted()
    sdo_write(node, 0x6060, 0, 7, "i8")
    sdo_write(node, 0x1017, 0, 300, "u16")
    node.handle(codec.NMT_ID, codec.encode_nmt(codec.NmtCommand.RESET_COMMUNICATION, N), 1.0)
    assert node._get(0x6060) == 7 and node._get(0x1017) == 50
    node.handle(codec.NMT_ID, codec.encode_nmt(codec.NmtCommand.RESET_NODE, N), 2.0)
    assert node._get(0x6060) == 8


# --- what a commissioning scan reads (drivers.scan) -------------------------------------------
def test_identity_read_from_the_simulated_drives(config):
    from drv_support import running

    from drivers.scan import mode_names, read_node

    assert mode_names(0xE1) == ("pp", "hm", "ip", "csp")
    with running(config, enable=False) as (sim, ds):
        sim.raise_emcy(2, 0x2310, fault=False)
        assert ds.cycler.wait_for(lambda: ds._sdo.upload(2, 0x1003, 0, "u8") == 1, 2)
        report = read_node(ds._sdo, 2)
    assert report.answered and report.problems == ()
    assert report.device_type == 0x00020192 and report.device_type & 0xFFFF == 402
    assert dict(report.identity) == {"vendor_id": 0, "product_code": 0x4D430402,
                                     "revision": 0x00010000, "serial": 2}
    assert mode_names(report.supported_modes) == ("pp", "hm", "ip", "csp")
    assert report.error_register == 0x03 and report.error_history == (0x2310,)


@pytest.mark.parametrize("leave", ["pre-operational", "silent", "pdo-invalid"])
def test_event_timer_wakes_the_simulator_only_while_the_tpdo_transmits(leave):
    """After a tick, the node's next time-driven work lies ahead: a wake-up for an event timer
    whose TPDO no longer transmits would spin the simulator's thread (at SCHED_FIFO, the guest)."""
    node = booted()
    assert codec.decode_sdo_response(sdo_write(node, 0x1800, 5, 20, "u16")).kind == "download-ok"
    node.handle(codec.NMT_ID, codec.encode_nmt(codec.NmtCommand.START, N), 0.0)
    assert [f for f in node.tick(0.001) if f[0] == 0x180 + N]  # sent once, its timer runs
    assert node.next_due(0.001) == pytest.approx(0.021)
    if leave == "pre-operational":
        node.handle(codec.NMT_ID, codec.encode_nmt(codec.NmtCommand.ENTER_PRE_OPERATIONAL, N), 0.002)
    elif leave == "silent":
        node.inject.silent = True
    else:
        sdo_write(node, 0x1800, 1, 0x80000180 + N, "u32", t=0.002)
    for t in (0.03, 0.5, 2.0):
        assert not [f for f in node.tick(t) if f[0] == 0x180 + N]
        assert node.next_due(t) > t


def test_sync_loss_watch_wakes_the_simulator_only_while_it_can_fault():
    node = SimNode(N, sync_loss_periods=3)
    node.boot(0.0)
    node.od[(0x1006, 0)][1] = 10_000
    node.state, node.last_sync = State.OPERATION_ENABLED, 0.0  # enabled, NMT pre-operational
    assert node.tick(0.5) == [] or node.state == State.OPERATION_ENABLED
    assert node.next_due(0.5) > 0.5
