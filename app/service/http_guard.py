"""The HTTP server's limits against slow and many clients (uvicorn's h11 protocol, bounded).

uvicorn waits for a request's head as long as a client likes and accepts connections until the
process runs out of file descriptors (1024 under systemd's default), after which every accept
fails with a traceback in the log. :class:`GuardedH11Protocol` closes a connection whose request
head has not arrived within ``header_timeout_s`` of the connection or of its previous answer,
and closes at once a connection beyond ``max_connections``; each kind of refusal is logged at
most once per :data:`~app.tally.REPORT_EVERY_S` with the count since. A request's body gets the same time
limit in :mod:`app.api.limits` (408). :func:`raise_file_limit` lifts the process's soft limit
of open files to its hard limit at start.
"""
from __future__ import annotations

import asyncio
import logging
import resource
from typing import Any

import h11
from uvicorn.protocols.http.h11_impl import H11Protocol

from ..tally import Tally

log = logging.getLogger("moldclean.http")

class _Refusals:
    """Refused connections of one kind, logged with their count at most once per
    :data:`~app.tally.REPORT_EVERY_S` (on the event loop: no lock needed)."""

    def __init__(self, what: str) -> None:
        self.what, self.tally = what, Tally()

    def note(self) -> None:
        closed = self.tally.add()
        if closed:
            log.warning("%s: %d connection(s) closed since the last report", self.what, closed)


SLOW = _Refusals("request head not received in time")
MANY = _Refusals("too many connections")


def guarded_protocol(header_timeout_s: float, max_connections: int) -> type[H11Protocol]:
    """uvicorn's h11 protocol class with these limits (``uvicorn.Config(http=...)``)."""

    class GuardedH11Protocol(H11Protocol):
        _head_timer: asyncio.TimerHandle | None = None

        def connection_made(self, transport: Any) -> None:  # type: ignore[override]
            super().connection_made(transport)
            if len(self.connections) > max_connections:
                MANY.note()
                transport.close()
                return
            self._arm()

        def _arm(self) -> None:
            self._disarm()
            self._head_timer = self.loop.call_later(header_timeout_s, self._too_slow)

        def _disarm(self) -> None:
            if self._head_timer is not None:
                self._head_timer.cancel()
                self._head_timer = None

        def _too_slow(self) -> None:
            self._head_timer = None
            if self.conn.their_state is h11.IDLE and not self.transport.is_closing():
                SLOW.note()
                self.transport.close()

        def handle_events(self) -> None:
            super().handle_events()
            if self.conn.their_state is not h11.IDLE:  # the head is in
                self._disarm()

        def on_response_complete(self) -> None:
            super().on_response_complete()
            if not self.transport.is_closing():
                self._arm()  # the next request's head: the same time

        def connection_lost(self, exc: Exception | None) -> None:
            self._disarm()
            super().connection_lost(exc)

    return GuardedH11Protocol


def raise_file_limit() -> tuple[int, int]:
    """Lift the soft limit of open files to the hard one (systemd's default soft limit is
    1024); returns (soft, hard) after."""
    soft, hard = resource.getrlimit(resource.RLIMIT_NOFILE)
    if soft < hard:
        try:
            resource.setrlimit(resource.RLIMIT_NOFILE, (hard, hard))
            soft = hard
        except (ValueError, OSError):
            pass
    return soft, hard
