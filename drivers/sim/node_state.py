"""The state of one simulated CiA 402 drive and what every layer of it uses: the object
dictionary and its reads, the frame helper, the fault (EMCY, 0x603F, 0x1001, 0x1003) and the
fault-injection switches. The bottom layer of :class:`drivers.sim.node.SimNode`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..protocol import codec
from ..protocol.cia402 import State
from . import pdo
from .objects import SUPPORTED_MODES, default_od


def default_node_od(n: int, heartbeat_ms: int) -> dict[tuple[int, int], list]:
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


class NodeState:
    """A simulated drive's state: its dictionary, NMT and 402 state, plant, PDO and heartbeat
    bookkeeping, the injections. Positions float counts, times ``time.monotonic()`` seconds."""

    def __init__(self, node_id: int, *, position: float = 0.0, heartbeat_ms: int = 50,
                 v_max: float = 1e7, a_max: float = 1e9, step_limit: int | None = None,
                 sync_loss_periods: float | None = 3.0, rpdo_loss_syncs: int | None = 3,
                 homing_cycles: int = 20, host_node_id: int = 127,
                 supported_modes: int = SUPPORTED_MODES):
        self.node_id = node_id
        self.supported_modes = supported_modes
        self.heartbeat_ms = heartbeat_ms
        self.od = default_node_od(node_id, heartbeat_ms)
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

