"""Stream objects: the run executed by the cycle thread, the handle the service holds, and the
immutable snapshots/results/events that cross threads.

Thread model: :class:`StreamRun` is mutated only by the cycle thread, except ``requests`` (a deque
other threads append to). Everything handed out is immutable and replaced atomically.
"""
from __future__ import annotations

import collections
import queue
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from ..errors import FaultInfo
from .rt import GcGuard, Histogram
from .scaling import PathScaler

ACTIVE = ("running", "holding", "held", "resuming", "stopping")
#: "halted": stopped along the path on request or a lapsed lease, the drives kept enabled
FINAL = ("completed", "aborted", "faulted", "stopped", "halted")


@dataclass(frozen=True)
class StreamEvent:
    """``kind``: "state" (stream state change), "fault" (a drive stop condition; once the
    drive's 0x603F has been read a second "fault" event for the node carries the completed
    ``FaultInfo``), "miss" (deadline miss), "bus" (bus condition), "nmt" (unexpected boot-up),
    "info"."""

    kind: str
    t_monotonic: float
    sync_index: int
    message: str
    state: str | None = None
    node_id: int | None = None
    fault: FaultInfo | None = None


class EventQueue:
    """Bounded, drop-oldest queue; ``dropped`` counts lost events. Safe from any thread."""

    def __init__(self, maxsize: int = 256):
        self._q: queue.Queue[StreamEvent] = queue.Queue(maxsize)
        self.dropped = 0

    def put(self, ev: StreamEvent) -> None:
        while True:
            try:
                self._q.put_nowait(ev)
                return
            except queue.Full:
                try:
                    self._q.get_nowait()
                    self.dropped += 1
                except queue.Empty:
                    pass

    def get(self, timeout: float | None = None) -> StreamEvent | None:
        try:
            return self._q.get(timeout=timeout)
        except queue.Empty:
            return None

    def drain(self) -> list[StreamEvent]:
        out = []
        while True:
            try:
                out.append(self._q.get_nowait())
            except queue.Empty:
                return out


@dataclass(frozen=True)
class DriveStatus:
    node_id: int
    statusword: int | None
    actual: int | None
    following_error: int
    tpdo_age_cycles: int


@dataclass(frozen=True)
class StreamSnapshot:
    state: str
    cycle_sent: int  # rows sent so far (stream-relative, the first row is cycle 0)
    cycle_acked: int  # last stream cycle acknowledged (TPDO after its SYNC) by all drives; -1 none
    path_index: float  # fractional index into the target array
    rate: float
    lateness_p50_us: int
    lateness_p99_us: int
    lateness_max_us: int
    deadline_misses: int  # missed cycles since this stream began
    enobufs_retries: int  # ENOBUFS retries since this stream began
    drives: tuple[DriveStatus, ...]
    message: str
    rate_goal: float = 1.0  # the rate asked for (feed override / 100)
    rate_target: float = 1.0  # what the path allows of it where it stands (a hold aside)
    rate_sync: int = -1  # the SYNC after which the last rate request was taken (-1: none)


@dataclass(frozen=True)
class StreamResult:
    reason: str  # "completed" | "aborted" | "faulted" | "stopped"
    last_cycle_acked: int
    fault: FaultInfo | None
    message: str


class StreamRun:
    """Executed by the cycle thread: produces one row of targets per SYNC."""

    def __init__(self, targets: np.ndarray, first_cycle: int, a_max: np.ndarray, cycle_s: float,
                 events: EventQueue, system_events: EventQueue, *,
                 v_max: np.ndarray | None = None, j_max: np.ndarray | None = None,
                 rate_max: float = 1.0, lease_cycles: int | None = None):
        self.scaler = PathScaler(targets, a_max, cycle_s, v_max=v_max, j_max=j_max,
                                 rate_max=rate_max)
        #: the rate asked for (feed override / 100); a hold sets the goal to 0, not this
        self.override = 1.0
        self.rate_sync = -1
        self._held_by_override = False
        #: the stream halts when no renewal arrives for this many cycles (None: no lease)
        self.lease_cycles = lease_cycles
        self.lease_until: int | None = None
        self.scaler.u = float(first_cycle)
        self.first_cycle = first_cycle
        self.requests: collections.deque[str] = collections.deque()
        self.events = events
        self._sys_events = system_events
        self.state = "running"
        self.stop_kind: str | None = None
        self.fault: FaultInfo | None = None
        self.message = ""
        self.sent = 0
        self.sync0: int | None = None  # SYNC index that applies row 0
        self.final_sync: int | None = None
        self.last_row: list[int] | None = None
        self.acked = -1
        self.disable_sync: int | None = None
        self.hist = Histogram()
        self.done = threading.Event()
        self.result: StreamResult | None = None
        self.gc = GcGuard()
        self.sync_index = 0
        # the cycle thread's counters when this stream began: a snapshot reports this stream's
        # own misses and retries, not the motion process's running totals
        self.misses0 = 0
        self.enobufs0 = 0
        #: called after every request (the cycle thread's native core hands back for it)
        self.on_request: Callable[[], None] | None = None

    # --- called from other threads ------------------------------------------------------
    def request(self, what: str) -> None:
        self.requests.append(what)
        kick = self.on_request
        if kick is not None:
            kick()

    # --- cycle thread -------------------------------------------------------------------
    def _set_state(self, state: str, message: str = "") -> None:
        if state == self.state:
            return
        self.state = state
        ev = StreamEvent("state", time.monotonic(), self.sync_index, message or state, state=state)
        self.events.put(ev)
        self._sys_events.put(ev)

    def stop(self, kind: str, message: str, fault: FaultInfo | None = None) -> None:
        """Controlled stop along the path; the first reason wins, except that an abort, a
        fault or a host-side stop replaces a halt (the same ramp goes on, and the drives are
        then disabled: a quick stop or a drive fault during a jog's stop is not a halt)."""
        if self.stop_kind == "halted" and kind != "halted" and self.state not in FINAL:
            self.stop_kind = kind
            self.fault = fault
            self.message = f"{message} (while stopping: {self.message})"
            return
        if self.stop_kind is None and self.state not in FINAL:
            self.stop_kind = kind
            self.fault = fault
            self.message = message
            self.scaler.set_goal(0.0)
            self._set_state("stopping", message)

    def next_row(self, sync_index: int) -> list[int]:
        """Targets to send after SYNC ``sync_index`` (applied at SYNC ``sync_index + 1``)."""
        self.sync_index = sync_index
        if self.sync0 is None and self.lease_cycles is not None:  # the lease runs from row 0
            self.lease_until = sync_index + self.lease_cycles
        while self.requests:
            self._apply(self.requests.popleft())
        if self.lease_until is not None and sync_index > self.lease_until:
            self.lease_until = None
            self.stop("halted", f"lease lapsed: no renewal within {self.lease_cycles} cycles")
        sc = self.scaler
        row = sc.next()
        if self.sync0 is None:
            self.sync0 = sync_index + 1
        self.sent += 1
        self.last_row = row
        if self.final_sync is None and sc.at_end and self.stop_kind is None:
            self.final_sync = sync_index + 1
        if self.state == "holding" and sc.standstill:
            self._set_state("held", "held at standstill")
        elif self.state == "resuming" and sc.r == sc.target:
            self._set_state("running", "resumed")
        return row

    def _apply(self, req: str) -> None:
        """One request from another thread (cycle thread): see :meth:`StreamHandle` for each."""
        sc = self.scaler
        if req == "abort":
            self.stop("aborted", "abort requested")
        elif req == "halt":
            self.stop("halted", "halt requested")
        elif req.startswith("lease:"):
            if self.lease_cycles is not None:
                self.lease_until = self.sync_index + int(req[6:])
        elif self.stop_kind is not None:
            return
        elif req == "hold" and self.state in ("running", "resuming"):
            sc.set_goal(0.0)
            self._held_by_override = False
            self._set_state("holding", "hold requested")
        elif req == "resume" and self.state in ("holding", "held"):
            if self.override == 0.0:
                self.override = 1.0
            self._held_by_override = False
            sc.set_goal(self.override)
            self._set_state("resuming", "resume requested")
        elif req.startswith("rate:"):
            rate = min(max(float(req[5:]), 0.0), sc.rate_max)
            self.override = rate
            self.rate_sync = self.sync_index  # this cycle's row is the first at the new goal
            if self.state in ("running", "resuming"):
                sc.set_goal(rate)
                if rate == 0.0:
                    self._held_by_override = True
                    self._set_state("holding", "feed override 0 %")
            elif self._held_by_override and rate > 0.0:
                self._held_by_override = False
                sc.set_goal(rate)
                self._set_state("resuming", f"feed override {rate * 100:.0f} %")

    def standstill(self) -> bool:
        sc = self.scaler
        return sc.r == 0.0 or sc.at_end

    def finish(self, reason: str, message: str) -> None:
        self.result = StreamResult(reason, self.acked, self.fault, message)
        self._set_state(reason, message)
        self.gc.__exit__(None, None, None)
        self.done.set()


class StreamHandle:
    """What :meth:`DriveSystem.start_stream` returns; safe to use from any thread."""

    def __init__(self, run: StreamRun, snapshot_fn):
        self._run = run
        self._snapshot_fn = snapshot_fn

    def hold(self) -> None:
        """Decelerate along the path to standstill and keep position (drives stay enabled)."""
        self._run.request("hold")

    def resume(self) -> None:
        """Ramp the rate back to 1 from a hold, continuing on the planned path."""
        self._run.request("resume")

    def abort(self) -> None:
        """Decelerate along the path to standstill, then disable the drives (0x0006)."""
        self._run.request("abort")

    def halt(self) -> None:
        """Decelerate along the path to standstill and end "halted", the drives kept enabled."""
        self._run.request("halt")

    def set_rate(self, rate: float) -> None:
        """The feed override: the rate along the same path, 0 (a hold) to the stream's
        ``rate_max``; above 1 only where the limits allow (``snapshot().rate_target``; the
        path's rate envelope is made in a thread of its own when the stream starts, and until
        it is there — 0.27 s for 300 000 rows — above 1 is capped at 1)."""
        self._run.scaler.prepare_rate_soon()  # started with the stream; here only if it was not
        self._run.request(f"rate:{float(rate)!r}")

    def renew(self, cycles: int) -> None:
        """A stream with a lease: it halts unless renewed again within ``cycles`` cycles."""
        self._run.request(f"lease:{int(cycles)}")

    def wait(self, timeout_s: float | None = None) -> StreamResult:
        from ..errors import DriveTimeout

        if not self._run.done.wait(timeout_s):
            raise DriveTimeout(f"stream still {self._run.state} after {timeout_s} s",
                               observed=self._run.state)
        assert self._run.result is not None
        return self._run.result

    @property
    def first_sync(self) -> int | None:
        """Index of the SYNC (counted from the first SYNC after commissioning) that applies
        the first streamed row; the simulator's trace uses the same numbering."""
        return self._run.sync0

    @property
    def done(self) -> bool:
        return self._run.done.is_set()

    @property
    def state(self) -> str:
        return self._run.state

    def events(self) -> EventQueue:
        return self._run.events

    def snapshot(self) -> StreamSnapshot:
        return self._snapshot_fn(self._run)
