"""A simulated drive's behaviour in time: what a SYNC does (latched RPDOs, targets, plant,
synchronous TPDOs with the injected delays and drops), the heartbeat producer and consumer
(0x1017, 0x1016 -> 0x6007), the SYNC-loss monitor and when the node next has work (a layer of
:class:`drivers.sim.node.SimNode`).
"""
from __future__ import annotations

from ..protocol import codec
from ..protocol.cia402 import State
from . import pdo
from .objects import PDOS
from .transfer import ObjectTransfer


class CyclicBehaviour(ObjectTransfer):
    """SYNC, heartbeat and time-driven behaviour of :class:`~drivers.sim.node.SimNode`."""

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
        lost_at = self._sync_loss_limit()
        if lost_at is not None and now > lost_at:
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

    def _sync_loss_limit(self) -> float | None:
        """When the SYNC-loss monitor faults the drive if no SYNC came, or None while it does
        not run (one rule for :meth:`tick`, which faults, and :meth:`next_due`, which wakes for
        it: a wake-up for work tick() will not do would spin the simulator's thread)."""
        periods, period_us, last = self.sync_loss_periods, self._get(0x1006), self.last_sync
        if (periods is None or not period_us or last is None
                or self.state != State.OPERATION_ENABLED or self.nmt != codec.NmtState.OPERATIONAL):
            return None
        return last + periods * period_us / 1e6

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
        lost_at = self._sync_loss_limit()
        if lost_at is not None:
            due.append(lost_at + 1e-4)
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
