"""The DriveSystem's step sequences (the layer of :class:`drivers.system.DriveSystem` on its
lifecycle, :mod:`drivers.lifecycle`):
commissioning (NMT reset, every SDO write read back, the mode check, NMT start, first TPDOs),
the enable walk to Operation Enabled, disable, the fault-reset edge and homing.

Each runs in the caller's thread and waits on cycle events (the cycle thread sends every
controlword, SDO and NMT frame) with an explicit timeout, failing with what it observed.
"""
from __future__ import annotations

import time
from collections.abc import Iterable

from .config import MODES
from .cycle.live import AxisLive
from .errors import CommissioningError, ConfigError, DriveError, DriveFault, DriveTimeout, FaultInfo
from .lifecycle import DriveLifecycle
from .protocol import codec
from .protocol.cia402 import (
    ENABLE_NEXT,
    ENABLE_PATH,
    SW_OMS12,
    SW_OMS13,
    SW_TARGET_REACHED,
    Controlword,
    State,
    decode_statusword,
    describe_statusword,
)

DEVICE_TYPE_402 = 0x0192


def interpolation_period(cycle_s: float) -> tuple[int, int]:
    """0x60C2 (value, index): whole ms -> (ms, -3), otherwise 0.1 ms steps -> (n, -4)."""
    us = round(cycle_s * 1e6)
    if us % 1000 == 0 and us // 1000 <= 255:
        return us // 1000, -3
    return us // 100, -4


class DriveSequences(DriveLifecycle):
    """Commissioning, enable/disable, fault reset and homing of
    :class:`~drivers.system.DriveSystem`, on the open bus of its lifecycle (``cycler``,
    ``config``, ``_sdo``, ``_axes``, ``_nmt``)."""

    def _write(self, node: int, index: int, sub: int, value: int, type_: str) -> None:
        self._sdo.download(node, index, sub, value, type_)
        back = self._sdo.upload(node, index, sub, type_)
        if back != value:
            raise CommissioningError(f"node {node}: 0x{index:04X}:{sub:02X} wrote {value:#x}, "
                                     f"read back {back:#x}")
        self.writes.append((node, index, sub, value))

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
                def attained(ax: AxisLive = ax) -> bool:
                    sw = ax.statusword or 0
                    return bool(sw & SW_OMS13 or (sw & SW_OMS12 and sw & SW_TARGET_REACHED) or ax.alarm)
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
                def answered(ax: AxisLive = ax, start: int = start) -> bool:
                    return ax.tpdo_sync > start + 1
                cy.wait_for(answered, 1.0)
                ax.hold_target = ax.actual
                ax.referenced = True
            finally:
                ax.homing = False
                ax.track_actual = False
