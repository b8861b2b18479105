"""What the cycler's parts see of it: :class:`CycleState`, the state and calls of one cycle
thread that its :class:`~drivers.cycle.monitor.Monitor` and its
:class:`~drivers.cycle.native_cycles.NativeCycles` read and write.

The parts depend on this Protocol, not on :class:`~drivers.cycle.cycler.Cycler`, so the cycler
imports its parts and nothing imports the cycler back; mypy checks that the cycler satisfies it.
Everything here belongs to the cycle thread unless its docstring in the cycler says otherwise.
"""
from __future__ import annotations

import collections
import queue
from typing import Protocol

import can

from ..config import BusConfig
from . import rt
from .diagnosis import FaultDiagnosis
from .live import AxisLive
from .stream import EventQueue, StreamRun


class CycleState(Protocol):
    """One cycle thread's state (see :class:`drivers.cycle.cycler.Cycler` for each member)."""

    cfg: BusConfig
    axes: list[AxisLive]
    events: EventQueue
    stream: StreamRun | None
    diagnosis: FaultDiagnosis | None
    # SYNC and heartbeat bookkeeping
    sync_index: int
    sync_enabled: bool
    monitoring: bool
    sync_wall: list[float]
    next_hb: int
    cycle_ns: int
    half_cycle_ns: int
    # the control thread's frames and the SDO answers for it
    tx_queue: collections.deque[can.Message]
    sdo_responses: dict[int, queue.Queue[bytes]]
    # counters
    cycles: int
    consecutive_misses: int
    sync_fail_streak: int
    enobufs_retries: int
    send_failures: int
    hist: rt.Histogram
    measure_work: bool
    work_ns_total: int
    work_cycles: int
    native_cycles: int
    native_work_ns: int
    native_work_cycles: int
    native_calls: int
    handback_ns: int
    native_reasons: dict[int, int]

    @property
    def tpdo_timeout_cycles(self) -> int: ...
    def kick(self) -> None: ...
    def drop_core(self) -> None: ...
    def publish(self) -> None: ...
    def bus_problem(self, message: str) -> None: ...
    def cycle_rest(self, run: StreamRun | None, failures_before: int, budget_end: int,
                   received: tuple[can.Message, ...] = ()) -> None: ...
