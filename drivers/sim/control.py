"""Remote control of :class:`~drivers.sim.drives.SimulatedDrives` over the CAN bus itself.

When the simulator runs in another process (``moldclean drives-sim --control``), tests inject
faults and read the drives' state with frames on the same bus. Control frames use 29-bit
(extended) identifiers, which a CANopen host never sees (it filters 11-bit IDs) and which no
CANopen node sends::

    request   base | cmd << 8 | node           base = DEFAULT_CONTROL_BASE (low 16 bits zero)
    reply     base | (cmd | 0x80) << 8 | node  sent by the simulator thread once applied
    refusal   base | 0xFF << 8 | node          data = [cmd, reason]  (unknown node/command, bad data)

Requests are handled by the simulator thread in bus order with the other frames, so an
injection takes effect between two SYNCs; every setting reply carries the simulator's SYNC index
(trace numbering, i32) at which it was applied.

========  ===============  ===========================================  =========================
cmd       name             request data                                 reply data
========  ===============  ===========================================  =========================
0x00      PING             -                                            sync i32
0x01      SILENCE          u8 0/1                                       sync i32
0x02      DROP_TPDO        i32 count (-1 = all, 0 = clear)              sync i32
0x03      DELAY_TPDO       u16 SYNCs                                    sync i32
0x04      EMCY             u16 code, u8 register, 5 vendor bytes        sync i32
                           (DLC 2: register from the code, vendor 0)
0x05      EMCY_NO_FAULT    as EMCY; the drive does not enter Fault      sync i32
0x06      REFUSE           u8 index in ``list(State)``; 0xFF = none     sync i32
0x07      STUCK_SW         u16 statusword; DLC 0 = normal               sync i32
0x08      STEP_LIMIT       u32 counts; DLC 0 = no limit                 sync i32
0x10      REPORT           -                                            u8 state index, u8 NMT,
                                                                        u16 statusword, i32 actual
0x11      REPORT_FAULT     -                                            u16 last EMCY code,
                                                                        u16 EMCY count, u16 0x603F,
                                                                        u8 0x1001
========  ===============  ===========================================  =========================
"""
from __future__ import annotations

import struct
import time
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum

import can

from ..protocol import codec
from ..protocol.cia402 import State
from ..transport.virtual_io import open_can
from .node import SimNode

DEFAULT_CONTROL_BASE = 0x1D5C0000
BASE_MASK = 0x1FFF0000
REPLY_FLAG = 0x80
REFUSED = 0xFF
STATES = tuple(State)


class Cmd(IntEnum):
    PING = 0x00
    SILENCE = 0x01
    DROP_TPDO = 0x02
    DELAY_TPDO = 0x03
    EMCY = 0x04
    EMCY_NO_FAULT = 0x05
    REFUSE = 0x06
    STUCK_SW = 0x07
    STEP_LIMIT = 0x08
    REPORT = 0x10
    REPORT_FAULT = 0x11


class Refusal(IntEnum):
    UNKNOWN_NODE = 1
    UNKNOWN_COMMAND = 2
    BAD_DATA = 3


@dataclass(frozen=True)
class NodeReport:
    """What REPORT returns: the drive's CiA 402 state, NMT state, statusword, position actual."""

    node_id: int
    state: State
    nmt: codec.NmtState
    statusword: int
    actual: int


@dataclass(frozen=True)
class FaultReport:
    """What REPORT_FAULT returns (``last_emcy`` 0 when the drive never sent an EMCY)."""

    node_id: int
    last_emcy: int
    emcy_count: int
    error_code_603f: int
    error_register: int


class SimControlError(RuntimeError):
    """The simulator refused a control request or did not answer in time."""


def validate_base(base: int) -> int:
    if not 0 <= base <= 0x1FFFFFFF or base & ~BASE_MASK:
        raise ValueError(f"control base 0x{base:X} must be a 29-bit ID with its low 16 bits zero")
    return base


def reply_filters(base: int = DEFAULT_CONTROL_BASE) -> list[dict]:
    """python-can receive filters that pass the simulator's replies (and refusals) only."""
    return [{"can_id": validate_base(base) | 0x8000, "can_mask": BASE_MASK | 0x8000,
             "extended": True}]


# --- simulator side (runs in the simulator thread, under its lock) ---------------------------
def handle(nodes: Mapping[int, SimNode], sync_index: int, can_id: int, data: bytes,
           now: float) -> tuple[list[tuple[int, bytes]], tuple[int, bytes]]:
    """Apply one control request to the simulator's ``nodes`` (its SYNC index is
    ``sync_index``). Returns the CANopen frames to send first (an injected EMCY leaves before
    the next SYNC's TPDO) and the reply frame ``(29-bit id, data)``."""
    base = can_id & BASE_MASK
    cmd = (can_id >> 8) & 0xFF
    node_id = can_id & 0xFF

    def refuse(reason: Refusal) -> tuple[list[tuple[int, bytes]], tuple[int, bytes]]:
        return [], (base | REFUSED << 8 | node_id, bytes([cmd, reason]))

    try:
        command = Cmd(cmd)
    except ValueError:
        return refuse(Refusal.UNKNOWN_COMMAND)
    reply_id = base | (cmd | REPLY_FLAG) << 8 | node_id
    if command == Cmd.PING:
        return [], (reply_id, struct.pack("<i", sync_index))
    node = nodes.get(node_id)
    if node is None:
        return refuse(Refusal.UNKNOWN_NODE)
    try:
        if command == Cmd.REPORT:
            st = node.state
            return [], (reply_id, struct.pack("<BBHi", STATES.index(st), int(node.nmt),
                                              node.statusword() & 0xFFFF, node.actual))
        if command == Cmd.REPORT_FAULT:
            last = node.emcy_log[-1].code if node.emcy_log else 0
            return [], (reply_id, struct.pack("<HHHB", last, min(len(node.emcy_log), 0xFFFF),
                                              node._get(0x603F), node._get(0x1001)))
        frames = _apply(node, command, data, now)
    except (struct.error, IndexError, ValueError):
        return refuse(Refusal.BAD_DATA)
    return frames, (reply_id, struct.pack("<i", sync_index))


def _apply(node: SimNode, command: Cmd, data: bytes, now: float) -> list[tuple[int, bytes]]:
    """Set one injection of ``node`` (the same switches as SimulatedDrives' methods)."""
    inject = node.inject
    if command == Cmd.SILENCE:
        (flag,) = struct.unpack("<B", data)
        inject.silent = bool(flag)
    elif command == Cmd.DROP_TPDO:
        (count,) = struct.unpack("<i", data)
        inject.drop_tpdo = count
    elif command == Cmd.DELAY_TPDO:
        (syncs,) = struct.unpack("<H", data)
        inject.delay_tpdo = syncs
    elif command in (Cmd.EMCY, Cmd.EMCY_NO_FAULT):
        if len(data) == 2:
            (code,) = struct.unpack("<H", data)
            register, vendor = None, b"\0" * 5
        else:
            code, register = struct.unpack_from("<HB", data)
            vendor = bytes(data[3:8])
            if len(data) != 8:
                raise ValueError("EMCY control data must be 2 or 8 bytes")
        # Applied here, in the simulator thread, so the EMCY leaves before the next SYNC's TPDO.
        return node.fault(code, now, register, vendor, enter_fault=command == Cmd.EMCY)
    elif command == Cmd.REFUSE:
        (index,) = struct.unpack("<B", data)
        inject.refuse_from = None if index == 0xFF else STATES[index]
    elif command == Cmd.STUCK_SW:
        inject.stuck_statusword = None if not data else struct.unpack("<H", data)[0]
    elif command == Cmd.STEP_LIMIT:
        node.step_limit = None if not data else struct.unpack("<I", data)[0]
    return []


def _name(cmd: int) -> str:
    try:
        return Cmd(cmd).name
    except ValueError:
        return f"command 0x{cmd:02X}"


# --- client side (any process on the bus) ----------------------------------------------------
class SimControl:
    """Client of the control protocol on ``bus`` (borrowed; open it with :func:`reply_filters`
    so only replies are queued) or on ``(interface, channel)`` (owned, filtered)."""

    def __init__(self, bus: can.BusABC | tuple[str, str], base: int = DEFAULT_CONTROL_BASE,
                 timeout_s: float = 2.0):
        self.base = validate_base(base)
        self.timeout_s = timeout_s
        if isinstance(bus, tuple):
            interface, channel = bus
            self.bus = open_can(interface, channel, can_filters=reply_filters(base))
            self._owned = True
        else:
            self.bus = bus
            self._owned = False

    def close(self) -> None:
        if self._owned:
            self.bus.shutdown()

    def __enter__(self) -> SimControl:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def request(self, cmd: Cmd, node_id: int, data: bytes = b"") -> bytes:
        """Send one request and return the reply's data; :class:`SimControlError` on a refusal
        or when no reply comes within ``timeout_s``."""
        while self.bus.recv(timeout=0) is not None:  # stale replies of an earlier timeout
            pass
        self.bus.send(can.Message(arbitration_id=self.base | int(cmd) << 8 | node_id,
                                  data=data, is_extended_id=True))
        want = self.base | (int(cmd) | REPLY_FLAG) << 8 | node_id
        refused = self.base | REFUSED << 8 | node_id
        deadline = time.monotonic() + self.timeout_s
        while (left := deadline - time.monotonic()) > 0:
            msg = self.bus.recv(timeout=left)
            if msg is None:
                break
            if not msg.is_extended_id:
                continue
            if msg.arbitration_id == want:
                return bytes(msg.data)
            if msg.arbitration_id == refused and msg.data and msg.data[0] == int(cmd):
                reason = Refusal(msg.data[1]).name if len(msg.data) > 1 else "?"
                raise SimControlError(f"simulator refused {_name(cmd)} for node {node_id}: {reason}")
        raise SimControlError(f"no reply to {_name(cmd)} for node {node_id} within "
                              f"{self.timeout_s} s (is the simulator running with --control?)")

    def _sync(self, cmd: Cmd, node_id: int, data: bytes = b"") -> int:
        return struct.unpack("<i", self.request(cmd, node_id, data))[0]

    def ping(self) -> int:
        """The simulator's current SYNC index (-1 before the first SYNC)."""
        return self._sync(Cmd.PING, 0)

    def silence(self, node_id: int, silent: bool = True) -> int:
        return self._sync(Cmd.SILENCE, node_id, struct.pack("<B", int(silent)))

    def drop_tpdo(self, node_id: int, count: int = -1) -> int:
        return self._sync(Cmd.DROP_TPDO, node_id, struct.pack("<i", count))

    def delay_tpdo(self, node_id: int, syncs: int) -> int:
        return self._sync(Cmd.DELAY_TPDO, node_id, struct.pack("<H", syncs))

    def raise_emcy(self, node_id: int, code: int, register: int | None = None,
                   vendor: bytes = b"\0" * 5, fault: bool = True) -> int:
        cmd = Cmd.EMCY if fault else Cmd.EMCY_NO_FAULT
        if register is None:
            if any(vendor):
                raise ValueError("vendor bytes need an explicit register")
            return self._sync(cmd, node_id, struct.pack("<H", code))
        if len(vendor) != 5:
            raise ValueError("EMCY vendor field must be 5 bytes")
        return self._sync(cmd, node_id, struct.pack("<HB", code, register) + bytes(vendor))

    def refuse_transition(self, node_id: int, state: State | None) -> int:
        index = 0xFF if state is None else STATES.index(state)
        return self._sync(Cmd.REFUSE, node_id, struct.pack("<B", index))

    def stuck_statusword(self, node_id: int, value: int | None) -> int:
        return self._sync(Cmd.STUCK_SW, node_id, b"" if value is None else struct.pack("<H", value))

    def set_step_limit(self, node_id: int, counts: int | None) -> int:
        return self._sync(Cmd.STEP_LIMIT, node_id,
                          b"" if counts is None else struct.pack("<I", counts))

    def report(self, node_id: int) -> NodeReport:
        st, nmt, sw, actual = struct.unpack("<BBHi", self.request(Cmd.REPORT, node_id))
        return NodeReport(node_id, STATES[st], codec.NmtState(nmt), sw, actual)

    def fault_report(self, node_id: int) -> FaultReport:
        last, count, e603f, reg = struct.unpack("<HHHB", self.request(Cmd.REPORT_FAULT, node_id))
        return FaultReport(node_id, last, count, e603f, reg)

    def wait_for(self, predicate, timeout_s: float, poll_s: float = 0.02):
        """Ask ``predicate()`` (which may call :meth:`report`) until it returns a truthy value
        or ``timeout_s`` passes; returns the last value. Each poll is a request/reply round trip."""
        deadline = time.monotonic() + timeout_s
        while True:
            value = predicate()
            if value or time.monotonic() >= deadline:
                return value
            time.sleep(poll_s)
