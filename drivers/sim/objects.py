"""The object dictionary of the simulated CiA 402 drive: one table, from which the drive's
defaults (:mod:`drivers.sim.node`), its EDS file (:mod:`drivers.sim.eds`) and the table in
docs/drive-layer.md are made.

Every entry is one sub-object: index, sub-index, name, data type (``u8``/``u16``/``u32``/
``i8``/``i16``/``i32``), access (``ro``, ``rw``, ``const``), default value and whether it may be
mapped into a PDO. COB-ID defaults are written for node 0 and get the node id added
(``node_relative``). Values the drive computes (statusword, position actual ...) are read from the
model on each access; the table gives their type and access.
"""
from __future__ import annotations

from dataclasses import dataclass

DEVICE_TYPE = 0x00020192          # CiA 402 (0x192), servo drive (bits 16-23 = 2)
SUPPORTED_MODES = 0x000000E1      # 0x6502: PP (bit 0), HM (5), IP (6), CSP (7)
VENDOR_ID = 0x00000000            # not a registered CiA vendor: a simulator
PRODUCT_CODE = 0x4D430402         # "MC" + 402
REVISION = 0x00010000             # 1.0
ERROR_HISTORY = 8                 # 0x1003 keeps the 8 newest errors (sub 1 = newest)
PDOS = 4                          # RPDO1-4, TPDO1-4
MAP_ENTRIES = 8                   # mapping entries per PDO
I32_MIN, I32_MAX = -(1 << 31), (1 << 31) - 1

RO, RW, CONST = "ro", "rw", "const"


@dataclass(frozen=True)
class Entry:
    index: int
    sub: int
    name: str
    type: str
    access: str
    default: int
    pdo: bool = False
    node_relative: bool = False  # default + node id (COB-IDs)


def _var(index, name, type_, access, default, pdo=False) -> list[Entry]:
    return [Entry(index, 0, name, type_, access, default, pdo)]


def _entries() -> list[Entry]:
    e: list[Entry] = []
    e += _var(0x1000, "Device type", "u32", RO, DEVICE_TYPE)
    e += _var(0x1001, "Error register", "u8", RO, 0, pdo=True)
    e.append(Entry(0x1003, 0, "Pre-defined error field: number of errors", "u8", RW, 0))
    e += [Entry(0x1003, k, f"Pre-defined error field: error {k}", "u32", RO, 0)
          for k in range(1, ERROR_HISTORY + 1)]
    e += _var(0x1005, "COB-ID SYNC", "u32", RW, 0x80)
    e += _var(0x1006, "Communication cycle period", "u32", RW, 0)
    e += [Entry(0x1014, 0, "COB-ID EMCY", "u32", RO, 0x80, node_relative=True)]
    e += [Entry(0x1016, 0, "Consumer heartbeat time: number of entries", "u8", RO, 1),
          Entry(0x1016, 1, "Consumer heartbeat time 1", "u32", RW, 0)]
    e += _var(0x1017, "Producer heartbeat time", "u16", RW, 50)
    e += [Entry(0x1018, 0, "Identity: number of entries", "u8", RO, 4),
          Entry(0x1018, 1, "Identity: vendor-ID", "u32", RO, VENDOR_ID),
          Entry(0x1018, 2, "Identity: product code", "u32", RO, PRODUCT_CODE),
          Entry(0x1018, 3, "Identity: revision number", "u32", RO, REVISION),
          Entry(0x1018, 4, "Identity: serial number", "u32", RO, 0, node_relative=True)]
    for k in range(PDOS):
        n = k + 1
        e += [Entry(0x1400 + k, 0, f"RPDO{n} communication: highest sub-index", "u8", RO, 2),
              Entry(0x1400 + k, 1, f"RPDO{n} communication: COB-ID", "u32", RW,
                    (0 if k == 0 else 0x80000000) | (0x200 + 0x100 * k), node_relative=True),
              Entry(0x1400 + k, 2, f"RPDO{n} communication: transmission type", "u8", RW, 255)]
    for k in range(PDOS):
        n = k + 1
        e += [Entry(0x1600 + k, 0, f"RPDO{n} mapping: number of entries", "u8", RW,
                    2 if k == 0 else 0)]
        e += [Entry(0x1600 + k, s, f"RPDO{n} mapping: entry {s}", "u32", RW,
                    {(0, 1): 0x60400010, (0, 2): 0x607A0020}.get((k, s), 0))
              for s in range(1, MAP_ENTRIES + 1)]
    for k in range(PDOS):
        n = k + 1
        e += [Entry(0x1800 + k, 0, f"TPDO{n} communication: highest sub-index", "u8", RO, 5),
              Entry(0x1800 + k, 1, f"TPDO{n} communication: COB-ID", "u32", RW,
                    0x180 + 0x100 * k, node_relative=True),  # shipped with TPDOs on
              Entry(0x1800 + k, 2, f"TPDO{n} communication: transmission type", "u8", RW, 255),
              Entry(0x1800 + k, 3, f"TPDO{n} communication: inhibit time", "u16", RW, 0),
              Entry(0x1800 + k, 5, f"TPDO{n} communication: event timer", "u16", RW, 0)]
    for k in range(PDOS):
        n = k + 1
        e += [Entry(0x1A00 + k, 0, f"TPDO{n} mapping: number of entries", "u8", RW,
                    2 if k == 0 else 0)]
        e += [Entry(0x1A00 + k, s, f"TPDO{n} mapping: entry {s}", "u32", RW,
                    {(0, 1): 0x60410010, (0, 2): 0x60640020}.get((k, s), 0))
              for s in range(1, MAP_ENTRIES + 1)]
    e += _var(0x603F, "Error code", "u16", RO, 0, pdo=True)
    e += _var(0x6007, "Abort connection option code", "i16", RW, 1)
    e += _var(0x6040, "Controlword", "u16", RW, 0, pdo=True)
    e += _var(0x6041, "Statusword", "u16", RO, 0, pdo=True)
    e += _var(0x605A, "Quick stop option code", "i16", RW, 2)
    e += _var(0x605E, "Fault reaction option code", "i16", RW, 2)
    e += _var(0x6060, "Modes of operation", "i8", RW, 8, pdo=True)
    e += _var(0x6061, "Modes of operation display", "i8", RO, 8, pdo=True)
    e += _var(0x6062, "Position demand value", "i32", RO, 0, pdo=True)
    e += _var(0x6064, "Position actual value", "i32", RO, 0, pdo=True)
    e += _var(0x6065, "Following error window", "u32", RW, 0xFFFFFFFF)
    e += _var(0x6066, "Following error time out", "u16", RW, 0)
    e += _var(0x606C, "Velocity actual value", "i32", RO, 0, pdo=True)
    e += _var(0x607A, "Target position", "i32", RW, 0, pdo=True)
    e += _var(0x607C, "Home offset", "i32", RW, 0)
    e += [Entry(0x607D, 0, "Software position limit: number of entries", "u8", RO, 2),
          Entry(0x607D, 1, "Software position limit: min position limit", "i32", RW, I32_MIN),
          Entry(0x607D, 2, "Software position limit: max position limit", "i32", RW, I32_MAX)]
    e += _var(0x6085, "Quick stop deceleration", "u32", RW, 1_000_000)
    e += _var(0x6098, "Homing method", "i8", RW, 35)
    e += _var(0x60C0, "Interpolation sub mode select", "i16", RW, 0)
    e += [Entry(0x60C1, 0, "Interpolation data record: number of entries", "u8", RO, 1),
          Entry(0x60C1, 1, "Interpolation data record: set-point", "i32", RW, 0, pdo=True)]
    e += [Entry(0x60C2, 0, "Interpolation time period: highest sub-index", "u8", RO, 2),
          Entry(0x60C2, 1, "Interpolation time period: value", "u8", RW, 1),
          Entry(0x60C2, 2, "Interpolation time period: index", "i8", RW, -3)]
    e += _var(0x60F4, "Following error actual value", "i32", RO, 0, pdo=True)
    e += _var(0x6502, "Supported drive modes", "u32", RO, SUPPORTED_MODES)
    return sorted(e, key=lambda x: (x.index, x.sub))


OBJECTS: tuple[Entry, ...] = tuple(_entries())
BY_KEY: dict[tuple[int, int], Entry] = {(x.index, x.sub): x for x in OBJECTS}
BITS = {"u8": 8, "i8": 8, "u16": 16, "i16": 16, "u32": 32, "i32": 32}


def mapping_value(index: int, sub: int) -> int:
    """The PDO mapping entry (index << 16 | sub << 8 | bit length) of a mappable object."""
    return index << 16 | sub << 8 | BITS[BY_KEY[(index, sub)].type]


RPDO_MAPPABLE = frozenset(mapping_value(x.index, x.sub) for x in OBJECTS if x.pdo and x.access == RW)
TPDO_MAPPABLE = frozenset(mapping_value(x.index, x.sub) for x in OBJECTS if x.pdo)


def default_od(node_id: int) -> dict[tuple[int, int], list]:
    """A fresh dictionary ``(index, sub) -> [type, value, access]`` for node ``node_id``."""
    return {(x.index, x.sub): [x.type, x.default + (node_id if x.node_relative else 0), x.access]
            for x in OBJECTS}


def markdown_table() -> str:
    """The object dictionary as the Markdown table of docs/drive-layer.md."""
    lines = ["| index:sub | name | type | access | PDO | default |",
             "|---|---|---|---|---|---|"]
    for x in OBJECTS:
        if x.node_relative:
            default = f"0x{x.default:X} + node" if x.default else "node id"
        elif x.type.startswith("u") and x.default > 9:
            default = f"0x{x.default:X}"
        else:
            default = str(x.default)
        lines.append(f"| 0x{x.index:04X}:{x.sub:02X} | {x.name} | {x.type.upper()} | {x.access} "
                     f"| {'yes' if x.pdo else ''} | {default} |")
    return "\n".join(lines) + "\n"
