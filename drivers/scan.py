"""Bus scan for commissioning: who is on the bus and what each node says about itself.

Passive apart from expedited SDO uploads: no NMT command, no SYNC, no host heartbeat, no write,
so it is safe on a bus whose drives are in any state (a drive whose heartbeat consumer watches
the host is not disturbed either). Integers only; the comparison with a machine file is the
application's (``app.hardware.commission``).

    with BusProbe.open_channel("socketcan", "can0") as probe:
        reports = scan(probe, expected=(1, 2, 3, 4), listen_s=1.0)

Per node (:class:`NodeReport`): heartbeats heard in the listen window and the last NMT state,
the measured heartbeat period, device type 0x1000, identity 0x1018:1..4, supported drive modes
0x6502, error register 0x1001 and the pre-defined error field 0x1003 (newest first). An object
the node does not have (SDO abort) or does not answer is None with the reason in ``problems``.
"""
from __future__ import annotations

import queue
import statistics
import threading
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any

import can

from .errors import DriveError, DriveTimeout, SdoAbort
from .protocol import codec
from .protocol.sdo import SdoClient

DEVICE_PROFILE_402 = 0x0192
#: bit of 0x6502 -> CiA 402 mode abbreviation
MODE_BITS = {0: "pp", 1: "vl", 2: "pv", 3: "tq", 5: "hm", 6: "ip", 7: "csp", 8: "csv", 9: "cst"}
#: modes of operation (0x6060 values) -> 0x6502 bit
MODE_BIT_OF = {1: 0, 2: 1, 3: 2, 4: 3, 6: 5, 7: 6, 8: 7, 9: 8, 10: 9}
IDENTITY_SUBS = {1: "vendor_id", 2: "product_code", 3: "revision", 4: "serial"}
MAX_HISTORY = 254


def mode_names(supported: int) -> tuple[str, ...]:
    """Names of the modes set in a 0x6502 value, lowest bit first."""
    return tuple(name for bit, name in MODE_BITS.items() if supported >> bit & 1)


@dataclass(frozen=True)
class NodeReport:
    """What one node said. ``heartbeat_period_ms`` is the median interval between the heartbeats
    heard (None below two). ``error_history``: 0x1003 entries (U32: bits 0-15 error code, 16-31
    manufacturer info), newest first; None if 0x1003 could not be read."""

    node_id: int
    heartbeats: int
    nmt_state: codec.NmtState | None
    heartbeat_period_ms: float | None
    answered: bool
    device_type: int | None = None
    identity: tuple[tuple[str, int | None], ...] = ()
    supported_modes: int | None = None
    error_register: int | None = None
    error_history: tuple[int, ...] | None = None
    problems: tuple[str, ...] = ()

    @property
    def heard(self) -> bool:
        return self.heartbeats > 0

    def identity_value(self, name: str) -> int | None:
        return dict(self.identity).get(name)


class BusProbe:
    """A receive thread on one bus (borrowed or owned): heartbeats of every node are recorded,
    SDO answers are routed to an :class:`~drivers.protocol.sdo.SdoClient`. Close it (context
    manager)."""

    def __init__(self, bus: can.BusABC, *, owns_bus: bool = False, sdo_timeout_s: float = 0.5):
        self.bus = bus
        self._owns_bus = owns_bus
        self._responses: dict[int, queue.Queue[bytes]] = {n: queue.Queue() for n in range(1, 128)}
        self._beats: dict[int, list[tuple[float, codec.NmtState]]] = {}
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self.sdo = SdoClient(self._send, self._responses, sdo_timeout_s)
        self._thread = threading.Thread(target=self._run, name="drivers-scan", daemon=True)
        self._thread.start()

    @classmethod
    def open_channel(cls, interface: str, channel: str, bitrate: int | None = None,
                     sdo_timeout_s: float = 0.5) -> BusProbe:
        from .lifecycle import open_bus

        return cls(open_bus(interface, channel, bitrate), owns_bus=True, sdo_timeout_s=sdo_timeout_s)

    def __enter__(self) -> BusProbe:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        if self._owns_bus:
            self.bus.shutdown()

    def _send(self, msg: can.Message) -> None:
        self.bus.send(msg)

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                msg = self.bus.recv(0.05)
            except can.CanError:
                continue
            if msg is None or msg.is_extended_id or msg.is_remote_frame:
                continue
            base, node = codec.split_cob_id(msg.arbitration_id)
            if node == 0:
                continue
            if base == codec.SDO_TX_BASE:
                self._responses[node].put(bytes(msg.data))
            elif base == codec.HEARTBEAT_BASE and len(msg.data) == 1:
                try:
                    state = codec.decode_heartbeat(bytes(msg.data))
                except ValueError:
                    continue
                with self._lock:
                    self._beats.setdefault(node, []).append((time.monotonic(), state))

    def heard(self) -> dict[int, list[tuple[float, codec.NmtState]]]:
        """Heartbeats (and boot-ups) received so far per node: [(monotonic s, state)]."""
        with self._lock:
            return {n: list(b) for n, b in self._beats.items()}


def _period_ms(beats: list[tuple[float, codec.NmtState]]) -> float | None:
    times = [t for t, s in beats if s != codec.NmtState.BOOTUP]
    if len(times) < 2:
        return None
    return round(statistics.median(b - a for a, b in zip(times, times[1:])) * 1000, 1)


def _reason(exc: DriveError) -> str:
    if isinstance(exc, SdoAbort):
        return f"0x{exc.index:04X}:{exc.subindex:02X} aborted 0x{exc.code:08X} " \
               f"({codec.SDO_ABORTS.get(exc.code, 'unknown')})"
    return str(exc)


def read_node(sdo: SdoClient, node_id: int,
              beats: Sequence[tuple[float, codec.NmtState]] = ()) -> NodeReport:
    """Read the identification and error objects of one node through ``sdo`` (a probe's, or a
    running DriveSystem's); a node that does not answer 0x1000 is not asked anything else."""
    problems: list[str] = []
    state = beats[-1][1] if beats else None
    common: dict[str, Any] = dict(node_id=node_id, heartbeats=len(beats), nmt_state=state,
                                  heartbeat_period_ms=_period_ms(list(beats)))
    try:
        device_type = sdo.upload(node_id, 0x1000, 0, "u32")
    except DriveTimeout:
        why = "no SDO answer"
        if state == codec.NmtState.STOPPED:
            why += " (NMT stopped: a stopped node answers no SDO)"
        return NodeReport(answered=False, problems=(why,), **common)
    except DriveError as exc:
        return NodeReport(answered=True, problems=(_reason(exc),), **common)

    def read(index: int, sub: int, type_: str) -> int | None:
        try:
            return sdo.upload(node_id, index, sub, type_)
        except DriveError as exc:
            problems.append(_reason(exc))
            return None

    identity = tuple((name, read(0x1018, sub, "u32")) for sub, name in IDENTITY_SUBS.items())
    modes = read(0x6502, 0, "u32")
    register = read(0x1001, 0, "u8")
    history: tuple[int, ...] | None = None
    count = read(0x1003, 0, "u8")
    if count is not None:
        entries = [read(0x1003, sub, "u32") for sub in range(1, min(count, MAX_HISTORY) + 1)]
        history = tuple(e for e in entries if e is not None)
    return NodeReport(answered=True, device_type=device_type, identity=identity,
                      supported_modes=modes, error_register=register, error_history=history,
                      problems=tuple(problems), **common)


def scan(probe: BusProbe, expected: Iterable[int] = (), listen_s: float = 1.0) -> tuple[NodeReport, ...]:
    """Listen ``listen_s`` [s] for heartbeats (the probe has been listening since it opened),
    then read every node heard and every ``expected`` node by SDO; sorted by node id."""
    time.sleep(max(0.0, listen_s))
    beats = probe.heard()
    nodes = sorted(set(beats) | set(expected))
    return tuple(read_node(probe.sdo, n, beats.get(n, [])) for n in nodes)
