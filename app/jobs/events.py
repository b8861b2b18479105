"""Job events with sequence numbers: published from the runner thread, read by SSE clients.

Each job has its own sequence (1, 2, 3, …) and a bounded ring buffer of recent events, so a
client that reconnects with ``Last-Event-ID: n`` gets every event after ``n`` that is still in
the buffer (and a ``gap`` event naming what it missed when the buffer has moved on).

Publishing never blocks: asyncio subscribers are woken with ``call_soon_threadsafe``; plain
callbacks (the CLI's progress bar) are called in the publisher's thread and must be quick.
"""
from __future__ import annotations

import asyncio
import contextlib
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True)
class Event:
    seq: int
    job_id: str
    type: str  # "state" | "progress" | "layer_done" | "fault" | "gap"
    data: dict[str, Any]
    at: float = field(default_factory=time.time)

    def as_dict(self) -> dict[str, Any]:
        return {"seq": self.seq, "job_id": self.job_id, "type": self.type, "at": self.at,
                **self.data}


class _JobLog:
    def __init__(self, capacity: int) -> None:
        self.events: deque[Event] = deque(maxlen=capacity)
        self.seq = 0


class EventBroker:
    """Per-job ring buffers plus wake-ups for waiting consumers."""

    def __init__(self, capacity: int = 4096, max_jobs: int = 32) -> None:
        self._capacity = capacity
        self._max_jobs = max_jobs
        self._logs: dict[str, _JobLog] = {}
        self._lock = threading.Lock()
        self._waiters: set[tuple[asyncio.AbstractEventLoop, asyncio.Event]] = set()
        self._callbacks: list[Callable[[Event], None]] = []
        self.closed = False

    def close(self) -> None:
        """Wake every waiting consumer so streams can end (service shutdown)."""
        with self._lock:
            self.closed = True
            waiters = list(self._waiters)
        for loop, flag in waiters:
            with contextlib.suppress(RuntimeError):
                loop.call_soon_threadsafe(flag.set)

    def publish(self, job_id: str, type_: str, data: dict[str, Any]) -> Event:
        with self._lock:
            log = self._logs.get(job_id)
            if log is None:
                if len(self._logs) >= self._max_jobs:  # forget the oldest job's buffer
                    self._logs.pop(next(iter(self._logs)))
                log = self._logs[job_id] = _JobLog(self._capacity)
            log.seq += 1
            ev = Event(log.seq, job_id, type_, data)
            log.events.append(ev)
            waiters = list(self._waiters)
            callbacks = list(self._callbacks)
        for loop, flag in waiters:
            try:
                loop.call_soon_threadsafe(flag.set)
            except RuntimeError:  # loop closed: the subscriber is gone
                with self._lock:
                    self._waiters.discard((loop, flag))
        for cb in callbacks:
            cb(ev)
        return ev

    def add_callback(self, cb: Callable[[Event], None]) -> None:
        with self._lock:
            self._callbacks.append(cb)

    def remove_callback(self, cb: Callable[[Event], None]) -> None:
        with self._lock:
            self._callbacks.remove(cb)

    def last_seq(self, job_id: str) -> int:
        with self._lock:
            log = self._logs.get(job_id)
            return 0 if log is None else log.seq

    def since(self, job_id: str, after: int) -> list[Event]:
        """Events of ``job_id`` with seq > after; a leading ``gap`` event if some are lost."""
        with self._lock:
            log = self._logs.get(job_id)
            if log is None:
                return []
            events = [e for e in log.events if e.seq > after]
            first = log.events[0].seq if log.events else log.seq + 1
        if after + 1 < first and events:
            gap = Event(0, job_id, "gap", {"missed_from": after + 1, "missed_to": first - 1})
            return [gap, *events]
        return events

    async def wait(self, job_id: str, after: int, timeout_s: float) -> None:
        """Return once ``job_id`` has an event with seq > after, or after ``timeout_s``."""
        loop = asyncio.get_running_loop()
        flag = asyncio.Event()
        key = (loop, flag)
        with self._lock:
            self._waiters.add(key)
        try:
            deadline = loop.time() + timeout_s
            while self.last_seq(job_id) <= after and not self.closed:  # no lost wake-up
                remaining = deadline - loop.time()
                if remaining <= 0:
                    return
                try:
                    await asyncio.wait_for(flag.wait(), remaining)
                except TimeoutError:
                    return
                flag.clear()
        finally:
            with self._lock:
                self._waiters.discard(key)
