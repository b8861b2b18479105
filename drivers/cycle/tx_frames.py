"""The frames the cycle thread sends every cycle, built once for its I/O path: SYNC, the host
heartbeat and one RPDO1 per drive, whose 6 data bytes (controlword, target) the cycle rewrites
in place (``struct.pack_into``) instead of building a message a cycle.

Rewriting in place relies on the path's ``send`` being synchronous: python-can's interfaces
encode or copy the frame before returning, the in-process bus copies its data into each
receiver's message, the raw socket and the wire copy the can_frame.
"""
from __future__ import annotations

from typing import Any

import can

from ..protocol import codec
from ..transport.cycle_io import CycleIO


class TxFrames:
    """Transmit frames of one I/O path (``can.Message`` s, or can_frames' bytes on the raw
    socket and the wire: whatever the path's ``frame_of`` makes of a message).

    Attributes
    ----------
    sync, heartbeat : the SYNC and host-heartbeat frames
    rpdo : list, one RPDO1 frame per drive, in the order of ``node_ids``
    rpdo_data : list of (buffer, offset): where each RPDO1's 6 data bytes are
    """

    def __init__(self, io: CycleIO, node_ids: list[int], host_node_id: int) -> None:
        sync = can.Message(arbitration_id=codec.SYNC_ID, data=b"", is_extended_id=False)
        heartbeat = can.Message(arbitration_id=codec.HEARTBEAT_BASE + host_node_id,
                                data=codec.encode_heartbeat(codec.NmtState.OPERATIONAL),
                                is_extended_id=False)
        msgs = [can.Message(arbitration_id=codec.RPDO1_BASE + n, data=bytearray(6),
                            is_extended_id=False) for n in node_ids]
        self.sync: Any = io.frame_of(sync)
        self.heartbeat: Any = io.frame_of(heartbeat)
        self.rpdo: list[Any]
        self.rpdo_data: list[tuple[bytearray, int]]
        if io.frames:  # can_frames: the data sit at offset 8
            self.rpdo = [bytearray(io.frame_of(m)) for m in msgs]
            self.rpdo_data = [(f, 8) for f in self.rpdo]
        else:
            self.rpdo = list(msgs)
            self.rpdo_data = [(m.data, 0) for m in msgs]
