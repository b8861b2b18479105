"""The native cycle core (``drivers/_cyclecore.c``): loader and the arrays it works on.

A running stream's steady cycles — SYNC, RPDO1 per drive from the planned row, the host
heartbeat, the drain of TPDO1/heartbeat frames, the stop checks — are the same every cycle, and
in Python each one cost 90–160 µs of CPU on this project's VM, almost all of it bytecode run on
caches the sleep had left cold, plus the wait for the GIL behind any other thread of the motion
process. :class:`Core` runs up to ``max_cycles`` of them per call in C (ctypes releases the
GIL), and hands a cycle back to :mod:`drivers.cycler` the moment anything else happens; the
reason is :attr:`Core.reason` (``R_*``). The Python cycle remains the reference: every rule is
implemented there, the core only repeats the steady case of it, and the HIL and host suites
run both (``MOLDCLEAN_NATIVE=0`` selects the Python cycle everywhere).

The library is built with the package (``setup.py``: an optional extension, so an install
without a C compiler still works, on the Python cycle). :func:`load` returns None when it is
missing or disabled; :func:`status` says which and why.
"""
from __future__ import annotations

import ctypes
import importlib.machinery
import os
from pathlib import Path

import numpy as np

from .live import RING

# state indices: the order of the enum in _cyclecore.c
(S_MODE, S_FD, S_CYCLE_NS, S_NAX, S_TPDO_TIMEOUT, S_HB_LIMIT_NS, S_HB_PERIOD_NS,
 S_MAX_CYCLES, S_NROWS, S_MEASURE, S_HALF_NS,
 S_NEXT_NS, S_SYNC, S_U, S_SYNC0, S_NEXT_HB, S_ACKED,
 S_KICK, S_KICK_SEEN,
 S_REASON, S_NOW, S_LATE, S_T0, S_NRX, S_NLAT, S_WORK_NS, S_WORK_CYCLES,
 S_ENOBUFS, S_FAILURES, S_SYNC_FAILED, S_SENT, S_TXRING, S_RXRING, S_DOORBELL,
 S_LEN) = range(35)
# per-drive fields
(A_NODE, A_CW, A_SW, A_ACTUAL, A_TPDO_SYNC, A_FE, A_WINDOW, A_HB_NS, A_TPDO_RX, A_HB_OP,
 A_RING) = range(11)
AX_STRIDE = A_RING + RING
# why mc_run returned
R_BUDGET, R_KICK, R_MISS, R_REDO, R_AFTER_SEND, R_RX, R_CHECK, R_END, R_BADARG = range(1, 10)
#: reasons after which the last cycle's frames are out and Python finishes that cycle
HANDED_OVER = (R_AFTER_SEND, R_RX, R_CHECK)
MODE_RAW, MODE_WIRE = 1, 2
RG_HEAD, RG_TAIL, RG_CAP, RG_REC, RG_HDR = range(5)  # ring header (int64 words)
RX_RECORD = 24  # 16-byte can_frame + receive time (double, s)
MAX_RX = 256
MAX_CYCLES = 64

_lib: ctypes.CDLL | None | bool = None
_why = ""


def _library_path() -> Path | None:
    here = Path(__file__).resolve().parent
    for suffix in importlib.machinery.EXTENSION_SUFFIXES:
        p = here / f"_cyclecore{suffix}"
        if p.is_file():
            return p
    return None


def load() -> ctypes.CDLL | None:
    """The core's library, or None (not built, not loadable, or ``MOLDCLEAN_NATIVE=0``)."""
    global _lib, _why
    if os.environ.get("MOLDCLEAN_NATIVE", "1").strip() in ("0", "false", "no", "off"):
        _why = "disabled by MOLDCLEAN_NATIVE=0"
        return None
    if _lib is None:
        path = _library_path()
        if path is None:
            _lib, _why = False, "not built (installed without a C compiler?)"
        else:
            try:
                lib = ctypes.CDLL(str(path))
                fn = lib.mc_run
                fn.restype = ctypes.c_int64
                fn.argtypes = [ctypes.c_void_p] * 7
                for name in ("mc_ring_push", "mc_ring_pop"):
                    f = getattr(lib, name)
                    f.restype = ctypes.c_int64
                    f.argtypes = [ctypes.c_void_p, ctypes.c_char_p]
                _lib, _why = lib, str(path.name)
            except (OSError, AttributeError) as exc:
                _lib, _why = False, f"not loadable: {exc}"
    return _lib or None


def status() -> str:
    """'native (<file>)' or 'python (<why>)': which cycle runs a steady stream."""
    lib = load()
    return f"native ({_why})" if lib is not None else f"python ({_why})"


class Ring:
    """A bounded ring of fixed-size records in memory the core reads and writes too (the wire of
    a simulated bus, :mod:`drivers.wire`). One producer and one consumer at a time; callers
    that share a side serialise themselves. ``push``/``pop`` go through the library's atomics."""

    def __init__(self, lib: ctypes.CDLL, capacity: int, record: int):
        self.a = np.zeros(RG_HDR + capacity * record // 8, dtype=np.int64)
        self.a[RG_CAP], self.a[RG_REC] = capacity, record
        self.addr = self.a.ctypes.data
        self._push, self._pop = lib.mc_ring_push, lib.mc_ring_pop
        self._out = ctypes.create_string_buffer(record)

    def push(self, rec: bytes) -> bool:
        """False when full."""
        return bool(self._push(self.addr, rec))

    def pop(self) -> bytes | None:
        out = self._out
        return out.raw if self._pop(self.addr, out) else None

    def __len__(self) -> int:
        return int(self.a[RG_HEAD] - self.a[RG_TAIL])


class Core:
    """The arrays one cycle thread shares with the core (owned by that thread; :meth:`kick`
    is safe from any thread).

    Parameters
    ----------
    mode : MODE_RAW (fd: a bound CAN_RAW socket) or MODE_WIRE (rings: the wire's tx and rx
        :class:`Ring`, doorbell: its eventfd, written once a cycle; fd unused)
    fd : int
    n_axes : int
    cycle_ns, tpdo_timeout, hb_limit_ns, hb_period_ns, max_cycles : int
    sync_frame, hb_frame : bytes, 16 each — the prebuilt SYNC and host-heartbeat can_frames
    """

    def __init__(self, lib: ctypes.CDLL, mode: int, fd: int, n_axes: int, cycle_ns: int,
                 hb_limit_ns: int, hb_period_ns: int, max_cycles: int,
                 sync_frame: bytes, hb_frame: bytes, rings: tuple[Ring, Ring] | None = None,
                 doorbell: int = -1):
        self.st = np.zeros(S_LEN, dtype=np.int64)
        self._rings = rings  # kept alive with the core
        if rings is not None:
            self.st[S_TXRING], self.st[S_RXRING] = rings[0].addr, rings[1].addr
        self.st[S_DOORBELL] = doorbell
        self.ax = np.zeros((n_axes, AX_STRIDE), dtype=np.int64)
        self.wall = np.zeros(RING, dtype=np.float64)
        self.lat = np.zeros(MAX_CYCLES + 1, dtype=np.int64)
        self.rx = np.zeros(MAX_RX * RX_RECORD, dtype=np.uint8)
        self.tx = np.frombuffer(bytes(sync_frame) + bytes(hb_frame), dtype=np.uint8).copy()
        st = self.st
        st[S_MODE], st[S_FD], st[S_NAX], st[S_CYCLE_NS] = mode, fd, n_axes, cycle_ns
        st[S_HB_LIMIT_NS], st[S_HB_PERIOD_NS] = hb_limit_ns, hb_period_ns
        st[S_MAX_CYCLES] = max(1, min(int(max_cycles), MAX_CYCLES))
        st[S_HALF_NS] = cycle_ns // 2
        self._fn = lib.mc_run
        self._targets: np.ndarray | None = None
        self._args: tuple = ()

    def kick(self) -> None:
        """Make a running :meth:`run` hand back after its current cycle (any thread)."""
        self.st[S_KICK] += 1

    def set_targets(self, targets: np.ndarray) -> None:
        """The stream's planned rows, shape (n, n_axes), int64, C-contiguous (kept alive)."""
        if targets is not self._targets:
            self._targets = targets
            self.st[S_NROWS] = targets.shape[0]
            self._args = (self.st.ctypes.data, self.ax.ctypes.data, targets.ctypes.data,
                          self.wall.ctypes.data, self.lat.ctypes.data, self.rx.ctypes.data,
                          self.tx.ctypes.data)

    def run(self) -> int:
        """Run cycles until one must be handed back; returns the reason (``R_*``)."""
        return self._fn(*self._args)

    def rx_records(self) -> list[bytes]:
        """The frames the last :meth:`run` drained and left to Python (``R_RX``)."""
        n = int(self.st[S_NRX])
        raw = self.rx[:n * RX_RECORD].tobytes()
        return [raw[i:i + RX_RECORD] for i in range(0, len(raw), RX_RECORD)]
