"""How a simulated drive's objects move: the SDO server and the PDOs (a layer of
:class:`drivers.sim.node.SimNode`).

One write path for both (:meth:`ObjectTransfer.write_object`): a value written by SDO or carried
by an RPDO is stored and acted on the same way; reads of the values the drive computes come from
the model. Synchronous RPDOs (types 0-240) are latched for the next SYNC, 254/255 act at once;
event TPDOs (254/255) follow the inhibit time and the event timer.
"""
from __future__ import annotations

from ..protocol import codec
from . import pdo
from .drive_model import DriveModel
from .objects import PDOS, RW


class ObjectTransfer(DriveModel):
    """SDO server, RPDO/TPDO mapping and transfer of :class:`~drivers.sim.node.SimNode`."""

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
