"""One simulated CiA 402 drive as a pure event-driven model (no I/O, no threads).

``handle(msg, now)`` and ``tick(now)`` return the frames the drive sends. The owner
(:class:`drivers.sim.drives.SimulatedDrives`) puts it on a real python-can bus.
Times are ``time.monotonic()`` seconds; positions float counts, reported rounded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from ..protocol import codec
from ..protocol.cia402 import (CW_OMS4, SW_OMS12, SW_OMS13, SW_REMOTE, SW_TARGET_REACHED,
                               STATE_CODE, TRANSITIONS, Command, State, decode_controlword)
from . import pdo
from .objects import PDOS, RO, RW, RPDO_MAPPABLE, SUPPORTED_MODES, TPDO_MAPPABLE, default_od

__all__ = ["SimNode", "Injection", "error_register_for", "SUPPORTED_MODES", "RPDO_MAPPABLE",
           "TPDO_MAPPABLE", "RO", "RW"]

HOMING_METHODS = set(range(1, 36)) | {37}
SW_INTERNAL_LIMIT = 0x0800  # statusword bit 11: a target was clamped to 0x607D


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


class SimNode:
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

    # --- helpers ------------------------------------------------------------------------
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

    @property
    def follows_target(self) -> bool:
        """Whether a received target is applied at the SYNC: CSP (8) whenever Operation
        Enabled; IP (7, linear) only while controlword bit 4 "enable interpolation" is set,
        otherwise the drive holds its position."""
        return self.state == State.OPERATION_ENABLED and (
            self.mode == 8 or (self.mode == 7 and bool(self.cw & CW_OMS4)))

    def statusword(self) -> int:
        if self.inject.stuck_statusword is not None:
            return self.inject.stuck_statusword
        sw = STATE_CODE.get(self.state, 0) | SW_REMOTE
        if self.limit_active:
            sw |= SW_INTERNAL_LIMIT
        if self.state == State.OPERATION_ENABLED:
            if self.follows_target:
                sw |= SW_OMS12  # CSP: follows the target; IP: interpolation active
                if self.fe_flag and self.mode == 8:
                    sw |= SW_OMS13
                if abs(self.target - self.pos) < 1.0 and abs(self.vel) < 1.0:
                    sw |= SW_TARGET_REACHED
            elif self.mode == 6:
                if self.homing_done:
                    sw |= SW_OMS12 | SW_TARGET_REACHED
                if self.homing_error:
                    sw |= SW_OMS13
        return sw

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

    # --- frame handling -----------------------------------------------------------------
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

    def read_object(self, key: tuple[int, int]) -> int:
        """An object's present value: the dictionary's, or the model's for the values the drive
        computes (statusword, position actual / demand, velocity actual, following error)."""
        if key == (0x6041, 0):
            return self.statusword()
        if key == (0x6064, 0):
            return self.actual
        if key == (0x606C, 0):
            return int(round(self.vel))
        if key == (0x6062, 0):
            return int(round(self.target)) if self.follows_target else self.actual
        if key == (0x60F4, 0):
            return int(round(self.target - self.pos)) if self.follows_target else 0
        return self.od[key][1]

    def write_object(self, key: tuple[int, int], value: int, now: float, out: list) -> None:
        """Store a value that arrived by SDO or by PDO and act on it, the same way for both:
        the controlword runs the state machine, a target waits for the next SYNC."""
        self.od[key][1] = value
        index = key[0]
        if key == (0x6040, 0):
            self._controlword(value, now, out)
        elif key in ((0x607A, 0), (0x60C1, 1)):
            self.pending_target = value
        elif key == (0x6060, 0):
            self.od[(0x6061, 0)][1] = value
            self.homing_done = self.homing_error = False
            self.homing_left = None
        elif key == (0x1003, 0):
            pdo.clear_errors(self.od)
        elif pdo.is_map(index):
            self._layouts.pop(index, None)
        elif pdo.is_tpdo_comm(index):
            self._tpdo_last.pop(index & 0xF, None)

    def _layout(self, map_index: int) -> tuple:
        lay = self._layouts.get(map_index)
        if lay is None:
            lay = self._layouts[map_index] = pdo.layout(self.od, map_index)
        return lay

    def _rpdo(self, k: int, data: bytes, now: float) -> list[tuple[int, bytes]]:
        """RPDO k+1 received: synchronous types (0-240) act at the next SYNC, 254/255 at once."""
        if (k >= PDOS or self.nmt != codec.NmtState.OPERATIONAL
                or self._get(0x1400 + k, 1) & pdo.PDO_INVALID):
            return []
        st, _ = self._layout(0x1600 + k)
        if len(data) != st.size:
            return self.fault(0x8210 if len(data) < st.size else 0x8220, now, enter_fault=False)
        if self._get(0x1400 + k, 2) <= 240:
            self.rpdo_latched[k] = data
            return []
        out: list[tuple[int, bytes]] = []
        self._apply_rpdo(k, data, now, out)
        return out

    def _apply_rpdo(self, k: int, data: bytes, now: float, out: list) -> None:
        st, keys = self._layout(0x1600 + k)
        for key, value in zip(keys, st.unpack(data)):
            self.write_object(key, value, now, out)

    def _tpdo_data(self, k: int) -> bytes:
        st, keys = self._layout(0x1A00 + k)
        return st.pack(*[self.read_object(key) for key in keys])

    def _sdo(self, data: bytes, now: float, out: list) -> bytes:
        req = codec.decode_sdo_request(data)
        key = (req.index, req.subindex)
        if req.kind not in ("download", "upload"):
            return codec.encode_sdo_abort(req.index, req.subindex, 0x05040001)
        if key not in self.od:
            code = 0x06090011 if any(i == req.index for i, _ in self.od) else 0x06020000
            return codec.encode_sdo_abort(req.index, req.subindex, code)
        type_, _, access = self.od[key]
        if req.kind == "upload":
            return codec.encode_sdo_upload_response(req.index, req.subindex,
                                                    codec.pack_value(self.read_object(key), type_))
        if access != RW:
            return codec.encode_sdo_abort(req.index, req.subindex, 0x06010002)
        size = len(codec.pack_value(0, type_))
        if len(req.data) != size:
            return codec.encode_sdo_abort(req.index, req.subindex, 0x06070010)
        new = codec.unpack_value(req.data, type_)
        abort = pdo.check_write(self.od, self.node_id, req.index, req.subindex, new)
        if abort:
            return codec.encode_sdo_abort(req.index, req.subindex, abort)
        self.write_object(key, new, now, out)
        return codec.encode_sdo_download_response(req.index, req.subindex)

    # --- cyclic behaviour ---------------------------------------------------------------
    def _sync(self, data: bytes, now: float) -> list[tuple[int, bytes]]:
        out: list[tuple[int, bytes]] = []
        if self.nmt != codec.NmtState.OPERATIONAL:
            return out
        if data:
            out += self.fault(0x8240, now, enter_fault=False)
        self.sync_count += 1
        period = self._get(0x1006) / 1e6 or 0.004
        self.last_sync = now
        if self.rpdo_latched:  # the last synchronous RPDOs received act now, in PDO order
            latched, self.rpdo_latched = self.rpdo_latched, {}
            self.rpdo_missing = 0
            for k in sorted(latched):
                self._apply_rpdo(k, latched[k], now, out)
        elif any(not self._get(0x1400 + k, 1) & pdo.PDO_INVALID and self._get(0x1400 + k, 2) <= 240
                 for k in range(PDOS)):
            self.rpdo_missing += 1
            if (self.state == State.OPERATION_ENABLED and self.rpdo_loss_syncs is not None
                    and self.rpdo_missing >= self.rpdo_loss_syncs):
                out += self.fault(0x8250, now)
        new_target, self.pending_target = self.pending_target, None  # by PDO or SDO
        following = self.follows_target
        if following:
            if new_target is not None:
                lo, hi = self._get(0x607D, 1), self._get(0x607D, 2)
                self.limit_active = not lo <= new_target <= hi and lo <= hi
                if self.limit_active:
                    new_target = min(max(new_target, lo), hi)
                if (self.step_limit is not None and self.prev_target is not None
                        and abs(new_target - self.prev_target) > self.step_limit):
                    out += self.fault(0xFF01, now, vendor=abs(new_target - self.prev_target)
                                      .to_bytes(4, "little", signed=False)[:4] + b"\0")
                    following = False
                else:
                    self.target = new_target
            if following:
                self.prev_target = self.target
                self._follow(self.target, period)
                self._fe_monitor(now, out)
        else:
            self.prev_target = None
            self.target = self.actual
            self._autonomous(period, now, out)
            if self.state == State.OPERATION_ENABLED and self.mode == 6:
                self._homing_step()
        self.last_plant = now
        self.trace_value = self.target if following else self.actual
        for k in range(PDOS):  # synchronous TPDOs: every n-th SYNC (1-240) or on change (0)
            cob = self._get(0x1800 + k, 1)
            tt = self._get(0x1800 + k, 2)
            if cob & pdo.PDO_INVALID or tt > 240 or (tt and self.sync_count % tt):
                continue
            tpdo = self._tpdo_data(k)
            if tt == 0:
                if self._tpdo_last.get(k, (0.0, None))[1] == tpdo:
                    continue
                self._tpdo_last[k] = (now, tpdo)
            if k == 0:  # TPDO1 goes through the injection switches (delay, drop)
                self.tpdo_backlog.append((self.sync_count + self.inject.delay_tpdo, tpdo))
            elif not self.inject.silent:
                out.append((cob & 0x7FF, tpdo))
        ready = [f for due, f in self.tpdo_backlog if due <= self.sync_count]
        self.tpdo_backlog = [(d, f) for d, f in self.tpdo_backlog if d > self.sync_count]
        for data_ in ready:
            if self.inject.silent:
                continue
            if self.inject.drop_tpdo:
                if self.inject.drop_tpdo > 0:
                    self.inject.drop_tpdo -= 1
                continue
            out.append((self._get(0x1800, 1) & 0x7FF, data_))
        return out

    def _controlword(self, cw: int, now: float, out: list) -> None:
        cmd = decode_controlword(cw, self.prev_cw)
        prev_bit4 = self.prev_cw & CW_OMS4
        self.prev_cw = cw
        self.cw = cw
        if self.inject.refuse_from is not None and self.state == self.inject.refuse_from:
            return
        nxt = TRANSITIONS.get((self.state, cmd))
        if (self.state == State.QUICK_STOP_ACTIVE and cmd == Command.ENABLE_OPERATION
                and self._get(0x605A) not in (5, 6, 7, 8)):
            nxt = None
        if nxt is not None:
            if self.state == State.FAULT and nxt == State.SWITCH_ON_DISABLED:
                self.od[(0x603F, 0)][1] = 0
                self.od[(0x1001, 0)][1] = 0
                self.fe_flag = False
                if not self.inject.silent:
                    out.append(self._msg(codec.EMCY_BASE, codec.encode_emcy(0, 0)))
            if nxt == State.OPERATION_ENABLED:
                self.target = self.actual
                self.prev_target = None
                self.fe_since = None
            self.state = nxt
        if self.state == State.OPERATION_ENABLED and self.mode == 6 and cw & CW_OMS4 and not prev_bit4:
            method = self._get(0x6098)
            self.homing_done = False
            self.homing_error = method not in HOMING_METHODS
            if not self.homing_error:
                self.homing_left = 1 if method in (35, 37) else self.homing_cycles

    def _homing_step(self) -> None:
        if self.homing_left is None:
            return
        self.homing_left -= 1
        if self.homing_left <= 0:
            self.pos = float(self._get(0x607C))  # the reference is redefined at the home point
            self.vel = 0.0
            self.homing_left = None
            self.homing_done = True

    def _follow(self, target: float, dt: float) -> None:
        v_des = (target - self.pos) / dt
        a = self.a_max * dt
        v = min(max(v_des, self.vel - a), self.vel + a)
        v = min(max(v, -self.v_max), self.v_max)
        self.pos += v * dt
        self.vel = v

    def _fe_monitor(self, now: float, out: list) -> None:
        window = self._get(0x6065)
        err = abs(self.target - self.pos)
        if window != 0xFFFFFFFF and err > window:
            self.fe_flag = True
            if self.fe_since is None:
                self.fe_since = now
            if now - self.fe_since >= self._get(0x6066) / 1000:
                out += self.fault(0x8611, now)
        else:
            self.fe_flag = False
            self.fe_since = None

    def _autonomous(self, dt: float, now: float, out: list) -> None:
        """Quick stop / fault reaction ramps at 0x6085, then the follow-up state."""
        if self.state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            # exact constant deceleration at 0x6085 over dt (stopping within dt if it can)
            dec = float(self._get(0x6085))
            v = self.vel
            dv = min(abs(v), dec * dt)
            t = dv / dec if dec > 0 else dt
            self.pos += math.copysign(abs(v) * t - 0.5 * dec * t * t, v)
            v = 0.0 if dv >= abs(v) else v - math.copysign(dv, v)
            self.vel = v
            if v == 0.0:
                if self.state == State.FAULT_REACTION_ACTIVE:
                    self.state = State.FAULT
                elif self._get(0x605A) in (1, 2, 3, 4):
                    self.state = State.SWITCH_ON_DISABLED
        elif self.state != State.OPERATION_ENABLED:
            self.vel = 0.0

    def tick(self, now: float) -> list[tuple[int, bytes]]:
        """Time-driven behaviour: heartbeat producer, host heartbeat consumer (-> 0x6007),
        SYNC-loss monitor, and the autonomous ramps when no SYNC drives the model."""
        out: list[tuple[int, bytes]] = []
        if self.nmt == codec.NmtState.BOOTUP:
            return out
        if self.sdo_backlog and min(d for d, _ in self.sdo_backlog) <= now:
            out += [f for due, f in self.sdo_backlog if due <= now]
            self.sdo_backlog = [(due, f) for due, f in self.sdo_backlog if due > now]
        hb = self._get(0x1017)
        if hb and now >= self.next_hb:
            self.next_hb += hb / 1000  # keeps its phase; after a gap, one now and then on time
            if self.next_hb <= now:
                self.next_hb = now + hb / 1000
            if not self.inject.silent:
                out.append(self._msg(codec.HEARTBEAT_BASE, codec.encode_heartbeat(self.nmt)))
        consumer = self._get(0x1016, 1)
        timeout = (consumer & 0xFFFF) / 1000
        if (consumer & 0xFFFF and self.last_host_hb is not None
                and not self.host_hb_lost and now - self.last_host_hb > timeout):
            self.host_hb_lost = True
            out += self._abort_connection(0x8130, now)
        period = self._get(0x1006) / 1e6
        if self._watching_sync() and now - self.last_sync > self.sync_loss_periods * period:
            self.last_sync = None
            out += self.fault(0x8100, now)
        if self.state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            if self.last_sync is None or now - self.last_sync > 2 * (period or 0.004):
                dt = now - self.last_plant
                if dt > 0:
                    self._autonomous(dt, now, out)
                    self.last_plant = now
        out += self._event_tpdos(now)
        return out

    def _watching_sync(self) -> bool:
        """Whether the SYNC-loss monitor runs (one rule for :meth:`tick`, which faults, and
        :meth:`next_due`, which wakes for it: a wake-up for work tick() will not do would spin
        the simulator's thread)."""
        return (self.sync_loss_periods is not None and bool(self._get(0x1006))
                and self.last_sync is not None and self.state == State.OPERATION_ENABLED
                and self.nmt == codec.NmtState.OPERATIONAL)

    def _event_tpdo_slots(self) -> list[tuple[int, int, float, float, bytes]]:
        """The event-driven TPDOs (transmission type 254/255) that transmit now: ``(k, COB-ID,
        inhibit s, event timer s, data)`` for each valid, mapped one while the node is operational
        and not silenced (one rule for :meth:`tick` and :meth:`next_due`)."""
        if self.nmt != codec.NmtState.OPERATIONAL or self.inject.silent:
            return []
        slots = []
        for k in range(PDOS):
            cob = self._get(0x1800 + k, 1)
            if cob & pdo.PDO_INVALID or self._get(0x1800 + k, 2) < 254:
                continue
            data = self._tpdo_data(k)
            if data:  # something mapped
                slots.append((k, cob & 0x7FF, self._get(0x1800 + k, 3) / 10_000,
                              self._get(0x1800 + k, 5) / 1000, data))
        return slots

    def _event_tpdos(self, now: float) -> list[tuple[int, bytes]]:
        """Event-driven TPDOs (transmission type 254/255): sent when the mapped data change, no
        sooner than the inhibit time (sub 3, 100 µs) after the last one, and at least every
        event timer (sub 5, ms; 0 = on change only)."""
        out = []
        for k, cob, inhibit, timer, data in self._event_tpdo_slots():
            sent_at, last = self._tpdo_last.get(k, (-1e9, None))
            if now - sent_at < inhibit:
                continue
            if data != last or (timer and now - sent_at >= timer):
                self._tpdo_last[k] = (now, data)
                out.append((cob, data))
        return out

    def next_due(self, now: float) -> float:
        """When :meth:`tick` next has something to do (the owner may sleep until then or until
        a frame arrives): heartbeat, host heartbeat timeout, SYNC-loss limit, a running ramp."""
        due = [now + 0.1]
        if self.nmt == codec.NmtState.BOOTUP:
            return due[0]
        if self.sdo_backlog:
            due.append(min(d for d, _ in self.sdo_backlog))
        if self._get(0x1017):
            due.append(self.next_hb)
        consumer = self._get(0x1016, 1)
        if consumer & 0xFFFF and self.last_host_hb is not None and not self.host_hb_lost:
            due.append(self.last_host_hb + (consumer & 0xFFFF) / 1000 + 1e-4)
        for k, _, inhibit, timer, data in self._event_tpdo_slots():
            sent_at, last = self._tpdo_last.get(k, (-1e9, None))
            if data != last:  # a change waits for the inhibit time
                due.append(sent_at + inhibit)
            elif timer:
                due.append(sent_at + timer)
        if self._watching_sync():
            due.append(self.last_sync + self.sync_loss_periods * self._get(0x1006) / 1e6 + 1e-4)
        if self.state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            due.append(now + 0.002)
        return min(due)

    def _abort_connection(self, code: int, now: float) -> list[tuple[int, bytes]]:
        option = self._get(0x6007)
        out = self.fault(code, now, enter_fault=option == 1)
        if option == 2:
            self.state = State.SWITCH_ON_DISABLED
            self.vel = 0.0
        elif option == 3 and self.state == State.OPERATION_ENABLED:
            self.state = State.QUICK_STOP_ACTIVE
        return out
