"""DriveSystem: commissioning, enable, homing, fault reset and streaming of N CiA 402 drives.

Owns (or borrows) one python-can bus and the one cycle thread (:mod:`drivers.cycler`). All methods
here run in the caller's thread and *wait on cycle events* with explicit timeouts; they never block
the cycle thread and never talk to the socket directly.
"""
from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass

import can
import numpy as np

from . import codec, rt
from .cia402 import (ENABLE_NEXT, ENABLE_PATH, SW_OMS12, SW_OMS13, SW_TARGET_REACHED, Controlword,
                     State, decode_statusword, describe_statusword)
from .config import MODES, BusConfig
from .cycler import Cycler
from .live import AxisLive
from .diagnosis import FaultDiagnosis, diagnosis_timeout_s
from .errors import (CommissioningError, ConfigError, DriveError, DriveFault, DriveTimeout,
                     FaultInfo, StreamRefused)
from .sdo import SdoClient
from .stream import DriveStatus, EventQueue, StreamHandle, StreamRun, StreamSnapshot
from .virtual_io import open_can

DEVICE_TYPE_402 = 0x0192
CAN_FILTERS = [{"can_id": base, "can_mask": 0x780, "extended": False}
               for base in (0x080, 0x180, 0x280, 0x580, 0x700)]


@dataclass(frozen=True)
class DriveSnapshot:
    name: str
    node_id: int
    state: str
    statusword: int | None
    actual: int | None
    following_error: int
    last_fault: FaultInfo | None
    alarm: bool
    referenced: bool
    tpdo_age_cycles: int | None
    heartbeat_state: str | None
    heartbeat_age_ms: float | None


#: bucket bounds of the cycle-lateness histogram [µs]
LATENESS_BOUNDS_US = (25, 50, 100, 200, 500, 1000, 2000, 5000, 10_000, 50_000)


@dataclass(frozen=True)
class SystemSnapshot:
    cycling: bool
    sync_index: int
    deadline_misses: int
    enobufs_retries: int
    streaming: bool
    drives: tuple[DriveSnapshot, ...]


@dataclass(frozen=True)
class LatenessHistogram:
    """Wake-up lateness of every cycle since the system opened (a Prometheus histogram).

    bounds_us : bucket upper bounds [µs];  le : cycles with lateness ≤ each bound
    count : all cycles;  sum_us : total lateness [µs] at bin resolution (1 µs below 1 ms)
    """

    bounds_us: tuple[int, ...]
    le: tuple[int, ...]
    count: int
    sum_us: int


def open_bus(interface: str, channel: str, bitrate: int | None = None) -> can.BusABC:
    """The bus for ``interface``/``channel``, always explicit (no python-can config files/env):
    ``virtual`` is the in-process bus (:mod:`drivers.virtual_io`), others python-can's."""
    kwargs: dict = {}
    if interface == "socketcan":
        kwargs["can_filters"] = CAN_FILTERS
    elif interface != "virtual" and bitrate:
        kwargs["bitrate"] = bitrate
    return open_can(interface, channel, **kwargs)


def interpolation_period(cycle_s: float) -> tuple[int, int]:
    """0x60C2 (value, index): whole ms -> (ms, -3), otherwise 0.1 ms steps -> (n, -4)."""
    us = round(cycle_s * 1e6)
    if us % 1000 == 0 and us // 1000 <= 255:
        return us // 1000, -3
    return us // 100, -4


class DriveSystem:
    """The drives on one bus. Use as a context manager; ``close()`` leaves them disabled."""

    def __init__(self, config: BusConfig, bus: can.BusABC | None = None):
        self.config = config.validate()
        self._bus = bus
        self._owns_bus = bus is None
        self.events = EventQueue(config.events_maxsize)
        self._cycler: Cycler | None = None
        self._diagnosis: FaultDiagnosis | None = None
        self.commissioned = False
        self._closed = False
        #: (node, index, sub, value) of every SDO write read back by the last commission()
        self.writes: list[tuple[int, int, int, int]] = []

    # --- lifecycle ----------------------------------------------------------------------
    def open(self) -> DriveSystem:
        if self._cycler is not None:
            return self
        if self._bus is None:
            self._bus = open_bus(self.config.interface, self.config.channel, self.config.bitrate)
        self._cycler = Cycler(self._bus, self.config, self.events)
        self._sdo = SdoClient(self._cycler.enqueue, self._cycler.sdo_responses,
                              self.config.sdo_timeout_s)
        self._diagnosis = FaultDiagnosis(self._cycler.axes, self._sdo,
                                         diagnosis_timeout_s(self.config.cycle_s),
                                         self.config.cycle_s)
        self._cycler.diagnosis = self._diagnosis.start()
        self._cycler.start()
        return self

    def __enter__(self) -> DriveSystem:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self, timeout_s: float = 2.0) -> None:
        """Stop any stream along the path, disable drives, NMT pre-operational, stop the thread."""
        if self._closed:
            return
        self._closed = True
        cy = self._cycler
        try:
            if cy is not None and cy.alive:
                run = cy.stream
                if run is not None and not run.done.is_set():
                    run.request("abort")
                    run.done.wait(timeout_s)
                if self.commissioned and cy.sync_enabled:
                    for ax in cy.axes:
                        ax.controlword = Controlword.SHUTDOWN
                        ax.track_actual = True
                    cy.wait_syncs(3, timeout_s)
                    cy.monitoring = False
                    cy.sync_enabled = False
                    cy.enqueue(self._nmt(codec.NmtCommand.ENTER_PRE_OPERATIONAL, 0))
                    cy.wait_for(lambda: not cy._queue, timeout_s)
        finally:
            if self._diagnosis is not None:
                self._diagnosis.close()
            if cy is not None:
                cy.close()
                run = cy.stream
                if run is not None and not run.done.is_set():
                    run.finish("stopped", "system closed")
            if self._owns_bus and self._bus is not None:
                self._bus.shutdown()

    def _crash_for_test(self) -> None:
        """Test hook: stop the cycle thread *without* any shutdown frames (like ``kill -9``)."""
        cy = self._cycler
        if self._diagnosis is not None:
            self._diagnosis.close()
        if cy is not None:
            cy.close()
            run = cy.stream
            if run is not None and not run.done.is_set():
                run.finish("stopped", "host stopped without shutdown (test crash)")
        self.commissioned = False

    # --- helpers ------------------------------------------------------------------------
    @property
    def cycler(self) -> Cycler:
        if self._cycler is None or not self._cycler.alive:
            raise DriveError("drive system is not open (use it as a context manager)")
        return self._cycler

    @staticmethod
    def _nmt(cmd: codec.NmtCommand, node: int) -> can.Message:
        return can.Message(arbitration_id=codec.NMT_ID, data=codec.encode_nmt(cmd, node),
                           is_extended_id=False)

    def _axes(self, names: Iterable[str] | None) -> list[AxisLive]:
        cy = self.cycler
        if names is None:
            return list(cy.axes)
        out = []
        for n in names:
            self.config.axis(n)
            out.append(next(a for a in cy.axes if a.name == n))
        return out

    def _write(self, node: int, index: int, sub: int, value: int, type_: str) -> None:
        self._sdo.download(node, index, sub, value, type_)
        back = self._sdo.upload(node, index, sub, type_)
        if back != value:
            raise CommissioningError(f"node {node}: 0x{index:04X}:{sub:02X} wrote {value:#x}, "
                                     f"read back {back:#x}")
        self.writes.append((node, index, sub, value))

    # --- commissioning ------------------------------------------------------------------
    def commission(self, timeout_s: float | None = None) -> None:
        """NMT reset communication, wait for every boot-up, SDO configuration with read-back,
        mode check (0x6502/0x6061), NMT start, then start cycling and wait for every TPDO1.
        Each of the three waits takes at most ``timeout_s`` (default ``config.boot_timeout_s``);
        each SDO transfer ``config.sdo_timeout_s``."""
        cy = self.cycler
        cfg = self.config
        if timeout_s is None:
            timeout_s = cfg.boot_timeout_s
        self.commissioned = False
        self.writes = []
        cy.monitoring = False
        cy.sync_enabled = False
        before = {a.node_id: a.bootups for a in cy.axes}
        cy.enqueue(self._nmt(codec.NmtCommand.RESET_COMMUNICATION, 0))
        if not cy.wait_for(lambda: all(a.bootups > before[a.node_id] for a in cy.axes), timeout_s):
            missing = [a.node_id for a in cy.axes if a.bootups <= before[a.node_id]]
            raise DriveTimeout(f"no boot-up from node(s) {missing} within {timeout_s} s",
                               node_id=missing[0], observed="no boot-up")
        for i, (ax, ac) in enumerate(zip(cy.axes, cfg.axes)):
            self._configure(i, ax.node_id, ac)
        for ax in cy.axes:
            ax.controlword = Controlword.DISABLE_VOLTAGE
            ax.track_actual = True
            ax.alarm = False
            ax.tpdo_sync = -1
            cy.enqueue(self._nmt(codec.NmtCommand.START, ax.node_id))
        if not cy.wait_for(lambda: all(a.hb_state == codec.NmtState.OPERATIONAL for a in cy.axes),
                           timeout_s):
            bad = [(a.node_id, a.hb_state.name if a.hb_state is not None else None)
                   for a in cy.axes if a.hb_state != codec.NmtState.OPERATIONAL]
            raise DriveTimeout(f"node(s) not operational after NMT start: {bad}",
                               node_id=bad[0][0], observed=str(bad[0][1]))
        cy.sync_enabled = True
        start_sync = cy.sync_index
        if not cy.wait_for(lambda: all(a.tpdo_sync > start_sync for a in cy.axes), timeout_s):
            missing = [a.node_id for a in cy.axes if a.tpdo_sync <= start_sync]
            raise DriveTimeout(f"no TPDO1 from node(s) {missing} after SYNC", node_id=missing[0],
                               observed="no TPDO1")
        cy.monitoring = True
        self.commissioned = True

    def _configure(self, i: int, n: int, ac) -> None:
        cfg = self.config
        up = self._sdo.upload
        dev = up(n, 0x1000, 0, "u32")
        if dev & 0xFFFF != DEVICE_TYPE_402:
            raise CommissioningError(f"node {n}: device type 0x{dev:08X} is not a CiA 402 drive")
        supported = up(n, 0x6502, 0, "u32")
        bit = 7 if ac.mode == "csp" else 6
        if not supported >> bit & 1:
            raise ConfigError(f"axes[{i}].mode", f"node {n} does not support {ac.mode!r} "
                              f"(0x6502 = 0x{supported:08X}); use 'ip' or 'csp' accordingly")
        w = self._write
        for k in range(4):  # disable every PDO first (drives often ship with TPDOs on)
            w(n, 0x1400 + k, 1, 0x80000000 | (codec.RPDO1_BASE + 0x100 * k + n), "u32")
            w(n, 0x1800 + k, 1, 0x80000000 | (codec.TPDO1_BASE + 0x100 * k + n), "u32")
        target_obj = 0x607A0020 if ac.mode == "csp" else 0x60C10120
        for mapping, entries in ((0x1600, (0x60400010, target_obj)),
                                 (0x1A00, (0x60410010, 0x60640020))):
            w(n, mapping, 0, 0, "u8")
            for sub, e in enumerate(entries, 1):
                w(n, mapping, sub, e, "u32")
            w(n, mapping, 0, len(entries), "u8")
        w(n, 0x1400, 2, 1, "u8")
        w(n, 0x1800, 2, 1, "u8")
        w(n, 0x1400, 1, codec.RPDO1_BASE + n, "u32")
        w(n, 0x1800, 1, codec.TPDO1_BASE + n, "u32")
        value, index = interpolation_period(cfg.cycle_s)
        w(n, 0x60C2, 1, value, "u8")
        w(n, 0x60C2, 2, index, "i8")
        w(n, 0x1006, 0, cfg.cycle_us, "u32")
        w(n, 0x1017, 0, cfg.drive_heartbeat_ms, "u16")
        w(n, 0x1016, 1, (cfg.host_node_id << 16) | cfg.heartbeat_timeout_ms, "u32")
        w(n, 0x6007, 0, cfg.abort_connection_option, "i16")
        w(n, 0x605A, 0, cfg.quick_stop_option, "i16")
        w(n, 0x605E, 0, cfg.fault_reaction_option, "i16")
        w(n, 0x6065, 0, ac.following_error_window, "u32")
        w(n, 0x6066, 0, ac.following_error_timeout_ms, "u16")
        w(n, 0x6085, 0, ac.quick_stop_decel, "u32")
        w(n, 0x6098, 0, ac.homing_method, "i8")
        if ac.mode == "ip":
            w(n, 0x60C0, 0, 0, "i16")
        self._set_mode(n, MODES[ac.mode])

    def _set_mode(self, n: int, mode: int) -> None:
        self._write(n, 0x6060, 0, mode, "i8")
        deadline = time.monotonic() + self.config.step_timeout_s
        while True:
            shown = self._sdo.upload(n, 0x6061, 0, "i8")
            if shown == mode:
                return
            if time.monotonic() > deadline:
                raise CommissioningError(f"node {n}: 0x6061 shows mode {shown}, expected {mode}")

    # --- state machine ------------------------------------------------------------------
    def _state(self, ax: AxisLive) -> State:
        return State.UNKNOWN if ax.statusword is None else decode_statusword(ax.statusword)

    def enable(self, timeout_s: float | None = None, axes: Iterable[str] | None = None) -> None:
        """Walk every drive to Operation Enabled with target = actual position; each step waits
        at most ``config.step_timeout_s`` and fails with the observed statusword."""
        cy = self.cycler
        if not self.commissioned:
            raise DriveError("commission() first")
        step_s = self.config.step_timeout_s
        deadline = time.monotonic() + (timeout_s if timeout_s is not None else 8 * step_s)
        todo = self._axes(axes)
        for ax in todo:
            ax.track_actual = True
        # judge states only by statuswords that answer a SYNC after the current controlwords
        # were applied (an RPDO sent after SYNC k acts at SYNC k+1): a stale Operation Enabled
        # from before e.g. reset_faults()' Disable Voltage must not end the walk early
        seen_from = cy.sync_index + 2
        cy.wait_for(lambda: all(a.tpdo_sync >= seen_from for a in todo), step_s)
        step_deadline = {ax.node_id: time.monotonic() + step_s for ax in todo}
        expected: dict[int, State | None] = {ax.node_id: None for ax in todo}
        while True:
            pending = []
            for ax in todo:
                st = self._state(ax)
                # bit 12: CSP "follows the target", IP "interpolation active" (bit 4 applied)
                follows = (ax.statusword or 0) & SW_OMS12
                if st == State.OPERATION_ENABLED and follows:
                    ax.hold_target = ax.actual
                    ax.track_actual = False
                    continue
                if st in (State.FAULT, State.FAULT_REACTION_ACTIVE):
                    ax.controlword = Controlword.DISABLE_VOLTAGE
                    raise DriveFault(ax.fault or FaultInfo(ax.node_id, "statusword",
                                     statusword=ax.statusword, text="drive in fault"),
                                     f"node {ax.node_id}: in {st.value} "
                                     f"({describe_statusword(ax.statusword or 0)}); reset_faults() first")
                pending.append(ax)
                cw = ENABLE_PATH.get(st)
                if cw is not None and expected[ax.node_id] != ENABLE_NEXT.get(st):
                    ax.controlword = cw
                    expected[ax.node_id] = ENABLE_NEXT.get(st)
                    step_deadline[ax.node_id] = time.monotonic() + step_s
                now = time.monotonic()
                if now > step_deadline[ax.node_id] or now > deadline:
                    want = expected[ax.node_id]
                    raise DriveTimeout(
                        f"node {ax.node_id}: stuck in {st.value} waiting for "
                        f"{want.value if want else 'a state change'}; statusword "
                        f"{describe_statusword(ax.statusword) if ax.statusword is not None else 'none'}",
                        node_id=ax.node_id,
                        observed=None if ax.statusword is None else f"0x{ax.statusword:04X}")
            if not pending:
                return
            cy.wait_syncs(1, 0.5)

    def disable(self, timeout_s: float | None = None) -> None:
        """Shutdown (0x0006) every drive and wait until none is in Operation Enabled (at most
        ``timeout_s``, default twice ``config.step_timeout_s``)."""
        cy = self.cycler
        if timeout_s is None:
            timeout_s = 2 * self.config.step_timeout_s
        for ax in cy.axes:
            ax.controlword = Controlword.SHUTDOWN
            ax.track_actual = True
        cy.kick()  # a stream's native cycles hand back to send it at once
        if not cy.wait_for(lambda: all(self._state(a) != State.OPERATION_ENABLED for a in cy.axes),
                           timeout_s):
            bad = [a.node_id for a in cy.axes if self._state(a) == State.OPERATION_ENABLED]
            raise DriveTimeout(f"node(s) {bad} still enabled after {timeout_s} s", node_id=bad[0])

    def reset_faults(self, timeout_s: float | None = None) -> None:
        """Fault reset as a real 0 -> 1 edge of controlword bit 7 over synchronous cycles (bit 7
        low for >= 2 SYNCs, then high until the drive leaves Fault), then clear host alarms.
        Each wait takes at most ``timeout_s`` (default four times ``config.step_timeout_s``)."""
        cy = self.cycler
        if timeout_s is None:
            timeout_s = 4 * self.config.step_timeout_s
        if cy.stream is not None:
            raise DriveError("cannot reset faults while a stream is active")
        cy.wait_for(lambda: all(self._state(a) != State.FAULT_REACTION_ACTIVE for a in cy.axes),
                    timeout_s)
        faulted = [a for a in cy.axes if self._state(a) == State.FAULT]
        for ax in cy.axes:
            ax.track_actual = True
            ax.controlword = Controlword.DISABLE_VOLTAGE
        if faulted:
            cy.wait_syncs(2, timeout_s)
            for ax in faulted:
                ax.controlword = Controlword.FAULT_RESET
            ok = cy.wait_for(lambda: all(self._state(a) != State.FAULT for a in faulted), timeout_s)
            for ax in faulted:
                ax.controlword = Controlword.DISABLE_VOLTAGE
            if not ok:
                ax = next(a for a in faulted if self._state(a) == State.FAULT)
                raise DriveTimeout(f"node {ax.node_id}: still in fault after reset edge; statusword "
                                   f"{describe_statusword(ax.statusword or 0)}", node_id=ax.node_id,
                                   observed=f"0x{ax.statusword or 0:04X}")
        start = cy.sync_index
        if not cy.wait_for(lambda: all(a.tpdo_sync > start for a in cy.axes), timeout_s):
            missing = [a.node_id for a in cy.axes if a.tpdo_sync <= start]
            raise DriveTimeout(f"node(s) {missing} still silent", node_id=missing[0])
        for ax in cy.axes:
            ax.alarm = False

    # --- homing -------------------------------------------------------------------------
    def home(self, axes: Iterable[str] | None = None, timeout_s: float = 30.0) -> None:
        """CiA 402 homing (0x6060 = 6) with each axis' ``homing_method``, one axis after the other;
        the drives must be enabled. Afterwards the axis is ``referenced`` and back in its mode."""
        cy = self.cycler
        if cy.stream is not None:
            raise DriveError("cannot home while a stream is active")
        for ax in self._axes(axes):
            ac = self.config.axes[ax.index]
            if self._state(ax) != State.OPERATION_ENABLED:
                raise DriveError(f"node {ax.node_id}: enable() before home() "
                                 f"(statusword {describe_statusword(ax.statusword or 0)})")
            ax.track_actual = True
            ax.homing = True
            try:
                self._set_mode(ax.node_id, 6)
                ax.controlword = Controlword.ENABLE_OPERATION
                cy.wait_syncs(2, 1.0)
                ax.controlword = Controlword.ENABLE_OPERATION | 0x10  # bit 4: homing start
                def attained() -> bool:
                    sw = ax.statusword or 0
                    return bool(sw & SW_OMS13) or (sw & SW_OMS12 and sw & SW_TARGET_REACHED) or ax.alarm
                if not cy.wait_for(attained, timeout_s):
                    raise DriveTimeout(f"node {ax.node_id}: homing not attained in {timeout_s} s; "
                                       f"statusword {describe_statusword(ax.statusword or 0)}",
                                       node_id=ax.node_id, observed=f"0x{ax.statusword or 0:04X}")
                sw = ax.statusword or 0
                if sw & SW_OMS13 or ax.alarm:
                    raise DriveFault(ax.fault or FaultInfo(ax.node_id, "homing", statusword=sw,
                                                           text="homing error"))
                ax.controlword = Controlword.ENABLE_OPERATION
                cy.wait_syncs(2, 1.0)
                self._set_mode(ax.node_id, MODES[ac.mode])
                start = cy.sync_index
                cy.wait_for(lambda: ax.tpdo_sync > start + 1, 1.0)
                ax.hold_target = ax.actual
                ax.referenced = True
            finally:
                ax.homing = False
                ax.track_actual = False

    # --- observation --------------------------------------------------------------------
    def actual_positions(self) -> np.ndarray:
        """Position actual of every axis, shape (n_axes,), int64 counts (latest TPDO1)."""
        cy = self.cycler
        missing = [a.node_id for a in cy.axes if a.actual is None]
        if missing:
            raise DriveError(f"no position from node(s) {missing} yet")
        return np.array([a.actual for a in cy.axes], dtype=np.int64)

    def snapshot(self) -> SystemSnapshot:
        cy = self._cycler
        if cy is None:
            return SystemSnapshot(False, -1, 0, 0, False, ())
        now = time.monotonic_ns()
        drives = []
        for ax in cy.axes:
            st = self._state(ax)
            drives.append(DriveSnapshot(
                name=ax.name, node_id=ax.node_id, state=st.value, statusword=ax.statusword,
                actual=ax.actual, following_error=ax.fe, last_fault=ax.fault, alarm=ax.alarm,
                referenced=ax.referenced,
                tpdo_age_cycles=None if ax.tpdo_sync < 0 else cy.sync_index - ax.tpdo_sync,
                heartbeat_state=ax.hb_state.name.lower() if ax.hb_state is not None else None,
                heartbeat_age_ms=(now - ax.hb_ns) / 1e6 if ax.hb_ns else None))
        return SystemSnapshot(cy.sync_enabled, cy.sync_index, cy.deadline_misses,
                              cy.enobufs_retries, cy.stream is not None, tuple(drives))

    def lateness_histogram(self) -> LatenessHistogram:
        """Cumulative lateness histogram of the cycle thread (for metrics; O(bins), so ask for
        it when scraping, not every poll)."""
        cy = self._cycler
        if cy is None:
            return LatenessHistogram(LATENESS_BOUNDS_US, (0,) * len(LATENESS_BOUNDS_US), 0, 0)
        le, count, total_us = cy.hist.cumulative(LATENESS_BOUNDS_US)
        return LatenessHistogram(LATENESS_BOUNDS_US, le, count, total_us)

    def cycle_timing(self, measure_work: bool | None = None) -> rt.CycleTiming:
        """The cycle thread's cumulative timing counters (:class:`drivers.rt.CycleTiming`);
        ``measure_work`` True/False first switches the per-cycle work clock on/off (two CPU
        clock reads a cycle; benchmarks only). O(bins): not for every poll."""
        cy = self.cycler
        if measure_work is not None:
            cy.measure_work = bool(measure_work)
        t = cy._thread
        return rt.CycleTiming(tuple(cy.hist.bins), cy.cycles, cy.deadline_misses,
                              cy.thread_cpu_ns() or 0, cy.work_ns_total, cy.work_cycles,
                              cy.sched, cy.cycle_ns, t.native_id if t is not None else None,
                              cy.cycle_core, cy.native_cycles, cy.native_work_ns,
                              cy.native_work_cycles)

    # --- streaming ----------------------------------------------------------------------
    def start_stream(self, targets: np.ndarray, *, first_cycle: int = 0) -> StreamHandle:
        """Stream ``targets`` (shape (n, n_axes), int64 counts, one row per cycle) from row
        ``first_cycle``. Refused before any frame if the first row is not the actual position
        (± ``config.start_tolerance``), a step exceeds ``max_step`` or a target leaves the soft
        limits, or a drive is not enabled."""
        cy = self.cycler
        cfg = self.config
        t = np.asarray(targets)
        m = len(cfg.axes)
        if t.ndim != 2 or t.shape[1] != m or t.shape[0] < 1:
            raise StreamRefused(f"targets must have shape (n, {m}), got {t.shape}")
        if not np.issubdtype(t.dtype, np.integer):
            raise StreamRefused(f"targets must be integer counts, got dtype {t.dtype}")
        t = t.astype(np.int64)
        if not 0 <= first_cycle < t.shape[0]:
            raise StreamRefused(f"first_cycle {first_cycle} outside 0..{t.shape[0] - 1}",
                                index=first_cycle)
        if cy.stream is not None:
            raise StreamRefused("a stream is already active")
        if not self.commissioned or not cy.sync_enabled:
            raise StreamRefused("drives are not commissioned / not cycling")
        for ax in cy.axes:
            st = self._state(ax)
            if ax.alarm or st != State.OPERATION_ENABLED:
                alarm = ""
                if ax.alarm:
                    alarm = " with an active alarm" + (f" ({ax.fault.describe()})"
                                                       if ax.fault is not None else "")
                raise StreamRefused(f"axis {ax.name!r} (node {ax.node_id}) is {st.value}{alarm}; "
                                    "enable() first", axis=ax.name)
        if (t < -2**31).any() or (t >= 2**31).any():
            raise StreamRefused("targets must fit 32-bit positions")
        tt = t[first_cycle:]
        actual = self.actual_positions()
        for i, ac in enumerate(cfg.axes):
            if abs(int(tt[0, i]) - int(actual[i])) > cfg.start_tolerance:
                raise StreamRefused(
                    f"axis {ac.name!r}: first target {int(tt[0, i])} != actual position "
                    f"{int(actual[i])} (tolerance {cfg.start_tolerance} counts)",
                    axis=ac.name, index=first_cycle)
            if tt.shape[0] > 1:
                steps = np.abs(np.diff(tt[:, i]))
                k = int(np.argmax(steps))
                if steps[k] > ac.max_step:
                    raise StreamRefused(
                        f"axis {ac.name!r}: step {int(steps[k])} counts at cycle "
                        f"{first_cycle + k}->{first_cycle + k + 1} exceeds max_step {ac.max_step}",
                        axis=ac.name, index=first_cycle + k)
            for bound, bad in ((ac.min_counts, lambda b: tt[:, i] < b),
                               (ac.max_counts, lambda b: tt[:, i] > b)):
                if bound is not None and bad(bound).any():
                    k = int(np.argmax(bad(bound)))
                    raise StreamRefused(
                        f"axis {ac.name!r}: target {int(tt[k, i])} at cycle {first_cycle + k} "
                        f"outside soft limits [{ac.min_counts}, {ac.max_counts}]",
                        axis=ac.name, index=first_cycle + k)
        a_max = np.array([ac.a_max for ac in cfg.axes], dtype=np.float64)
        run = StreamRun(t, first_cycle, a_max, cfg.cycle_s, EventQueue(cfg.events_maxsize),
                        self.events)
        run.misses0, run.enobufs0 = cy.deadline_misses, cy.enobufs_retries
        run.gc.__enter__()
        cy.stream = run
        return StreamHandle(run, self._stream_snapshot)

    def _stream_snapshot(self, run: StreamRun) -> StreamSnapshot:
        cy = self._cycler
        sync_index, rows = cy.published if cy is not None and cy.published else (-1, ())
        lat = run.hist.summary()
        drives = tuple(DriveStatus(ax.node_id, sw, act, fe, sync_index - ts if ts >= 0 else -1)
                       for ax, (sw, act, fe, ts) in zip(cy.axes, rows)) if cy else ()
        return StreamSnapshot(
            state=run.state, cycle_sent=run.sent, cycle_acked=run.acked,
            path_index=run.scaler.u, rate=run.scaler.r, lateness_p50_us=lat["p50_us"],
            lateness_p99_us=lat["p99_us"], lateness_max_us=lat["max_us"],
            deadline_misses=cy.deadline_misses - run.misses0 if cy else 0,
            enobufs_retries=cy.enobufs_retries - run.enobufs0 if cy else 0, drives=drives,
            message=run.message)
