"""The tests' one way to wait for what sends no event: a process leaving, a file appearing, a
port listening, a simulated drive's dictionary changing. Everything that has an event (a CAN
frame, a cycle, an SSE message) is waited on through it instead.

``until(cond, timeout_s, what)`` calls ``cond()`` every ``every_s`` until it returns something
true and returns that; after ``timeout_s`` it fails naming ``what``. ``alive()``, when given, is
asserted every round, so a process that died fails at once with its own message instead of
after the timeout.
"""
from __future__ import annotations

import time
from collections.abc import Callable
from typing import TypeVar

T = TypeVar("T")


def until(cond: Callable[[], T], timeout_s: float, what: str, every_s: float = 0.02,
          alive: Callable[[], object] | None = None) -> T:
    """The first true value of ``cond()``; AssertionError ``"<what> within <timeout_s> s"``."""
    deadline = time.monotonic() + timeout_s
    while True:
        if alive is not None:
            alive()
        value = cond()
        if value:
            return value
        if time.monotonic() >= deadline:
            raise AssertionError(f"not {what} within {timeout_s} s")
        time.sleep(every_s)


def quietly(call: Callable[[], T], *errors: type[BaseException]) -> T | None:
    """``call()``, or None when it raises one of ``errors`` (a port not listening yet)."""
    try:
        return call()
    except errors:
        return None
