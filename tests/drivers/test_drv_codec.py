"""Codec tables from CiA 301/402 (values from docs/.../canopen-cia402.md §3)."""
import pytest

from drivers.protocol import codec
from drivers.protocol.cia402 import (
    ENABLE_NEXT,
    ENABLE_PATH,
    STATE_CODE,
    TRANSITIONS,
    Command,
    Controlword,
    State,
    decode_controlword,
    decode_statusword,
)


@pytest.mark.parametrize("sw, state", [
    (0x0000, State.NOT_READY_TO_SWITCH_ON),
    (0x0040, State.SWITCH_ON_DISABLED),
    (0x0250, State.SWITCH_ON_DISABLED),  # remote + voltage bits do not change the state
    (0x0021, State.READY_TO_SWITCH_ON),
    (0x0231, State.READY_TO_SWITCH_ON),
    (0x0023, State.SWITCHED_ON),
    (0x0027, State.OPERATION_ENABLED),
    (0x1637, State.OPERATION_ENABLED),  # bits 4, 9, 10, 12 set
    (0x0007, State.QUICK_STOP_ACTIVE),
    (0x000F, State.FAULT_REACTION_ACTIVE),
    (0x0008, State.FAULT),
    (0x0028, State.FAULT),  # mask 0x4F ignores bit 5
    (0x0060, State.SWITCH_ON_DISABLED),
    (0x0001, State.UNKNOWN),
])
def test_statusword_table(sw, state):
    assert decode_statusword(sw) == state


def test_statusword_codes_roundtrip():
    for state, code in STATE_CODE.items():
        assert decode_statusword(code | 0x0200) == state


@pytest.mark.parametrize("cw, prev, cmd", [
    (0x0000, 0, Command.DISABLE_VOLTAGE),
    (0x0002, 0, Command.QUICK_STOP),
    (0x0006, 0, Command.SHUTDOWN),
    (0x0007, 0, Command.SWITCH_ON),
    (0x000F, 0, Command.ENABLE_OPERATION),
    (0x001F, 0, Command.ENABLE_OPERATION),  # bit 4 is mode specific
    (0x0080, 0x0000, Command.FAULT_RESET),  # rising edge
    (0x0080, 0x0080, Command.DISABLE_VOLTAGE),  # bit 7 held high is no reset
    (0x008F, 0x000F, Command.FAULT_RESET),
])
def test_controlword_table(cw, prev, cmd):
    assert decode_controlword(cw, prev) == cmd


@pytest.mark.parametrize("state, cmd, nxt", [
    (State.SWITCH_ON_DISABLED, Command.SHUTDOWN, State.READY_TO_SWITCH_ON),
    (State.READY_TO_SWITCH_ON, Command.SWITCH_ON, State.SWITCHED_ON),
    (State.SWITCHED_ON, Command.ENABLE_OPERATION, State.OPERATION_ENABLED),
    (State.OPERATION_ENABLED, Command.SWITCH_ON, State.SWITCHED_ON),
    (State.OPERATION_ENABLED, Command.SHUTDOWN, State.READY_TO_SWITCH_ON),
    (State.OPERATION_ENABLED, Command.QUICK_STOP, State.QUICK_STOP_ACTIVE),
    (State.OPERATION_ENABLED, Command.DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED),
    (State.QUICK_STOP_ACTIVE, Command.DISABLE_VOLTAGE, State.SWITCH_ON_DISABLED),
    (State.FAULT, Command.FAULT_RESET, State.SWITCH_ON_DISABLED),
])
def test_transition_table(state, cmd, nxt):
    assert TRANSITIONS[(state, cmd)] == nxt


def test_fault_only_left_by_reset():
    assert all(TRANSITIONS.get((State.FAULT, c)) is None for c in Command if c != Command.FAULT_RESET)


def test_enable_path_reaches_operation_enabled():
    """Following ENABLE_PATH through TRANSITIONS from Switch On Disabled ends in OE."""
    cmd_of = {Controlword.SHUTDOWN: Command.SHUTDOWN, Controlword.SWITCH_ON: Command.SWITCH_ON,
              Controlword.ENABLE_OPERATION: Command.ENABLE_OPERATION,
              Controlword.DISABLE_VOLTAGE: Command.DISABLE_VOLTAGE}
    for start in (State.SWITCH_ON_DISABLED, State.QUICK_STOP_ACTIVE):
        s, steps = start, 0
        while s != State.OPERATION_ENABLED:
            nxt = TRANSITIONS[(s, cmd_of[ENABLE_PATH[s]])]
            assert nxt == ENABLE_NEXT[s]
            s, steps = nxt, steps + 1
            assert steps < 6


@pytest.mark.parametrize("index, sub, value, type_, frame", [
    (0x6060, 0, 8, "i8", "2f60600008000000"),
    (0x6060, 0, -1, "i8", "2f606000ff000000"),
    (0x1017, 0, 50, "u16", "2b17100032000000"),
    (0x1016, 1, 0x007F0096, "u32", "2316100196007f00"),
    (0x1400, 1, 0x80000201, "u32", "2300140101020080"),
    (0x60C2, 2, -3, "i8", "2fc26002fd000000"),
])
def test_sdo_download_request_bytes(index, sub, value, type_, frame):
    data = codec.encode_sdo_download(index, sub, codec.pack_value(value, type_))
    assert data.hex() == frame
    req = codec.decode_sdo_request(data)
    assert (req.kind, req.index, req.subindex) == ("download", index, sub)
    assert codec.unpack_value(req.data, type_) == value


@pytest.mark.parametrize("frame, kind, value, type_", [
    ("6060600000000000", "download-ok", None, None),
    ("4f61600008000000", "upload-ok", 8, "i8"),
    ("4b17100032000000", "upload-ok", 50, "u16"),
    ("43021000e1000000", "upload-ok", 0xE1, "u32"),
    ("8000200000000206", "abort", 0x06020000, None),
])
def test_sdo_responses(frame, kind, value, type_):
    r = codec.decode_sdo_response(bytes.fromhex(frame))
    assert r.kind == kind
    if kind == "upload-ok":
        assert codec.unpack_value(r.data, type_) == value
    if kind == "abort":
        assert r.abort_code == value


def test_sdo_upload_request_and_server_responses():
    assert codec.encode_sdo_upload_request(0x6041, 0).hex() == "4041600000000000"
    assert codec.decode_sdo_request(bytes.fromhex("4041600000000000")).kind == "upload"
    assert codec.encode_sdo_upload_response(0x6061, 0, b"\x08").hex() == "4f61600008000000"
    assert codec.encode_sdo_abort(0x2000, 0, 0x06020000).hex() == "8000200000000206"
    assert codec.decode_sdo_request(bytes.fromhex("2100200000000000")).kind == "unsupported"


def test_emcy_decode():
    em = codec.decode_emcy(bytes.fromhex("1186210102030405"))
    assert em.code == 0x8611 and em.register == 0x21
    assert em.register_bits == ("generic", "profile")
    assert em.vendor == bytes.fromhex("0102030405")
    assert em.text == "following error"
    assert codec.decode_emcy(codec.encode_emcy(0x2310, 0x03, b"abcde")).register_bits == ("generic", "current")
    assert codec.emcy_text(0xFF42) == "device specific"
    with pytest.raises(ValueError):
        codec.decode_emcy(b"\x00\x00")


def test_nmt_heartbeat_pdo():
    assert codec.encode_nmt(codec.NmtCommand.START, 3) == b"\x01\x03"
    assert codec.encode_nmt(codec.NmtCommand.RESET_COMMUNICATION) == b"\x82\x00"
    assert codec.decode_nmt(b"\x80\x00") == (codec.NmtCommand.ENTER_PRE_OPERATIONAL, 0)
    assert codec.decode_heartbeat(b"\x00") == codec.NmtState.BOOTUP
    assert codec.decode_heartbeat(b"\x85") == codec.NmtState.OPERATIONAL  # toggle bit ignored
    assert codec.decode_heartbeat(b"\x7f") == codec.NmtState.PRE_OPERATIONAL
    assert codec.encode_rpdo1(0x000F, -2).hex() == "0f00feffffff"
    assert codec.decode_tpdo1(bytes.fromhex("37163930ffff")) == (0x1637, -53191)
    assert codec.split_cob_id(0x183) == (0x180, 3)
    assert codec.split_cob_id(0x080) == (0x080, 0)
    assert codec.split_cob_id(0x081) == (0x080, 1)


def test_error_frames():
    c = codec.decode_error_frame(codec.CAN_ERR_CRTL, bytes([0, 0x20, 0, 0, 0, 0, 0, 0]))
    assert c.error_passive and not c.bus_off
    c = codec.decode_error_frame(codec.CAN_ERR_BUSOFF, bytes(8))
    assert c.bus_off and not c.error_passive
