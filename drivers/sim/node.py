"""One simulated CiA 402 drive as a pure event-driven model (no I/O, no threads).

``handle(msg, now)`` and ``tick(now)`` return the frames the drive sends. The owner
(:class:`drivers.sim.drives.SimulatedDrives`) puts it on a real python-can bus.
Times are ``time.monotonic()`` seconds; positions float counts, reported rounded.
"""
from __future__ import annotations

from ..protocol import codec
from ..protocol.cia402 import State
from .cyclic import CyclicBehaviour
from .node_state import Injection, default_node_od, error_register_for
from .objects import RO, RPDO_MAPPABLE, RW, SUPPORTED_MODES, TPDO_MAPPABLE

__all__ = ["SimNode", "Injection", "error_register_for", "SUPPORTED_MODES", "RPDO_MAPPABLE",
           "TPDO_MAPPABLE", "RO", "RW"]


class SimNode(CyclicBehaviour):
    """One simulated CiA 402 drive: NMT, boot and the frame dispatch here, on the layers below it,
    each typed by the one beneath: the state, the dictionary and EMCY (:mod:`.node_state`), the
    402 behaviour (:mod:`.drive_model`), the SDO server and PDOs (:mod:`.transfer`), SYNC and time
    (:mod:`.cyclic`)."""

    def boot(self, now: float, communication_only: bool = False) -> list[tuple[int, bytes]]:
        """Power-on / NMT reset node: every object to its default; NMT reset communication: the
        communication objects (0x1000-0x1FFF) only. Then boot-up message, PRE-OPERATIONAL."""
        fresh = default_node_od(self.node_id, self.heartbeat_ms)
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
