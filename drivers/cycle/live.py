"""Per-drive live data, shared by the cycle thread (:mod:`drivers.cycle.cycler`, which writes it)
and the fault diagnosis thread (:mod:`drivers.cycle.diagnosis`, which reads the node id and counts
its pending reads)."""
from __future__ import annotations

from dataclasses import dataclass, field

from ..errors import FaultInfo
from ..native import RING  # targets remembered per axis, indexed by SYNC index % RING (the header's)
from ..protocol import codec


@dataclass(slots=True)
class AxisLive:
    """Per-drive live data. Written by the cycle thread; ``controlword``, ``hold_target`` and
    ``track_actual`` are also written by the control thread (single int assignments)."""

    index: int
    name: str
    node_id: int
    ip_mode: bool
    controlword: int = 0x0000
    hold_target: int | None = None
    track_actual: bool = True
    homing: bool = False
    statusword: int | None = None
    actual: int | None = None
    tpdo_sync: int = -1
    tpdo_rx: int = 0
    hb_state: codec.NmtState | None = None
    hb_ns: int = 0
    bootups: int = 0
    emcy: codec.Emcy | None = None
    emcy_count: int = 0
    fault: FaultInfo | None = None
    alarm: bool = False
    diag_pending: int = 0  # alarms whose 0x603F read (drivers.cycle.diagnosis) has not come back
    referenced: bool = False
    fe: int = 0
    ring: list[int] = field(default_factory=lambda: [0] * RING)
