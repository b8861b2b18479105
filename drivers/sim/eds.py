"""The simulated drive's electronic data sheet (CiA 306 EDS), made from :mod:`drivers.sim.objects`.

``moldclean-sim.eds`` beside this module is the rendered file (tests check that it is current);
any CANopen tool or master loads it, e.g. ``canopen.RemoteNode(1, EDS_PATH)``. COB-IDs and the
serial number are node-relative (``$NODEID+...``).
"""
from __future__ import annotations

from pathlib import Path

from .objects import OBJECTS, PDOS, PRODUCT_CODE, REVISION, VENDOR_ID, Entry

EDS_PATH = Path(__file__).with_name("moldclean-sim.eds")
DATA_TYPES = {"i8": 0x0002, "i16": 0x0003, "i32": 0x0004, "u8": 0x0005, "u16": 0x0006,
              "u32": 0x0007}
VAR, ARRAY, RECORD = 0x7, 0x8, 0x9
ARRAYS = {0x1003, 0x1016, 0x607D, 0x60C1}  # sub-objects of one type; the others are records
MANDATORY = (0x1000, 0x1001, 0x1018)
BIT_RATES = (10, 20, 50, 125, 250, 500, 800, 1000)
SUPPORTED_RATES = {125, 250, 500, 1000}
# the object names of the complex objects (their sub-objects are named in the table)
GROUP_NAMES = {0x1003: "Pre-defined error field", 0x1016: "Consumer heartbeat time",
               0x1018: "Identity object", 0x607D: "Software position limit",
               0x60C1: "Interpolation data record", 0x60C2: "Interpolation time period"}
for _k in range(PDOS):
    GROUP_NAMES[0x1400 + _k] = f"RPDO{_k + 1} communication parameter"
    GROUP_NAMES[0x1600 + _k] = f"RPDO{_k + 1} mapping parameter"
    GROUP_NAMES[0x1800 + _k] = f"TPDO{_k + 1} communication parameter"
    GROUP_NAMES[0x1A00 + _k] = f"TPDO{_k + 1} mapping parameter"


def _default(e: Entry) -> str:
    if e.node_relative:
        return f"$NODEID+0x{e.default:X}"
    if e.type.startswith("u"):
        return f"0x{e.default:0{int(e.type[1:]) // 4}X}"
    return str(e.default)


def _variable(section: str, e: Entry, name: str) -> list[str]:
    return [f"[{section}]", f"ParameterName={name}", f"ObjectType=0x{VAR:X}",
            f"DataType=0x{DATA_TYPES[e.type]:04X}", f"AccessType={e.access}",
            f"DefaultValue={_default(e)}", f"PDOMapping={int(e.pdo)}", ""]


def render_eds() -> str:
    """The EDS text (CRLF-free, sections in index order)."""
    by_index: dict[int, list[Entry]] = {}
    for e in OBJECTS:
        by_index.setdefault(e.index, []).append(e)
    optional = [i for i in sorted(by_index) if i not in MANDATORY]  # none in 0x2000-0x5FFF
    lines = ["[FileInfo]", "FileName=moldclean-sim.eds", "FileVersion=1", "FileRevision=0",
             "EDSVersion=4.0",
             "Description=moldclean simulated CiA 402 servo drive (CSP, IP, homing, PP)",
             "CreatedBy=moldclean drivers.sim.eds", "",
             "[DeviceInfo]", "VendorName=moldclean (simulator)",
             f"VendorNumber=0x{VENDOR_ID:08X}", "ProductName=moldclean simulated CiA 402 drive",
             f"ProductNumber=0x{PRODUCT_CODE:08X}", f"RevisionNumber=0x{REVISION:08X}",
             "OrderCode=moldclean-sim"]
    lines += [f"BaudRate_{r}={int(r in SUPPORTED_RATES)}" for r in BIT_RATES]
    lines += ["SimpleBootUpMaster=0", "SimpleBootUpSlave=1", "Granularity=8",
              "DynamicChannelsSupported=0", "GroupMessaging=0", f"NrOfRXPDO={PDOS}",
              f"NrOfTXPDO={PDOS}", "LSS_Supported=0", "",
              "[DummyUsage]"] + [f"Dummy000{t}=0" for t in range(1, 8)] + [
              "", "[Comments]", "Lines=0", "",
              "[MandatoryObjects]", f"SupportedObjects={len(MANDATORY)}"]
    lines += [f"{n}=0x{i:04X}" for n, i in enumerate(MANDATORY, 1)]
    lines += ["", "[OptionalObjects]", f"SupportedObjects={len(optional)}"]
    lines += [f"{n}=0x{i:04X}" for n, i in enumerate(optional, 1)]
    lines += ["", "[ManufacturerObjects]", "SupportedObjects=0", ""]
    for index in sorted(by_index):
        subs = by_index[index]
        if len(subs) == 1 and subs[0].sub == 0 and index not in GROUP_NAMES:
            lines += _variable(f"{index:04X}", subs[0], subs[0].name)
            continue
        kind = ARRAY if index in ARRAYS else RECORD
        lines += [f"[{index:04X}]", f"ParameterName={GROUP_NAMES[index]}",
                  f"ObjectType=0x{kind:X}", f"SubNumber={len(subs)}", ""]
        for e in subs:
            name = e.name.split(": ", 1)[-1]
            lines += _variable(f"{index:04X}sub{e.sub:X}", e, name[:1].upper() + name[1:])
    return "\n".join(lines)


def write_eds(path: Path = EDS_PATH) -> Path:
    path.write_text(render_eds())
    return path


if __name__ == "__main__":  # python -m drivers.sim.eds  (re-render the shipped file)
    print(write_eds())
