"""The native cycle core (``drivers/native/_cyclecore.c``): loader and the arrays it works on.

A running stream's steady cycles — SYNC, RPDO1 per drive from the planned row, the host
heartbeat, the drain of TPDO1/heartbeat frames, the stop checks — are the same every cycle, and
in Python each one cost 90–160 µs of CPU on this project's VM, almost all of it bytecode run on
caches the sleep had left cold, plus the wait for the GIL behind any other thread of the motion
process. :class:`Core` runs up to ``max_cycles`` of them per call in C (ctypes releases the
GIL), and hands a cycle back to :mod:`drivers.cycle.cycler` the moment anything else happens; the
reason is :attr:`Core.reason` (``R_*``). The Python cycle remains the reference: every rule is
implemented there, the core only repeats the steady case of it, and the HIL and host suites
run both (``MOLDCLEAN_NATIVE=0`` selects the Python cycle everywhere).

The boundary is ``drivers/native/_cyclecore.h``: every slot index (``S_*`` state, ``A_*`` per drive,
``RG_*`` ring header), size and constant (``R_*``, ``MODE_*``, ``RING``, ``RX_RECORD`` …) is
written there once. The C core compiles it; this module parses it on import (:func:`parse_header`:
the names become the attributes of :data:`C`) and :func:`load` compares it with the table and ABI
version the built library exports (``mc_layout``, ``mc_abi_version``), refusing a library built
from another header with one log line. The library is built with the package (``setup.py``: the
optional extension module ``drivers.native._cyclecore``, so an install without a C compiler still
works, on the Python cycle) and found by importing it. :func:`load` returns None when it is
missing, refused or disabled; :func:`status` says which and why.
"""
from __future__ import annotations

import ctypes
import importlib
import logging
import os
import re
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

#: the one source of the core's slots, sizes and constants (both sides read it)
HEADER = Path(__file__).resolve().parent / "_cyclecore.h"
_LISTS = ("MC_CONSTANTS", "MC_STATE_SLOTS", "MC_AXIS_SLOTS", "MC_RING_SLOTS")


def parse_header(text: str) -> tuple[int, dict[str, int]]:
    """(MC_ABI_VERSION, {name: value}) of a ``_cyclecore.h``: the constants with their values,
    each slot list's slots with their indices (and its 0-wide last entry: the length) — the
    table the library built from that header returns from ``mc_layout``."""
    text = re.sub(r"/\*.*?\*/", " ", text, flags=re.S)
    version = re.search(r"^[ \t]*#[ \t]*define\s+MC_ABI_VERSION\s+(\d+)\s*$", text, re.M)
    if version is None:
        raise ValueError("no MC_ABI_VERSION")
    table: dict[str, int] = {}
    for name in _LISTS:
        m = re.search(rf"^[ \t]*#[ \t]*define\s+{name}\(X\)((?:.*\\\n)*.*)$", text, re.M)
        if m is None:
            raise ValueError(f"no {name}(X)")
        index = 0
        for entry, raw in re.findall(r"\bX\(\s*(\w+)\s*,\s*(\w+)\s*\)", m.group(1)):
            value = table[raw] if raw in table else int(raw, 0)
            if name == "MC_CONSTANTS":
                table[entry] = value
            else:
                table[entry], index = index, index + value
    return int(version.group(1)), table


class HeaderNames:
    """The header's names as attributes (``C.S_SYNC``): S_* (state slots, S_LEN of them), A_*
    (per-drive slots, AX_STRIDE of them), RG_* (ring header, RG_HDR), R_* (why mc_run returned),
    MODE_*, RING, FRAME, RX_RECORD, MAX_RX, MAX_CYCLES, MAX_AXES. Plain instance attributes (one
    dict lookup, as fast as a module constant); a name the header lacks is an AttributeError."""

    def __init__(self, table: dict[str, int]) -> None:
        self.__dict__.update(table)

    def __getattr__(self, name: str) -> int:  # only reached for a name the header lacks
        raise AttributeError(f"{HEADER.name} defines no {name}")


ABI_VERSION, LAYOUT = parse_header(HEADER.read_text())
#: the header's slots and constants
C = HeaderNames(LAYOUT)
#: targets remembered per axis, indexed by SYNC index % RING
RING = C.RING
#: reasons after which the last cycle's frames are out and Python finishes that cycle
HANDED_OVER = (C.R_AFTER_SEND, C.R_RX, C.R_CHECK)

_lib: ctypes.CDLL | None | bool = None
_why = ""


class _Entry(ctypes.Structure):
    _fields_ = [("name", ctypes.c_char_p), ("value", ctypes.c_int64)]


_SIGNATURES = {  # name: (restype, argtypes) of every call into the library
    "mc_abi_version": (ctypes.c_int64, []),
    "mc_layout": (ctypes.POINTER(_Entry), []),
    "mc_run": (ctypes.c_int64, [ctypes.c_void_p] * 7),
    "mc_kick": (None, [ctypes.c_void_p]),
    "mc_arm": (ctypes.c_int64, [ctypes.c_void_p]),
    "mc_ring_push": (ctypes.c_int64, [ctypes.c_void_p, ctypes.c_char_p]),
    "mc_ring_pop": (ctypes.c_int64, [ctypes.c_void_p, ctypes.c_char_p]),
    "mc_ring_len": (ctypes.c_int64, [ctypes.c_void_p]),
}


def _library_path() -> Path | str:
    """The built core's file (the extension module ``drivers.native._cyclecore``), or why there is
    none (a str)."""
    try:
        module = importlib.import_module("drivers.native._cyclecore")
    except ModuleNotFoundError as exc:
        if exc.name != "drivers.native._cyclecore":
            raise
        return "not built (installed without a C compiler?)"
    except ImportError as exc:  # e.g. a build from before the module had its init function
        return f"not loadable: {exc}"
    if module.__file__ is None:  # a namespace package of that name, not a built module
        return "not loadable: drivers.native._cyclecore has no file"
    return Path(module.__file__)


def _differences(theirs: dict[str, int]) -> list[str]:
    """What the library's table has other than the header's."""
    out = [f"{k} is {theirs[k]} there, {v} here" for k, v in LAYOUT.items()
           if k in theirs and theirs[k] != v]
    out += [f"it has no {k}" for k in LAYOUT if k not in theirs]
    out += [f"{k} is unknown here" for k in theirs if k not in LAYOUT]
    return out


def open_library(path: Path) -> tuple[ctypes.CDLL | None, str]:
    """Load one built core and check it against :data:`HEADER`: (library, "<file>, ABI <n>")
    or (None, why it was refused)."""
    try:
        lib = ctypes.CDLL(str(path))
        for name, (restype, argtypes) in _SIGNATURES.items():
            fn = getattr(lib, name)
            fn.restype, fn.argtypes = restype, argtypes
    except (OSError, AttributeError) as exc:
        return None, f"not loadable: {exc}"
    version = lib.mc_abi_version()
    if version != ABI_VERSION:
        return None, f"{path.name} is built for ABI {version}, {HEADER.name} says {ABI_VERSION}"
    theirs = {}
    table = lib.mc_layout()
    for i in range(4 * len(LAYOUT)):  # NULL-terminated; bounded against a broken one
        if table[i].name is None:
            break
        theirs[table[i].name.decode()] = table[i].value
    diff = _differences(theirs)
    if diff:
        more = f" (and {len(diff) - 3} more)" if len(diff) > 3 else ""
        return None, (f"{path.name} is built from another {HEADER.name} (ABI {version}): "
                      f"{'; '.join(diff[:3])}{more}")
    return lib, f"{path.name}, ABI {version}"


def _disabled() -> bool:
    return os.environ.get("MOLDCLEAN_NATIVE", "1").strip() in ("0", "false", "no", "off")


def load() -> ctypes.CDLL | None:
    """The core's library, or None (not built, refused, or ``MOLDCLEAN_NATIVE=0``). A built
    library that cannot be used is named once in the log; the Python cycle runs instead."""
    global _lib, _why
    if _disabled():
        return None
    if _lib is None:
        path = _library_path()
        if isinstance(path, str):
            lib, why = None, path
        else:
            lib, why = open_library(path)
        _lib, _why = (lib if lib is not None else False), why
        if lib is None and not why.startswith("not built"):
            log.warning("native cycle core refused, the Python cycle runs instead: %s", why)
    return _lib if isinstance(_lib, ctypes.CDLL) else None


def status() -> str:
    """'native (<file>)' or 'python (<why>)': which cycle runs a steady stream."""
    if _disabled():  # the library's own state stays cached for when it is enabled again
        return "python (disabled by MOLDCLEAN_NATIVE=0)"
    lib = load()
    return f"native ({_why})" if lib is not None else f"python ({_why})"


class Ring:
    """A bounded ring of fixed-size records in memory the core reads and writes too (the wire of
    a simulated bus, :mod:`drivers.transport.wire`). One producer and one consumer at a time; callers
    that share a side serialise themselves. ``push``/``pop`` go through the library's atomics."""

    def __init__(self, lib: ctypes.CDLL, capacity: int, record: int):
        self.a = np.zeros(C.RG_HDR + capacity * record // 8, dtype=np.int64)
        self.a[C.RG_CAP], self.a[C.RG_REC] = capacity, record
        self.addr = self.a.ctypes.data
        self._push, self._pop, self._len = lib.mc_ring_push, lib.mc_ring_pop, lib.mc_ring_len
        self._out = ctypes.create_string_buffer(record)

    def push(self, rec: bytes) -> bool:
        """False when full."""
        return bool(self._push(self.addr, rec))

    def pop(self) -> bytes | None:
        out = self._out
        return out.raw if self._pop(self.addr, out) else None

    def __len__(self) -> int:
        return int(self._len(self.addr))


class Core:
    """The arrays one cycle thread shares with the core (owned by that thread; :meth:`kick`
    is safe from any thread).

    Parameters
    ----------
    mode : C.MODE_RAW (fd: a bound CAN_RAW socket) or C.MODE_WIRE (rings: the wire's tx and rx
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
        self.st = np.zeros(C.S_LEN, dtype=np.int64)
        self._rings = rings  # kept alive with the core
        if rings is not None:
            self.st[C.S_TXRING], self.st[C.S_RXRING] = rings[0].addr, rings[1].addr
        self.st[C.S_DOORBELL] = doorbell
        self.ax = np.zeros((n_axes, C.AX_STRIDE), dtype=np.int64)
        self.wall = np.zeros(RING, dtype=np.float64)
        self.lat = np.zeros(C.MAX_CYCLES + 1, dtype=np.int64)
        self.rx = np.zeros(C.MAX_RX * C.RX_RECORD, dtype=np.uint8)
        self.tx = np.frombuffer(bytes(sync_frame) + bytes(hb_frame), dtype=np.uint8).copy()
        st = self.st
        st[C.S_MODE], st[C.S_FD], st[C.S_NAX], st[C.S_CYCLE_NS] = mode, fd, n_axes, cycle_ns
        st[C.S_HB_LIMIT_NS], st[C.S_HB_PERIOD_NS] = hb_limit_ns, hb_period_ns
        st[C.S_MAX_CYCLES] = max(1, min(int(max_cycles), C.MAX_CYCLES))
        st[C.S_HALF_NS] = cycle_ns // 2
        self._fn, self._kick, self._arm = lib.mc_run, lib.mc_kick, lib.mc_arm
        self._st = self.st.ctypes.data
        self._targets: np.ndarray | None = None
        self._args: tuple = ()

    def kick(self) -> None:
        """Make a running :meth:`run` hand back after its current cycle (any thread; an atomic
        add in the library, never a read-modify-write of the array here)."""
        self._kick(self._st)

    def arm(self) -> None:
        """Before :meth:`run` (the cycle thread): a :meth:`kick` from here on hands back."""
        self._arm(self._st)

    def set_targets(self, targets: np.ndarray) -> None:
        """The stream's planned rows, shape (n, n_axes), int64, C-contiguous (kept alive)."""
        if targets is not self._targets:
            self._targets = targets
            self.st[C.S_NROWS] = targets.shape[0]
            self._args = (self.st.ctypes.data, self.ax.ctypes.data, targets.ctypes.data,
                          self.wall.ctypes.data, self.lat.ctypes.data, self.rx.ctypes.data,
                          self.tx.ctypes.data)

    def run(self) -> int:
        """Run cycles until one must be handed back; returns the reason (``R_*``)."""
        return self._fn(*self._args)

    def rx_records(self) -> list[bytes]:
        """The frames the last :meth:`run` drained and left to Python (``R_RX``)."""
        n = int(self.st[C.S_NRX])
        raw = self.rx[:n * C.RX_RECORD].tobytes()
        return [raw[i:i + C.RX_RECORD] for i in range(0, len(raw), C.RX_RECORD)]
