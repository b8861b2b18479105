"""One simulated CiA 402 drive as a pure event-driven model (no I/O, no threads).

``handle(msg, now)`` and ``tick(now)`` return the frames the drive sends. The owner
(:class:`drivers.sim.drives.SimulatedDrives`) puts it on a real python-can bus.
Times are ``time.monotonic()`` seconds; positions float counts, reported rounded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..protocol import codec
from ..protocol.cia402 import State
from . import pdo
from .cyclic import CyclicBehaviour
from .drive_model import DriveModel
from .objects import RO, RPDO_MAPPABLE, RW, SUPPORTED_MODES, TPDO_MAPPABLE, default_od
from .transfer import ObjectTransfer

__all__ = ["SimNode", "Injection", "error_register_for", "SUPPORTED_MODES", "RPDO_MAPPABLE",
           "TPDO_MAPPABLE", "RO", "RW"]


def _default_od(n: int, heartbeat_ms: int) -> dict[tuple[int, int], list]:
    od = default_od(n)
    od[(0x1017, 0)][1] = heartbeat_ms
    return od


def error_register_for(code: int) -> int:
    reg = 0x01
    hi = code >> 12
    if hi == 0x2:
        reg |= 0x02
    elif hi == 0x3:
        reg |= 0x04
    elif hi == 0x4:
        reg |= 0x08
    elif hi == 0x8 and code & 0x0F00 != 0x0600:
        reg |= 0x10
    elif code & 0xFF00 == 0x8600:
        reg |= 0x20
    return reg


@dataclass
class Injection:
    """Fault injection switches of one node (set from any thread; read by the sim thread)."""

    silent: bool = False
    drop_tpdo: int = 0  # number of TPDOs to drop; -1 = all
    delay_tpdo: int = 0  # send each TPDO this many SYNCs late
    refuse_from: State | None = None  # the node will not leave this state
    stuck_statusword: int | None = None
    mute_sdo: bool = False  # no SDO answers (everything else as usual)
    sdo_abort: int | None = None  # answer every SDO request with this abort code
    sdo_delay_s: float = 0.0  # answer SDO requests this much later (a slow SDO server)


class SimNode(ObjectTransfer, DriveModel, CyclicBehaviour):
    """One simulated CiA 402 drive: dictionary, NMT, EMCY and the frame dispatch here; the SDO
    server and PDOs in :mod:`.transfer`, the 402 behaviour in :mod:`.drive_model`, SYNC and time
    in :mod:`.cyclic`."""

    def __init__(self, node_id: int, *, position: float = 0.0, heartbeat_ms: int = 50,
                 v_max: float = 1e7, a_max: float = 1e9, step_limit: int | None = None,
                 sync_loss_periods: float | None = 3.0, rpdo_loss_syncs: int | None = 3,
                 homing_cycles: int = 20, host_node_id: int = 127,
                 supported_modes: int = SUPPORTED_MODES):
        self.node_id = node_id
        self.supported_modes = supported_modes
        self.heartbeat_ms = heartbeat_ms
        self.od = _default_od(node_id, heartbeat_ms)
        self.pos = float(position)
        self.vel = 0.0
        self.v_max = v_max
        self.a_max = a_max
        self.step_limit = step_limit
        self.sync_loss_periods = sync_loss_periods
        self.rpdo_loss_syncs = rpdo_loss_syncs
        self.homing_cycles = homing_cycles
        self.host_node_id = host_node_id
        self.inject = Injection()
        self.nmt = codec.NmtState.BOOTUP
        self.state = State.NOT_READY_TO_SWITCH_ON
        self.cw = 0
        self.prev_cw = 0
        self.rpdo_latched: dict[int, bytes] = {}  # synchronous RPDO k -> data, acts at SYNC
        self.pending_target: int | None = None  # 0x607A / 0x60C1:01 written since the last SYNC
        self.limit_active = False
        self._layouts: dict[int, tuple] = {}  # PDO mapping object -> pdo.layout(...)
        self._tpdo_last: dict[int, tuple[float, bytes]] = {}  # event TPDO k -> (sent at, data)
        self.target = 0
        self.prev_target: int | None = None
        self.rpdo_missing = 0
        self.fe_since: float | None = None
        self.fe_flag = False
        self.last_sync: float | None = None
        self.last_host_hb: float | None = None
        self.host_hb_lost = False
        self.next_hb = 0.0
        self.last_plant = 0.0
        self.homing_left: int | None = None
        self.homing_done = False
        self.homing_error = False
        self.emcy_log: list[codec.Emcy] = []
        self.tpdo_backlog: list[tuple[int, bytes]] = []
        self.sdo_backlog: list[tuple[float, tuple[int, bytes]]] = []  # (due, frame), slow SDO
        self.sync_count = 0

    def _get(self, index: int, sub: int = 0) -> int:
        return self.od[(index, sub)][1]

    def _msg(self, base: int, data: bytes) -> tuple[int, bytes]:
        return base + self.node_id, data

    @property
    def actual(self) -> int:
        return int(math.floor(self.pos + 0.5))

    @property
    def mode(self) -> int:
        return self._get(0x6060)

    def boot(self, now: float, communication_only: bool = False) -> list[tuple[int, bytes]]:
        """Power-on / NMT reset node: every object to its default; NMT reset communication: the
        communication objects (0x1000-0x1FFF) only. Then boot-up message, PRE-OPERATIONAL."""
        fresh = _default_od(self.node_id, self.heartbeat_ms)
        if communication_only:
            for key, entry in fresh.items():
                if key[0] < 0x2000:
                    self.od[key] = entry
        else:
            self.od = fresh
        self.od[(0x6502, 0)][1] = self.supported_modes
        self._layouts.clear()
        self._tpdo_last.clear()
        self.rpdo_latched = {}
        self.pending_target = None
        self.nmt = codec.NmtState.PRE_OPERATIONAL
        if self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self.state = State.SWITCH_ON_DISABLED
        self.last_sync = None
        self.last_host_hb = None
        self.host_hb_lost = False
        self.next_hb = now + self._get(0x1017) / 1000
        self.last_plant = now
        if self.inject.silent:
            return []
        return [self._msg(codec.HEARTBEAT_BASE, codec.encode_heartbeat(codec.NmtState.BOOTUP))]

    def fault(self, code: int, now: float, register: int | None = None,
              vendor: bytes = b"\0" * 5, enter_fault: bool = True) -> list[tuple[int, bytes]]:
        reg = error_register_for(code) if register is None else register
        self.od[(0x603F, 0)][1] = code
        self.od[(0x1001, 0)][1] = reg
        pdo.push_error(self.od, code)
        out = []
        em = codec.encode_emcy(code, reg, vendor)
        self.emcy_log.append(codec.decode_emcy(em))
        if not self.inject.silent:
            out.append(self._msg(codec.EMCY_BASE, em))
        if enter_fault and self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self.state = State.FAULT_REACTION_ACTIVE
            self.homing_left = None
        return out

    def handle(self, can_id: int, data: bytes, now: float) -> list[tuple[int, bytes]]:
        if can_id == codec.NMT_ID:
            return self._nmt(data, now)
        if can_id == codec.SYNC_ID:
            return self._sync(data, now)
        if 0x200 <= can_id < 0x600 and can_id & 0x7F == self.node_id and not can_id & 0x80:
            return self._rpdo((can_id - 0x200) >> 8, data, now)
        if can_id == codec.SDO_RX_BASE + self.node_id:
            if self.nmt == codec.NmtState.STOPPED or self.inject.silent or self.inject.mute_sdo:
                return []
            if self.inject.sdo_abort is not None:
                req = codec.decode_sdo_request(data)
                answer = self._msg(codec.SDO_TX_BASE, codec.encode_sdo_abort(
                    req.index, req.subindex, self.inject.sdo_abort))
            else:
                effects: list[tuple[int, bytes]] = []
                answer = self._msg(codec.SDO_TX_BASE, self._sdo(data, now, effects))
                if effects:  # e.g. the EMCY "error reset" of a fault reset written by SDO
                    if self.inject.sdo_delay_s > 0:
                        self.sdo_backlog.append((now + self.inject.sdo_delay_s, answer))
                        return effects
                    return [answer] + effects
            if self.inject.sdo_delay_s > 0:
                self.sdo_backlog.append((now + self.inject.sdo_delay_s, answer))
                return []
            return [answer]
        if can_id == codec.HEARTBEAT_BASE + self.consumed_node:
            self.last_host_hb = now
            self.host_hb_lost = False
        return []

    def _nmt(self, data: bytes, now: float) -> list[tuple[int, bytes]]:
        try:
            cmd, node = codec.decode_nmt(data)
        except ValueError:
            return []
        if node not in (0, self.node_id):
            return []
        if cmd in (codec.NmtCommand.RESET_COMMUNICATION, codec.NmtCommand.RESET_NODE):
            return self.boot(now, communication_only=cmd == codec.NmtCommand.RESET_COMMUNICATION)
        if cmd == codec.NmtCommand.START:
            self.nmt = codec.NmtState.OPERATIONAL
        elif cmd == codec.NmtCommand.STOP:
            self.nmt = codec.NmtState.STOPPED
        elif cmd == codec.NmtCommand.ENTER_PRE_OPERATIONAL:
            self.nmt = codec.NmtState.PRE_OPERATIONAL
        return []

    @property
    def consumed_node(self) -> int:
        """The node whose heartbeat 0x1016:01 consumes (the host's id while it is 0)."""
        return (self._get(0x1016, 1) >> 16) & 0x7F or self.host_node_id
