"""The parent's stand-ins for what lives in the motion process: a running stream
(:class:`RemoteStream`, a :class:`drivers.control.StreamControl`) and the simulated drives
(:class:`SimProxy`). Both ask their :class:`~drivers.motion_process.client.DriveProcess` on its
query pipe; a stream's events and end arrive through the process's event reader.
"""
from __future__ import annotations

import threading
import time
from dataclasses import replace
from typing import Any, Protocol

from ..config import BusConfig
from ..cycle.stream import EventQueue, StreamEvent, StreamResult, StreamSnapshot
from ..errors import DriveTimeout, MotionProcessDied


class Asks(Protocol):
    """What the stand-ins need of their process: its bus config, the query pipe, why it died
    (:class:`~drivers.motion_process.client.DriveProcess` satisfies it)."""

    @property
    def config(self) -> BusConfig: ...
    @property
    def failure(self) -> str | None: ...
    def query(self, name: str, args: tuple[Any, ...] = ()) -> Any: ...


class RemoteStream:
    """The parent's handle of a stream run by the motion process (``StreamHandle`` API)."""

    def __init__(self, owner: Asks, sid: int):
        self._owner, self._sid = owner, sid
        self._events = EventQueue(owner.config.events_maxsize)
        self._done = threading.Event()
        self._result: StreamResult | None = None
        self._state = "running"
        self._sync0: int | None = None
        self._snap: StreamSnapshot | None = None

    # --- commands (like StreamHandle: never raise; a dead child already ended the stream) ----
    def _request(self, what: str) -> None:
        if self._done.is_set():
            return
        try:
            self._owner.query("stream", (self._sid, what))
        except MotionProcessDied:
            pass

    def hold(self) -> None:
        """Decelerate along the path to standstill and keep position (drives stay enabled)."""
        self._request("hold")

    def resume(self) -> None:
        """Ramp the rate back to 1 from a hold, continuing on the planned path."""
        self._request("resume")

    def abort(self) -> None:
        """Decelerate along the path to standstill, then disable the drives (0x0006)."""
        self._request("abort")

    def halt(self) -> None:
        """Decelerate along the path to standstill and end "halted", the drives kept enabled."""
        self._request("halt")

    def set_rate(self, rate: float) -> None:
        """The feed override (``StreamHandle.set_rate``)."""
        self._request(f"rate:{float(rate)!r}")

    def renew(self, cycles: int) -> None:
        """Renew the stream's lease for ``cycles`` cycles (``StreamHandle.renew``)."""
        self._request(f"lease:{int(cycles)}")

    # --- observation ------------------------------------------------------------------
    def wait(self, timeout_s: float | None = None) -> StreamResult:
        if not self._done.wait(timeout_s):
            raise DriveTimeout(f"stream still {self._state} after {timeout_s} s",
                               observed=self._state)
        assert self._result is not None
        return self._result

    @property
    def first_sync(self) -> int | None:
        if self._sync0 is None and not self._done.is_set() and self._owner.failure is None:
            try:
                self._sync0 = self._owner.query("stream", (self._sid, "first_sync"))
            except MotionProcessDied:
                pass
        return self._sync0

    @property
    def done(self) -> bool:
        return self._done.is_set()

    @property
    def state(self) -> str:
        return self._state

    def events(self) -> EventQueue:
        return self._events

    def snapshot(self) -> StreamSnapshot:
        if self._owner.failure is None:
            try:
                self._snap = self._owner.query("stream", (self._sid, "snapshot"))
                return self._snap
            except MotionProcessDied:
                pass
        last = self._snap or StreamSnapshot(self._state, 0, -1, 0.0, 0.0, 0, 0, 0, 0, 0, (), "")
        return replace(last, state=self._state, message=self._owner.failure or last.message)

    @property
    def last_acked(self) -> int:
        """The last cycle the drives acknowledged, as the last snapshot said (-1: none)."""
        return self._snap.cycle_acked if self._snap is not None else -1

    # --- fed by the process's event reader ---------------------------------------------------
    def on_events(self, evs: list[StreamEvent]) -> None:
        """The stream's events, as the event reader of the process receives them."""
        for ev in evs:
            if ev.kind == "state" and ev.state:
                self._state = ev.state
            self._events.put(ev)

    def started(self, first_sync: int | None) -> None:
        """The SYNC index of the stream's first row, as the process reports it."""
        self._sync0 = first_sync

    def finish(self, result: StreamResult, first_sync: int | None) -> None:
        """The stream ended (or the process did): its result; waiters wake."""
        if self._done.is_set():
            return
        self._result = result
        if first_sync is not None:
            self._sync0 = first_sync
        self._state = result.reason
        self._done.set()


class SimProxy:
    """The simulated drives inside the motion process: any public method of
    :class:`~drivers.sim.SimulatedDrives` by name (``raise_emcy``, ``silence``, ``drop_tpdo``,
    ``trace``, ``state``, ``actual``, ``write_trace`` — a path in the child's file system …);
    results are copies. :meth:`wait_for` evaluates its predicate here, in the parent."""

    def __init__(self, owner: Asks):
        self._owner = owner

    def __getattr__(self, name: str):
        if name.startswith("_"):
            raise AttributeError(name)

        def call(*args, **kwargs):
            return self._owner.query("sim", (name, args, kwargs))

        call.__name__ = name
        return call

    @property
    def sync_index(self) -> int:
        return self._owner.query("sim", ("sync_index", (), {}))

    def wait_for(self, predicate, timeout: float) -> bool:
        """Poll ``predicate()`` (evaluated in the parent) every 5 ms until true or timeout."""
        deadline = time.monotonic() + timeout
        while not predicate():
            if time.monotonic() >= deadline:
                return bool(predicate())
            time.sleep(0.005)
        return True
