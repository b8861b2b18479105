"""The simulated drive's dictionary rules that do not depend on its motion: which SDO writes
are refused (and with which abort code), the PDO layouts the mapping objects describe, and the
pre-defined error field 0x1003. Pure functions on the node's dictionary
``od[(index, sub)] = [type, value, access]`` (see :mod:`drivers.sim.objects`).
"""
from __future__ import annotations

import struct

from ..protocol.codec import TYPES
from .objects import BITS, ERROR_HISTORY, MAP_ENTRIES, PDOS, RPDO_MAPPABLE, TPDO_MAPPABLE

PDO_INVALID = 0x80000000        # COB-ID bit 31: PDO does not exist / is not valid
PDO_NO_RTR = 0x40000000         # COB-ID bit 30: no RTR allowed
FRAME_29BIT = 0x20000000        # COB-ID bit 29: extended frame (not supported)
MODES = (1, 6, 7, 8)            # PP, HM, IP, CSP (0x6502 = 0xE1)
RPDO_TYPES = set(range(0, 241)) | {254, 255}
TPDO_TYPES = set(range(0, 241)) | {254, 255}

# abort codes (CiA 301)
ABORT_RANGE = 0x06090030        # value range of parameter exceeded
ABORT_NOT_MAPPABLE = 0x06040041
ABORT_PDO_LENGTH = 0x06040042
ABORT_STATE = 0x08000022        # not in the present device state


def is_rpdo_comm(index: int) -> bool:
    return 0x1400 <= index < 0x1400 + PDOS


def is_tpdo_comm(index: int) -> bool:
    return 0x1800 <= index < 0x1800 + PDOS


def is_map(index: int) -> bool:
    return 0x1600 <= index < 0x1600 + PDOS or 0x1A00 <= index < 0x1A00 + PDOS


def comm_of(map_index: int) -> int:
    """The communication object of a mapping object (0x1600+k -> 0x1400+k, 0x1A00+k -> 0x1800+k)."""
    return map_index - 0x200


def check_write(od: dict, node_id: int, index: int, sub: int, value: int) -> int:
    """0 when the write of ``value`` to ``index:sub`` is accepted, else the SDO abort code.
    (Type, size and access are checked by the caller.)"""
    if index == 0x6060 and value not in MODES:
        return ABORT_RANGE
    if index == 0x1003 and sub == 0 and value != 0:
        return ABORT_RANGE  # only 0 is written: clear the history
    if index == 0x1005 and value != 0x80:
        return ABORT_RANGE  # SYNC consumer on 0x80 only; bit 30 (produce SYNC) is the host's
    if (is_rpdo_comm(index) or is_tpdo_comm(index)) and sub == 1:
        k = index & 0xF
        default = (0x200 if is_rpdo_comm(index) else 0x180) + 0x100 * k + node_id
        if value & FRAME_29BIT or value & 0x7FF != default or value & 0x1FFFF800:
            return ABORT_RANGE  # the pre-defined connection set only
        return 0
    if (is_rpdo_comm(index) or is_tpdo_comm(index)) and sub == 2:
        if value not in (RPDO_TYPES if is_rpdo_comm(index) else TPDO_TYPES):
            return ABORT_RANGE
        return 0
    if is_map(index):
        if not od[(comm_of(index), 1)][1] & PDO_INVALID:
            return ABORT_STATE  # a PDO's map changes only while the PDO is disabled
        if sub == 0:
            if value > MAP_ENTRIES:
                return ABORT_RANGE
            allowed = RPDO_MAPPABLE if index < 0x1A00 else TPDO_MAPPABLE
            entries = [od[(index, s)][1] for s in range(1, value + 1)]
            if any(e not in allowed for e in entries):
                return ABORT_NOT_MAPPABLE
            if sum(e & 0xFF for e in entries) > 64:
                return ABORT_PDO_LENGTH
            return 0
        if od[(index, 0)][1] != 0:
            return ABORT_STATE  # entries change only while sub 0 is 0
        allowed = RPDO_MAPPABLE if index < 0x1A00 else TPDO_MAPPABLE
        if value != 0 and value not in allowed:
            return ABORT_NOT_MAPPABLE
    return 0


def layout(od: dict, map_index: int) -> tuple[struct.Struct, tuple[tuple[int, int], ...]]:
    """The PDO described by mapping object ``map_index``: its little-endian struct and the
    ``(index, sub)`` of each mapped object in order (``struct.size`` = the frame's length)."""
    fmt = "<"
    keys = []
    for s in range(1, od[(map_index, 0)][1] + 1):
        entry = od[(map_index, s)][1]
        key = (entry >> 16, (entry >> 8) & 0xFF)
        type_ = od[key][0]
        assert BITS[type_] == entry & 0xFF, f"mapping 0x{entry:08X} disagrees with {type_}"
        fmt += TYPES[type_][1]
        keys.append(key)
    return struct.Struct(fmt), tuple(keys)


def push_error(od: dict, code: int) -> None:
    """Record an error in the pre-defined error field 0x1003 (sub 1 = newest, at most
    ERROR_HISTORY kept; sub 0 = how many). Manufacturer bits 16-31 stay 0."""
    for s in range(ERROR_HISTORY, 1, -1):
        od[(0x1003, s)][1] = od[(0x1003, s - 1)][1]
    od[(0x1003, 1)][1] = code & 0xFFFF
    od[(0x1003, 0)][1] = min(od[(0x1003, 0)][1] + 1, ERROR_HISTORY)


def clear_errors(od: dict) -> None:
    for s in range(0, ERROR_HISTORY + 1):
        od[(0x1003, s)][1] = 0
