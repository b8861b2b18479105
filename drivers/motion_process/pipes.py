"""The pipes between :class:`~drivers.motion_process.client.DriveProcess` and its child: one
request at a time on each, answers matched by request id, the child's errors raised again here
(:func:`~drivers.motion_process.server.unpack_error`), and how long a command may take.
"""
from __future__ import annotations

import itertools
import threading
import time
from collections.abc import Callable
from multiprocessing.connection import Connection
from typing import Any

from ..errors import DriveTimeout, MotionProcessDied
from .server import unpack_error

#: how long a query (snapshot, positions, a simulator call) may take [s]
QUERY_TIMEOUT_S = 5.0


def rpc_timeout(timeout_s: float | None, default: float) -> float:
    """How long the parent waits for a command whose own waits in the child take
    ``timeout_s`` (or ``default``): three times that and 10 s, so the child reports first."""
    return 3.0 * (default if timeout_s is None else timeout_s) + 10.0


class Pipe:
    """One pipe to the motion process, one request at a time (lock), answers matched by
    request id.

    Parameters
    ----------
    name : "command" or "query" (in messages)
    conn : the parent's end of the pipe
    failure : why the process is gone, or None while it lives
    died : the error to raise once it is gone (with what the pipe saw)
    answered : told with every answer whether the drives are commissioned
    """

    def __init__(self, name: str, conn: Connection, failure: Callable[[], str | None],
                 died: Callable[[str], MotionProcessDied], answered: Callable[[bool], None]) -> None:
        self.name, self.conn = name, conn
        self._failure, self._died, self._answered = failure, died, answered
        self.lock = threading.Lock()
        self.ids = itertools.count(1)

    def call(self, name: str, args: tuple[Any, ...] = (), kwargs: dict[str, Any] | None = None,
             timeout: float = QUERY_TIMEOUT_S) -> Any:
        """``name(*args, **kwargs)`` in the child; its answer, or its error raised here."""
        with self.lock:
            if self._failure() is not None:
                raise self._died("")
            rid = next(self.ids)
            try:
                self.conn.send((rid, name, args, kwargs or {}))
            except (OSError, EOFError, ValueError) as exc:
                raise self._died(f"{self.name} pipe: {exc}") from None
            deadline = time.monotonic() + timeout
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise DriveTimeout(f"motion process did not answer {name!r} within "
                                       f"{timeout:.1f} s", observed="no answer")
                try:
                    if not self.conn.poll(min(left, 0.25)):
                        if self._failure() is not None:
                            raise self._died("")
                        continue
                    got, ok, payload, commissioned = self.conn.recv()
                except (OSError, EOFError) as exc:
                    raise self._died(f"{self.name} pipe: {type(exc).__name__}") from None
                if got != rid:
                    continue  # the late answer to a request that timed out
                self._answered(commissioned)
                if ok:
                    return payload
                raise unpack_error(*payload)
