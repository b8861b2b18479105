"""The CiA 402 side of a simulated drive: the state machine driven by the controlword, the
statusword, homing, the plant (position under v_max/a_max), the following-error monitor and the
quick-stop / fault-reaction ramps (a layer of :class:`drivers.sim.node.SimNode`, on its state).
"""
from __future__ import annotations

import math

from ..protocol import codec
from ..protocol.cia402 import (
    CW_OMS4,
    STATE_CODE,
    SW_INTERNAL_LIMIT,
    SW_OMS12,
    SW_OMS13,
    SW_REMOTE,
    SW_TARGET_REACHED,
    TRANSITIONS,
    Command,
    State,
    decode_controlword,
)
from .node_state import NodeState

HOMING_METHODS = set(range(1, 36)) | {37}


class DriveModel(NodeState):
    """The drive behaviour of :class:`~drivers.sim.node.SimNode` (CiA 402 objects 0x6xxx)."""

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
