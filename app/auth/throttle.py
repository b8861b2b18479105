"""Guessing tokens is slow: :class:`FailureThrottle` counts wrong tokens by client address.

After :data:`MAX_FAILURES` wrong tokens from one address within :data:`WINDOW_S`, that address
is refused for :data:`BLOCK_S` without its token being checked (429 ``too_many_failures`` with
``Retry-After``): a guesser gets a few tries a minute instead of a hundred a second, while an
operator who mistypes twice is not affected. Each address's failures are reported (logged and
audited by the caller) at most once per :data:`REPORT_EVERY_S`. Only a token that was *given and
wrong* counts — a missing token or an expired session is no guess.
"""
from __future__ import annotations

import threading
import time
from collections import OrderedDict
from dataclasses import dataclass

from ..tally import Tally
from .tokens import TooManyFailures

MAX_FAILURES = 10
WINDOW_S = 60.0
BLOCK_S = 60.0
REPORT_EVERY_S = 60.0
#: addresses remembered at most (the least recently failed are forgotten first)
MAX_ADDRESSES = 4096


@dataclass
class _Record:
    failures: list[float]      # monotonic times within the window
    reports: Tally             # the failures since the last report
    blocked_until: float = 0.0


class FailureThrottle:
    """Thread-safe; times are ``time.monotonic()``."""

    def __init__(self, max_failures: int = MAX_FAILURES, window_s: float = WINDOW_S,
                 block_s: float = BLOCK_S, report_every_s: float = REPORT_EVERY_S) -> None:
        self.max_failures, self.window_s = max_failures, window_s
        self.block_s, self.report_every_s = block_s, report_every_s
        self._lock = threading.Lock()
        self._by_address: OrderedDict[str, _Record] = OrderedDict()

    def check(self, address: str) -> None:
        """Raise :class:`TooManyFailures` while ``address`` is refused."""
        now = time.monotonic()
        with self._lock:
            rec = self._by_address.get(address)
            if rec is not None and rec.blocked_until > now:
                wait = max(1, round(rec.blocked_until - now))
                raise TooManyFailures(f"too many wrong tokens from {address}: try again in "
                                      f"{wait} s", retry_after_s=wait)

    def failed(self, address: str) -> int:
        """A wrong token from ``address``. Returns how many to report now (0: not yet, the last
        report of this address was less than ``report_every_s`` ago)."""
        now = time.monotonic()
        with self._lock:
            rec = self._by_address.pop(address, None) or _Record([], Tally(self.report_every_s))
            self._by_address[address] = rec  # most recent last
            while len(self._by_address) > MAX_ADDRESSES:
                self._by_address.popitem(last=False)
            rec.failures = [t for t in rec.failures if now - t < self.window_s] + [now]
            if len(rec.failures) >= self.max_failures:
                rec.blocked_until = now + self.block_s
                rec.failures = []
            return rec.reports.add(now=now)
