"""One simulated CiA 402 drive as a pure event-driven model (no I/O, no threads).

``handle(msg, now)`` and ``tick(now)`` return the frames the drive sends. The owner
(:class:`drivers.sim.drives.SimulatedDrives`) puts it on a real python-can bus.
Times are ``time.monotonic()`` seconds; positions float counts, reported rounded.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

from .. import codec
from ..cia402 import (CW_OMS4, SW_OMS12, SW_OMS13, SW_REMOTE, SW_TARGET_REACHED, STATE_CODE,
                      TRANSITIONS, Command, State, decode_controlword)

SUPPORTED_MODES = 0x000000E1  # PP, HM, IP, CSP
RPDO_MAPPABLE = {0x60400010, 0x607A0020, 0x60C10120}
TPDO_MAPPABLE = {0x60410010, 0x60640020, 0x603F0010, 0x60610008, 0x60F40020}
HOMING_METHODS = set(range(1, 36)) | {37}

RO = "ro"
RW = "rw"


def _default_od(n: int, heartbeat_ms: int) -> dict[tuple[int, int], list]:
    od: dict[tuple[int, int], list] = {
        (0x1000, 0): ["u32", 0x00020192, RO],
        (0x1001, 0): ["u8", 0, RO],
        (0x1006, 0): ["u32", 0, RW],
        (0x1016, 0): ["u8", 1, RO],
        (0x1016, 1): ["u32", 0, RW],
        (0x1017, 0): ["u16", heartbeat_ms, RW],
        (0x603F, 0): ["u16", 0, RO],
        (0x6007, 0): ["i16", 1, RW],
        (0x605A, 0): ["i16", 2, RW],
        (0x605E, 0): ["i16", 2, RW],
        (0x6060, 0): ["i8", 8, RW],
        (0x6061, 0): ["i8", 8, RO],
        (0x6064, 0): ["i32", 0, RO],
        (0x6041, 0): ["u16", 0, RO],
        (0x6065, 0): ["u32", 0xFFFFFFFF, RW],
        (0x6066, 0): ["u16", 0, RW],
        (0x607C, 0): ["i32", 0, RW],
        (0x6085, 0): ["u32", 1_000_000, RW],
        (0x6098, 0): ["i8", 35, RW],
        (0x60C0, 0): ["i16", 0, RW],
        (0x60C2, 1): ["u8", 1, RW],
        (0x60C2, 2): ["i8", -3, RW],
        (0x6502, 0): ["u32", SUPPORTED_MODES, RO],
    }
    for k in range(4):
        od[(0x1400 + k, 1)] = ["u32", (0 if k == 0 else 0x80000000) | (0x200 + 0x100 * k + n), RW]
        od[(0x1400 + k, 2)] = ["u8", 255, RW]
        od[(0x1800 + k, 1)] = ["u32", 0x180 + 0x100 * k + n, RW]  # shipped with TPDOs on
        od[(0x1800 + k, 2)] = ["u8", 255, RW]
        od[(0x1600 + k, 0)] = ["u8", 2 if k == 0 else 0, RW]
        od[(0x1A00 + k, 0)] = ["u8", 2 if k == 0 else 0, RW]
        for sub in range(1, 9):
            od[(0x1600 + k, sub)] = ["u32", 0, RW]
            od[(0x1A00 + k, sub)] = ["u32", 0, RW]
    od[(0x1600, 1)][1], od[(0x1600, 2)][1] = 0x60400010, 0x607A0020
    od[(0x1A00, 1)][1], od[(0x1A00, 2)][1] = 0x60410010, 0x60640020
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
        self.latched: tuple[int, int] | None = None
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

    def boot(self, now: float) -> list[tuple[int, bytes]]:
        """Power-on / NMT reset: objects to defaults, boot-up message, then PRE-OPERATIONAL."""
        self.od = _default_od(self.node_id, self.heartbeat_ms)
        self.od[(0x6502, 0)][1] = self.supported_modes
        self.nmt = codec.NmtState.PRE_OPERATIONAL
        if self.state not in (State.FAULT, State.FAULT_REACTION_ACTIVE):
            self.state = State.SWITCH_ON_DISABLED
        self.last_sync = None
        self.last_host_hb = None
        self.host_hb_lost = False
        self.latched = None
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
        if can_id == codec.RPDO1_BASE + self.node_id:
            if self.nmt == codec.NmtState.OPERATIONAL and not self._get(0x1400, 1) & 0x80000000:
                if len(data) != 6:
                    return self.fault(0x8210 if len(data) < 6 else 0x8220, now, enter_fault=False)
                self.latched = codec.decode_rpdo1(data)
            return []
        if can_id == codec.SDO_RX_BASE + self.node_id:
            if self.nmt == codec.NmtState.STOPPED or self.inject.silent or self.inject.mute_sdo:
                return []
            if self.inject.sdo_abort is not None:
                req = codec.decode_sdo_request(data)
                answer = self._msg(codec.SDO_TX_BASE, codec.encode_sdo_abort(
                    req.index, req.subindex, self.inject.sdo_abort))
            else:
                answer = self._msg(codec.SDO_TX_BASE, self._sdo(data))
            if self.inject.sdo_delay_s > 0:
                self.sdo_backlog.append((now + self.inject.sdo_delay_s, answer))
                return []
            return [answer]
        if can_id == codec.HEARTBEAT_BASE + self.host_node_id:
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
            return self.boot(now)
        if cmd == codec.NmtCommand.START:
            self.nmt = codec.NmtState.OPERATIONAL
        elif cmd == codec.NmtCommand.STOP:
            self.nmt = codec.NmtState.STOPPED
        elif cmd == codec.NmtCommand.ENTER_PRE_OPERATIONAL:
            self.nmt = codec.NmtState.PRE_OPERATIONAL
        return []

    def _sdo(self, data: bytes) -> bytes:
        req = codec.decode_sdo_request(data)
        key = (req.index, req.subindex)
        if req.kind not in ("download", "upload"):
            return codec.encode_sdo_abort(req.index, req.subindex, 0x05040001)
        if key not in self.od:
            code = 0x06090011 if any(i == req.index for i, _ in self.od) else 0x06020000
            return codec.encode_sdo_abort(req.index, req.subindex, code)
        type_, value, access = self.od[key]
        if req.kind == "upload":
            if key == (0x6064, 0):
                value = self.actual
            elif key == (0x6041, 0):
                value = self.statusword()
            return codec.encode_sdo_upload_response(req.index, req.subindex,
                                                    codec.pack_value(value, type_))
        if access == RO:
            return codec.encode_sdo_abort(req.index, req.subindex, 0x06010002)
        size = len(codec.pack_value(0, type_))
        if len(req.data) != size:
            return codec.encode_sdo_abort(req.index, req.subindex, 0x06070010)
        new = codec.unpack_value(req.data, type_)
        abort = self._check_write(req.index, req.subindex, new)
        if abort:
            return codec.encode_sdo_abort(req.index, req.subindex, abort)
        self.od[key][1] = new
        if key == (0x6060, 0):
            self.od[(0x6061, 0)][1] = new
            self.homing_done = self.homing_error = False
            self.homing_left = None
        return codec.encode_sdo_download_response(req.index, req.subindex)

    def _check_write(self, index: int, sub: int, value: int) -> int:
        if index == 0x6060 and value not in (1, 6, 7, 8):
            return 0x06090030
        if 0x1600 <= index <= 0x1603 or 0x1A00 <= index <= 0x1A03:
            comm = (0x1400 if index < 0x1A00 else 0x1800) + (index & 3)
            if not self._get(comm, 1) & 0x80000000:
                return 0x08000022  # PDO must be disabled while its map changes
            if sub == 0:
                if value > 8:
                    return 0x06090030
                return 0
            if self._get(index, 0) != 0:
                return 0x08000022
            allowed = RPDO_MAPPABLE if index < 0x1A00 else TPDO_MAPPABLE
            if value not in allowed:
                return 0x06040041
        return 0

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
        if self.latched is not None:
            cw, tgt = self.latched
            self.latched = None
            self.rpdo_missing = 0
            self._controlword(cw, now, out)
            new_target = tgt
        else:
            self.rpdo_missing += 1
            new_target = None
            if (self.state == State.OPERATION_ENABLED and self.rpdo_loss_syncs is not None
                    and self.rpdo_missing >= self.rpdo_loss_syncs):
                out += self.fault(0x8250, now)
        following = self.follows_target
        if following:
            if new_target is not None:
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
        tt = self._get(0x1800, 2)
        if not self._get(0x1800, 1) & 0x80000000 and 1 <= tt <= 240 and self.sync_count % tt == 0:
            frame = self._msg(codec.TPDO1_BASE, codec.encode_tpdo1(self.statusword(), self.actual))
            self.tpdo_backlog.append((self.sync_count + self.inject.delay_tpdo, frame[1]))
        ready = [f for due, f in self.tpdo_backlog if due <= self.sync_count]
        self.tpdo_backlog = [(d, f) for d, f in self.tpdo_backlog if d > self.sync_count]
        for data_ in ready:
            if self.inject.silent:
                continue
            if self.inject.drop_tpdo:
                if self.inject.drop_tpdo > 0:
                    self.inject.drop_tpdo -= 1
                continue
            out.append(self._msg(codec.TPDO1_BASE, data_))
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
            self.next_hb = max(self.next_hb + hb / 1000, now)
            if not self.inject.silent:
                out.append(self._msg(codec.HEARTBEAT_BASE, codec.encode_heartbeat(self.nmt)))
        consumer = self._get(0x1016, 1)
        timeout = (consumer & 0xFFFF) / 1000
        if (consumer and (consumer >> 16) & 0x7F == self.host_node_id and self.last_host_hb is not None
                and not self.host_hb_lost and now - self.last_host_hb > timeout):
            self.host_hb_lost = True
            out += self._abort_connection(0x8130, now)
        period = self._get(0x1006) / 1e6
        if (self.sync_loss_periods is not None and period and self.last_sync is not None
                and self.state == State.OPERATION_ENABLED and self.nmt == codec.NmtState.OPERATIONAL
                and now - self.last_sync > self.sync_loss_periods * period):
            self.last_sync = None
            out += self.fault(0x8100, now)
        if self.state in (State.QUICK_STOP_ACTIVE, State.FAULT_REACTION_ACTIVE):
            if self.last_sync is None or now - self.last_sync > 2 * (period or 0.004):
                dt = now - self.last_plant
                if dt > 0:
                    self._autonomous(dt, now, out)
                    self.last_plant = now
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
        if consumer and self.last_host_hb is not None and not self.host_hb_lost:
            due.append(self.last_host_hb + (consumer & 0xFFFF) / 1000 + 1e-4)
        period = self._get(0x1006) / 1e6
        if (self.sync_loss_periods is not None and period and self.last_sync is not None
                and self.state == State.OPERATION_ENABLED):
            due.append(self.last_sync + self.sync_loss_periods * period + 1e-4)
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
