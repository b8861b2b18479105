"""Pure CANopen frame codecs: bytes <-> values (CiA 301 NMT/heartbeat/SYNC/EMCY/SDO, CiA 402 PDOs).

No I/O here. Every function takes and returns plain ints/bytes; tests use tables from the spec.
All CAN identifiers are 11-bit (pre-defined connection set).
"""
from __future__ import annotations

import struct
from dataclasses import dataclass
from enum import IntEnum

# --- COB-IDs (pre-defined connection set) -------------------------------------------------
NMT_ID = 0x000
SYNC_ID = 0x080
EMCY_BASE = 0x080
TPDO1_BASE = 0x180
TPDO2_BASE = 0x280
TPDO3_BASE = 0x380
TPDO4_BASE = 0x480
RPDO1_BASE = 0x200
RPDO2_BASE = 0x300
RPDO3_BASE = 0x400
RPDO4_BASE = 0x500
SDO_TX_BASE = 0x580  # server (drive) -> client (host)
SDO_RX_BASE = 0x600  # client (host) -> server (drive)
HEARTBEAT_BASE = 0x700


def split_cob_id(can_id: int) -> tuple[int, int]:
    """Return (function base, node id) of an 11-bit COB-ID; SYNC and NMT give node 0."""
    if can_id in (NMT_ID, SYNC_ID):
        return can_id, 0
    return can_id & 0x780, can_id & 0x07F


class NmtCommand(IntEnum):
    START = 0x01
    STOP = 0x02
    ENTER_PRE_OPERATIONAL = 0x80
    RESET_NODE = 0x81
    RESET_COMMUNICATION = 0x82


class NmtState(IntEnum):
    BOOTUP = 0x00
    STOPPED = 0x04
    OPERATIONAL = 0x05
    PRE_OPERATIONAL = 0x7F


def encode_nmt(command: NmtCommand | int, node_id: int = 0) -> bytes:
    """NMT command frame data (ID 0x000): [command, node] with node 0 = all nodes."""
    return bytes((int(command), node_id))


def decode_nmt(data: bytes) -> tuple[NmtCommand, int]:
    if len(data) != 2:
        raise ValueError(f"NMT frame must have 2 bytes, got {len(data)}")
    return NmtCommand(data[0]), data[1]


def encode_heartbeat(state: NmtState | int) -> bytes:
    return bytes((int(state) & 0x7F,))


def decode_heartbeat(data: bytes) -> NmtState:
    """Heartbeat/boot-up (0x700 + node, 1 byte); bit 7 is the node-guarding toggle and ignored."""
    if len(data) != 1:
        raise ValueError(f"heartbeat frame must have 1 byte, got {len(data)}")
    return NmtState(data[0] & 0x7F)


# --- PDOs of the cyclic exchange ----------------------------------------------------------
_CW_POS = struct.Struct("<Hi")
PDO1_LAYOUT = _CW_POS  # RPDO1/TPDO1 layout; the cycle thread packs/unpacks in place with it


def encode_rpdo1(controlword: int, target: int) -> bytes:
    """RPDO1 (0x200 + node): controlword U16 + target position I32, little endian, 6 bytes."""
    return _CW_POS.pack(controlword, target)


def decode_rpdo1(data: bytes) -> tuple[int, int]:
    if len(data) != 6:
        raise ValueError(f"RPDO1 must have 6 bytes, got {len(data)}")
    return _CW_POS.unpack(data)


def encode_tpdo1(statusword: int, actual: int) -> bytes:
    """TPDO1 (0x180 + node): statusword U16 + position actual I32, little endian, 6 bytes."""
    return _CW_POS.pack(statusword, actual)


decode_tpdo1 = decode_rpdo1


# --- EMCY ---------------------------------------------------------------------------------
EMCY_TEXT = {
    0x0000: "error reset / no error",
    0x1000: "generic error",
    0x2310: "continuous over-current",
    0x3210: "DC-link over-voltage",
    0x3220: "DC-link under-voltage",
    0x4310: "drive temperature",
    0x5000: "device hardware",
    0x6000: "device software",
    0x7300: "sensor",
    0x7305: "incremental sensor 1 fault",
    0x8100: "communication (SYNC loss)",
    0x8110: "CAN overrun",
    0x8120: "CAN error passive",
    0x8130: "heartbeat or life guard error",
    0x8140: "recovered from bus-off",
    0x8210: "PDO too short",
    0x8220: "PDO too long",
    0x8240: "unexpected SYNC length",
    0x8250: "RPDO timeout",
    0x8611: "following error",
    0xFF01: "set-point step above limit (device specific)",
}

ERROR_REGISTER_BITS = (
    "generic", "current", "voltage", "temperature", "communication", "profile", "reserved",
    "manufacturer",
)


def emcy_text(code: int) -> str:
    if code in EMCY_TEXT:
        return EMCY_TEXT[code]
    if code & 0xFF00 == 0xFF00:
        return "device specific"
    return EMCY_TEXT.get(code & 0xFF00, EMCY_TEXT.get(code & 0xF000, "unknown"))


def register_bits(register: int) -> tuple[str, ...]:
    return tuple(name for bit, name in enumerate(ERROR_REGISTER_BITS) if register >> bit & 1)


@dataclass(frozen=True)
class Emcy:
    code: int
    register: int
    vendor: bytes

    @property
    def register_bits(self) -> tuple[str, ...]:
        return register_bits(self.register)

    @property
    def text(self) -> str:
        return emcy_text(self.code)


def encode_emcy(code: int, register: int, vendor: bytes = b"\0" * 5) -> bytes:
    if len(vendor) != 5:
        raise ValueError("EMCY vendor field must be 5 bytes")
    return struct.pack("<HB", code, register) + bytes(vendor)


def decode_emcy(data: bytes) -> Emcy:
    """EMCY (0x80 + node, 8 bytes): error code U16, error register U8, 5 vendor bytes (raw)."""
    if len(data) != 8:
        raise ValueError(f"EMCY must have 8 bytes, got {len(data)}")
    code, reg = struct.unpack_from("<HB", data)
    return Emcy(code, reg, bytes(data[3:8]))


# --- SDO (expedited only) -----------------------------------------------------------------
TYPES = {"u8": "<B", "i8": "<b", "u16": "<H", "i16": "<h", "u32": "<I", "i32": "<i"}

SDO_ABORTS = {
    0x05030000: "toggle bit not alternated",
    0x05040000: "SDO protocol timed out",
    0x05040001: "client/server command specifier not valid or unknown",
    0x06010000: "unsupported access to an object",
    0x06010001: "attempt to read a write only object",
    0x06010002: "attempt to write a read only object",
    0x06020000: "object does not exist in the object dictionary",
    0x06040041: "object cannot be mapped to the PDO",
    0x06040042: "number and length of objects to be mapped would exceed PDO length",
    0x06070010: "data type does not match, length of service parameter does not match",
    0x06090011: "sub-index does not exist",
    0x06090030: "invalid value for parameter",
    0x08000000: "general error",
    0x08000022: "data cannot be transferred because of the present device state",
}


def pack_value(value: int, type_: str) -> bytes:
    return struct.pack(TYPES[type_], value)


def unpack_value(data: bytes, type_: str) -> int:
    fmt = TYPES[type_]
    size = struct.calcsize(fmt)
    if len(data) < size:
        raise ValueError(f"{type_} needs {size} bytes, got {len(data)}")
    value: int = struct.unpack(fmt, data[:size])[0]
    return value


def _mux(index: int, subindex: int) -> bytes:
    return struct.pack("<HB", index, subindex)


def encode_sdo_download(index: int, subindex: int, value: bytes) -> bytes:
    """Expedited download request (client -> 0x600 + node), 1..4 data bytes, size indicated."""
    n = len(value)
    if not 1 <= n <= 4:
        raise ValueError("expedited SDO carries 1..4 bytes")
    return bytes((0x23 | ((4 - n) << 2),)) + _mux(index, subindex) + value + b"\0" * (4 - n)


def encode_sdo_upload_request(index: int, subindex: int) -> bytes:
    return b"\x40" + _mux(index, subindex) + b"\0\0\0\0"


def encode_sdo_download_response(index: int, subindex: int) -> bytes:
    return b"\x60" + _mux(index, subindex) + b"\0\0\0\0"


def encode_sdo_upload_response(index: int, subindex: int, value: bytes) -> bytes:
    n = len(value)
    return bytes((0x43 | ((4 - n) << 2),)) + _mux(index, subindex) + value + b"\0" * (4 - n)


def encode_sdo_abort(index: int, subindex: int, code: int) -> bytes:
    return b"\x80" + _mux(index, subindex) + struct.pack("<I", code)


@dataclass(frozen=True)
class SdoFrame:
    """A decoded SDO frame. ``kind``: download/upload (requests), download-ok/upload-ok/abort
    (responses), or unsupported (segmented/block transfers, which this layer does not use)."""

    kind: str
    index: int
    subindex: int
    data: bytes = b""
    abort_code: int | None = None


def _expedited_size(cs: int) -> int:
    """Data bytes of an expedited transfer from its command specifier (size bit s, n bits)."""
    return 4 - ((cs >> 2) & 3) if cs & 0x01 else 4


def _decode_mux(data: bytes) -> tuple[int, int]:
    index, sub = struct.unpack_from("<HB", data, 1)
    return index, sub


def decode_sdo_request(data: bytes) -> SdoFrame:
    """Server side: decode a client request (0x600 + node)."""
    if len(data) != 8:
        raise ValueError(f"SDO frame must have 8 bytes, got {len(data)}")
    cs = data[0]
    index, sub = _decode_mux(data)
    ccs = cs >> 5
    if ccs == 1 and cs & 0x02:  # initiate download, expedited
        n = _expedited_size(cs)
        return SdoFrame("download", index, sub, bytes(data[4:4 + n]))
    if ccs == 2:
        return SdoFrame("upload", index, sub)
    if ccs == 4:
        return SdoFrame("abort", index, sub, abort_code=struct.unpack_from("<I", data, 4)[0])
    return SdoFrame("unsupported", index, sub)


def decode_sdo_response(data: bytes) -> SdoFrame:
    """Client side: decode a server response (0x580 + node)."""
    if len(data) != 8:
        raise ValueError(f"SDO frame must have 8 bytes, got {len(data)}")
    cs = data[0]
    index, sub = _decode_mux(data)
    scs = cs >> 5
    if cs == 0x60:
        return SdoFrame("download-ok", index, sub)
    if scs == 2 and cs & 0x02:
        n = _expedited_size(cs)
        return SdoFrame("upload-ok", index, sub, bytes(data[4:4 + n]))
    if cs == 0x80:
        return SdoFrame("abort", index, sub, abort_code=struct.unpack_from("<I", data, 4)[0])
    return SdoFrame("unsupported", index, sub)


# --- SocketCAN error frames (linux/can/error.h) ------------------------------------------
CAN_ERR_CRTL = 0x00000004
CAN_ERR_BUSOFF = 0x00000040
CAN_ERR_CRTL_RX_WARNING = 0x04
CAN_ERR_CRTL_TX_WARNING = 0x08
CAN_ERR_CRTL_RX_PASSIVE = 0x10
CAN_ERR_CRTL_TX_PASSIVE = 0x20


@dataclass(frozen=True)
class BusCondition:
    warning: bool
    error_passive: bool
    bus_off: bool


def decode_error_frame(can_id: int, data: bytes) -> BusCondition:
    """Decode a SocketCAN error frame (``is_error_frame``) into warning/passive/bus-off flags."""
    ctrl = data[1] if (can_id & CAN_ERR_CRTL) and len(data) > 1 else 0
    return BusCondition(
        warning=bool(ctrl & (CAN_ERR_CRTL_RX_WARNING | CAN_ERR_CRTL_TX_WARNING)),
        error_passive=bool(ctrl & (CAN_ERR_CRTL_RX_PASSIVE | CAN_ERR_CRTL_TX_PASSIVE)),
        bus_off=bool(can_id & CAN_ERR_BUSOFF),
    )
