"""Fault diagnosis off the cycle thread: the drive's own error code (0x603F) after an alarm.

When the cycle thread raises a drive alarm (:meth:`drivers.cycle.cycler.Cycler._alarm`: EMCY, Fault
in the statusword, a silent drive, a following error …) it has already started the controlled stop
along the path; it then hands the alarm to :class:`FaultDiagnosis` (one ``SimpleQueue.put``, no
lock, no I/O). This thread reads 0x603F:00 (U16) from the faulted node by expedited SDO — the
request goes out through the cycle thread's frame queue, the answer comes back through
``Cycler.sdo_responses`` like every SDO — with a short timeout, and posts the result back. The
cycle thread applies it (it alone writes ``AxisLive.fault`` and the stream's fault): the
:class:`~drivers.errors.FaultInfo` in the stream result, the status snapshot, ``DriveFault``
and a follow-up ``"fault"`` event then carries ``error_code_603f``.

A drive that does not answer (silent, SDO abort, a transfer busy for longer than the timeout)
leaves ``error_code_603f`` None; nothing waits for it except the stream's *result*, which the
cycle thread holds back by at most :attr:`wait_cycles` after the drives were shut down at
standstill (the stop itself never waits).
"""
from __future__ import annotations

import collections
import logging
import math
import queue
import threading

from ..errors import DriveError, FaultInfo
from ..protocol.sdo import SdoClient
from .live import AxisLive

log = logging.getLogger("drivers.diagnosis")
ERROR_CODE = (0x603F, 0x00)
MIN_TIMEOUT_S = 0.5      # SDO timeout floor [s] (0.2 s flaked under a loaded test run)
TIMEOUT_CYCLES = 10      # ... or this many cycles, whichever is longer (UML runs 20 ms cycles)


def diagnosis_timeout_s(cycle_s: float) -> float:
    """SDO timeout [s] of the 0x603F read: a queued request goes out within one cycle and the
    answer is drained in the next, so 10 cycles (at least 0.5 s) is ample for a live drive."""
    return max(MIN_TIMEOUT_S, TIMEOUT_CYCLES * cycle_s)


class FaultDiagnosis:
    """One thread per :class:`~drivers.system.DriveSystem`, from ``open()`` to ``close()``."""

    def __init__(self, axes: list[AxisLive], sdo: SdoClient, timeout_s: float, cycle_s: float):
        self._axes = axes
        self._sdo = sdo
        self.timeout_s = timeout_s
        #: cycles the stream result may wait for a pending read after the shutdown at standstill
        self.wait_cycles = math.ceil(timeout_s / cycle_s) + 3
        self._requests: queue.SimpleQueue[tuple[AxisLive, FaultInfo] | None] = queue.SimpleQueue()
        #: (axis, alarm, code or None) read by this thread, not yet applied by the cycle thread
        self.results: collections.deque[tuple[AxisLive, FaultInfo, int | None]] = collections.deque()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.reads = 0
        self.failures = 0

    # --- lifecycle ----------------------------------------------------------------------
    def start(self) -> FaultDiagnosis:
        self._thread = threading.Thread(target=self._run, name="drivers-diagnosis", daemon=True)
        self._thread.start()
        return self

    def close(self, timeout: float = 2.0) -> None:
        self._stop.set()
        self._requests.put(None)
        t = self._thread
        if t is not None:
            t.join(timeout)
            self._thread = None

    # --- cycle thread side --------------------------------------------------------------
    def request(self, ax: AxisLive, info: FaultInfo) -> None:
        """Called by the cycle thread for every reported alarm; never blocks."""
        ax.diag_pending += 1
        self._requests.put((ax, info))

    def pending(self) -> bool:
        """Whether an alarm still waits for its 0x603F read (cycle thread)."""
        return any(a.diag_pending for a in self._axes)

    # --- the thread ---------------------------------------------------------------------
    def _run(self) -> None:
        while not self._stop.is_set():
            item = self._requests.get()
            if item is None:
                continue
            batch = [item]
            while True:  # coalesce: one read per node for every alarm queued meanwhile
                try:
                    more = self._requests.get_nowait()
                except queue.Empty:
                    break
                if more is not None:
                    batch.append(more)
            codes: dict[int, int | None] = {}
            for ax, info in batch:
                if ax.node_id not in codes:
                    codes[ax.node_id] = None if self._stop.is_set() else self._read(ax.node_id)
                self.results.append((ax, info, codes[ax.node_id]))

    def _read(self, node_id: int) -> int | None:
        index, sub = ERROR_CODE
        try:
            code = self._sdo.upload(node_id, index, sub, "u16", timeout_s=self.timeout_s)
        except DriveError as exc:  # DriveTimeout (silent / busy), SdoAbort, a wrong answer
            self.failures += 1
            log.info("node %d: 0x603F not read after the alarm: %s", node_id, exc)
            return None
        self.reads += 1
        return code
