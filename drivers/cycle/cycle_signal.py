"""How a control thread waits for the cycle thread: :class:`CycleSignal`, a condition the
cycle thread notifies after each cycle *only when someone waits*, and the waiter's loop that
re-evaluates its predicate after every cycle outside any lock the cycle thread needs.
"""
from __future__ import annotations

import threading
import time
from collections.abc import Callable


class CycleSignal:
    """Wakes the threads inside :meth:`wait_for` after a cycle (:meth:`notify`, cycle thread)."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self._waiting = 0  # threads inside wait_for (guarded by cond)

    def notify(self, always: bool = False) -> None:
        """After a cycle: wake the waiters, if any (``always``: also when none is counted, as
        the thread ends). The count is read under the lock (uncontended: waiters hold it only
        between their checks), so a waiter about to wait is never missed."""
        with self.cond:
            if always or self._waiting:
                self.cond.notify_all()

    def wait_for(self, predicate: Callable[[], bool], timeout: float, cycles: Callable[[], int],
                 alive: Callable[[], bool]) -> bool:
        """Re-evaluate ``predicate`` after every cycle (``cycles()`` moved) until it holds;
        False after ``timeout`` s or, once ``alive()`` is false, whatever it says then."""
        deadline = time.monotonic() + timeout
        cond = self.cond
        while True:
            if predicate():
                return True
            if not alive():
                return predicate()
            left = deadline - time.monotonic()
            if left <= 0:
                return False
            with cond:
                self._waiting += 1
                try:
                    def moved(seen: int = cycles()) -> bool:
                        return cycles() != seen or not alive()
                    cond.wait_for(moved, min(left, 0.05))
                finally:
                    self._waiting -= 1
