"""How the service reports a thing that can happen thousands of times a second (a refused
connection, a wrong token, a failed write): :class:`Tally` counts it and says when a report is
due — at most once per interval, with how many happened since the last one — so a flood costs
one log line per interval instead of one per occurrence, and nothing is lost from the count.
"""
from __future__ import annotations

import time

#: the default interval between two reports of one kind [s]
REPORT_EVERY_S = 30.0


class Tally:
    """Occurrences of one kind since the last report. Not locked: a caller shared between
    threads holds its own lock around :meth:`add` (or, on the event loop, needs none).

    every_s : the shortest time between two reports [s]; the first occurrence is reported at
    once
    """

    def __init__(self, every_s: float = REPORT_EVERY_S) -> None:
        self.every_s = every_s
        self.count = 0
        self._reported_at: float | None = None

    def add(self, n: int = 1, now: float | None = None) -> int:
        """Count ``n`` more. Returns how many to report now (all since the last report), or 0
        while the last report is less than ``every_s`` old. ``now``: ``time.monotonic()``."""
        now = time.monotonic() if now is None else now
        self.count += n
        if self._reported_at is not None and now - self._reported_at < self.every_s:
            return 0
        self._reported_at, due, self.count = now, self.count, 0
        return due
