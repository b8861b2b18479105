"""What the drive system, its motion process and the service's hardware have in common: the
calls (:class:`DriveControl`, :class:`StreamControl`) and the snapshots they answer.

:class:`drivers.system.DriveSystem` runs the drives in this process;
:class:`drivers.motion_process.client.DriveProcess` runs a ``DriveSystem`` in a child process and
answers the same calls over pipes. Both satisfy :class:`DriveControl` (checked by mypy where they
are assigned to it and by a test), so the service depends on the Protocol, never on either class.
"""
from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from .cycle.rt import CycleTiming
from .cycle.stream import EventQueue, StreamResult, StreamSnapshot
from .errors import FaultInfo


@dataclass(frozen=True)
class DriveSnapshot:
    """One drive as the cycle thread last saw it."""

    name: str
    node_id: int
    state: str
    statusword: int | None
    actual: int | None
    following_error: int
    last_fault: FaultInfo | None
    alarm: bool
    referenced: bool
    tpdo_age_cycles: int | None
    heartbeat_state: str | None
    heartbeat_age_ms: float | None


@dataclass(frozen=True)
class SystemSnapshot:
    """The bus and every drive on it."""

    cycling: bool
    sync_index: int
    deadline_misses: int
    enobufs_retries: int
    streaming: bool
    drives: tuple[DriveSnapshot, ...]

    @classmethod
    def closed(cls) -> SystemSnapshot:
        """The snapshot of a system that is not open (no cycle thread, no drives)."""
        return cls(False, -1, 0, 0, False, ())


#: bucket bounds of the cycle-lateness histogram [µs]
LATENESS_BOUNDS_US = (25, 50, 100, 200, 500, 1000, 2000, 5000, 10_000, 50_000)


@dataclass(frozen=True)
class LatenessHistogram:
    """Wake-up lateness of every cycle since the system opened (a Prometheus histogram).

    bounds_us : bucket upper bounds [µs];  le : cycles with lateness ≤ each bound
    count : all cycles;  sum_us : total lateness [µs] at bin resolution (1 µs below 1 ms)
    """

    bounds_us: tuple[int, ...]
    le: tuple[int, ...]
    count: int
    sum_us: int

    @classmethod
    def empty(cls) -> LatenessHistogram:
        """No cycle yet (or no cycle thread any more)."""
        return cls(LATENESS_BOUNDS_US, (0,) * len(LATENESS_BOUNDS_US), 0, 0)


@runtime_checkable
class StreamControl(Protocol):
    """A running stream of planned rows: commands never raise (a stream that has ended ignores
    them); ``wait`` raises ``DriveTimeout`` when it has not ended in time."""

    def hold(self) -> None: ...
    def resume(self) -> None: ...
    def abort(self) -> None: ...
    def halt(self) -> None: ...
    def set_rate(self, rate: float) -> None: ...
    def renew(self, cycles: int) -> None: ...
    def wait(self, timeout_s: float | None = None) -> StreamResult: ...
    @property
    def first_sync(self) -> int | None: ...
    @property
    def done(self) -> bool: ...
    @property
    def state(self) -> str: ...
    def events(self) -> EventQueue: ...
    def snapshot(self) -> StreamSnapshot: ...


@runtime_checkable
class DriveControl(Protocol):
    """The drives on one bus: the step sequences (each waits with a timeout and raises a
    ``DriveError``), streaming, and observation that never blocks on the bus."""

    @property
    def commissioned(self) -> bool: ...
    def close(self, timeout_s: float = 2.0) -> None: ...
    def commission(self, timeout_s: float | None = None) -> None: ...
    def enable(self, timeout_s: float | None = None, axes: Iterable[str] | None = None) -> None: ...
    def disable(self, timeout_s: float | None = None) -> None: ...
    def reset_faults(self, timeout_s: float | None = None) -> None: ...
    def home(self, axes: Iterable[str] | None = None, timeout_s: float = 30.0) -> None: ...
    def start_stream(self, targets: np.ndarray, *, first_cycle: int = 0,
                     lease_cycles: int | None = None,
                     from_outside: bool = False) -> StreamControl: ...
    def actual_positions(self) -> np.ndarray: ...
    def snapshot(self) -> SystemSnapshot: ...
    def lateness_histogram(self) -> LatenessHistogram: ...
    def cycle_timing(self, measure_work: bool | None = None) -> CycleTiming: ...
