"""What a CiA 402 drive says about itself over SDO: device type, identity, supported modes,
error register and history (for a commissioning scan). Decoders are pure; :func:`read_identity`
takes anything with ``upload(node_id, index, sub, type_)`` (e.g. :class:`drivers.sdo.SdoClient`).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from .errors import SdoAbort

PROFILE_402 = 402
MODE_BITS = {0: "pp", 2: "pv", 3: "tq", 5: "hm", 6: "ip", 7: "csp", 8: "csv", 9: "cst"}
REGISTER_BITS = ("generic", "current", "voltage", "temperature", "communication", "profile",
                 "reserved", "manufacturer")


class SdoReader(Protocol):
    def upload(self, node_id: int, index: int, sub: int, type_: str) -> int: ...


@dataclass(frozen=True)
class DriveIdentity:
    """``device_type`` 0x1000, ``profile`` its bits 0-15 (402 = drive), ``vendor_id``,
    ``product_code``, ``revision``, ``serial`` 0x1018:01-04 (None where the drive has no such
    sub-index), ``supported_modes`` 0x6502 decoded, ``error_register`` 0x1001 decoded,
    ``error_history`` 0x1003 codes (newest first; empty where the drive has no 0x1003)."""

    node_id: int
    device_type: int
    profile: int
    vendor_id: int | None
    product_code: int | None
    revision: int | None
    serial: int | None
    supported_modes: tuple[str, ...]
    error_register: tuple[str, ...]
    error_history: tuple[int, ...]

    @property
    def is_drive(self) -> bool:
        return self.profile == PROFILE_402


def decode_modes(value: int) -> tuple[str, ...]:
    """0x6502 bits -> mode names (``("pp", "hm", "ip", "csp")`` for 0xE1)."""
    return tuple(name for bit, name in sorted(MODE_BITS.items()) if value >> bit & 1)


def decode_register(value: int) -> tuple[str, ...]:
    """0x1001 bits -> names (bit 0 generic ... bit 7 manufacturer)."""
    return tuple(name for bit, name in enumerate(REGISTER_BITS) if value >> bit & 1)


def _optional(sdo: SdoReader, node_id: int, index: int, sub: int, type_: str) -> int | None:
    try:
        return sdo.upload(node_id, index, sub, type_)
    except SdoAbort:
        return None


def read_identity(sdo: SdoReader, node_id: int) -> DriveIdentity:
    """Read a node's self-description. 0x1000 is mandatory (its absence raises); identity
    sub-indices, 0x6502 and 0x1003 are read where the node has them."""
    device_type = sdo.upload(node_id, 0x1000, 0, "u32")
    ident = [_optional(sdo, node_id, 0x1018, s, "u32") for s in (1, 2, 3, 4)]
    modes = _optional(sdo, node_id, 0x6502, 0, "u32")
    register = _optional(sdo, node_id, 0x1001, 0, "u8")
    count = _optional(sdo, node_id, 0x1003, 0, "u8") or 0
    history = tuple(code for s in range(1, count + 1)
                    if (code := _optional(sdo, node_id, 0x1003, s, "u32")) is not None)
    return DriveIdentity(node_id, device_type, device_type & 0xFFFF, *ident,
                         decode_modes(modes or 0), decode_register(register or 0), history)
