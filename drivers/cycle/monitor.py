"""What the cycle thread hears and watches: the dispatch of every received frame (TPDO1,
EMCY, heartbeat, SDO answer, error frame) into the drives' live state, and the stop checks run
after each cycle's drain (TPDO freshness in SYNCs, heartbeat time-out, fault states, following
error, leaving Operation Enabled), each raising one alarm per drive.

One :class:`Monitor` belongs to each :class:`drivers.cycle.cycler.Cycler` and runs on its cycle
thread only; it owns the receive map and the rules' limits and reads the cycle's state (SYNC
index, stream, flags) through :class:`~drivers.cycle.cycle_state.CycleState`. The native core
(:mod:`drivers.native`) repeats the steady case of :meth:`Monitor.dispatch` (TPDO1, heartbeat)
and of :meth:`Monitor.check` in C and hands everything else back here.
"""
from __future__ import annotations

import time
from dataclasses import replace

import can

from ..errors import FaultInfo
from ..protocol import codec
from ..protocol.cia402 import STATE_MEMO as _STATE_OF
from ..protocol.cia402 import State, state_of
from ..protocol.codec import PDO1_LAYOUT as _CW_POS
from .cycle_state import CycleState
from .diagnosis import FaultDiagnosis
from .live import RING, AxisLive
from .stream import StreamEvent

#: kinds of a received COB-ID in the cycler's receive map
TPDO, EMCY, HB, SDO = range(4)
# Enum member access goes through the class (~70 ns each); the checks use bound names
_FAULT, _FAULT_REACTION, _OP_ENABLED = State.FAULT, State.FAULT_REACTION_ACTIVE, State.OPERATION_ENABLED


def position_losing(code: int) -> bool:
    """EMCY codes after which the drive's position reference can no longer be trusted
    (sensor/encoder 0x73xx, device hardware 0x5xxx, device software 0x6xxx)."""
    return code & 0xFF00 == 0x7300 or code & 0xF000 in (0x5000, 0x6000)

class Monitor:
    """Receive dispatch, alarms and stop checks of one cycler.

    Attributes
    ----------
    rx_map : dict, COB-ID -> (kind: TPDO/EMCY/HB/SDO, the drive's :class:`AxisLive`)
    fe_windows : list[int], per drive [counts] — the following-error window
    hb_limit_ns : int — heartbeat time-out
    bus_condition : codec.BusCondition — from the last error frame
    """

    def __init__(self, cycler: CycleState) -> None:
        self.cy = cycler
        cfg = cycler.cfg
        self.rx_map: dict[int, tuple[int, AxisLive]] = {}
        for a in cycler.axes:
            n = a.node_id
            self.rx_map[codec.TPDO1_BASE + n] = (TPDO, a)
            self.rx_map[codec.EMCY_BASE + n] = (EMCY, a)
            self.rx_map[codec.HEARTBEAT_BASE + n] = (HB, a)
            self.rx_map[codec.SDO_TX_BASE + n] = (SDO, a)
        self.fe_windows = [a.following_error_window for a in cfg.axes]
        self.hb_limit_ns = cfg.heartbeat_timeout_ms * 1_000_000
        self.bus_condition = codec.BusCondition(False, False, False)

    def dispatch(self, msg: can.Message, s: int) -> None:
        """One received frame (``s``: this cycle's SYNC index)."""
        rx_map = self.rx_map
        if msg.is_error_frame:
            cond = codec.decode_error_frame(msg.arbitration_id, bytes(msg.data))
            self.bus_condition = cond
            if cond.error_passive or cond.bus_off:
                self.cy.bus_problem(f"bus {'off' if cond.bus_off else 'error-passive'}")
            return
        if msg.is_extended_id:
            return
        hit = rx_map.get(msg.arbitration_id)
        if hit is None:
            return
        kind, ax = hit
        data = msg.data
        if kind == TPDO:
            if len(data) != 6:
                return
            ax.statusword, actual = _CW_POS.unpack(data)
            ax.actual = actual
            ts = msg.timestamp
            answered = s - RING + 1
            wall = self.cy.sync_wall
            for back in range(0, 3):
                if s - back >= 0 and ts >= wall[(s - back) % RING]:
                    answered = s - back
                    break
            if answered >= ax.tpdo_sync:
                ax.tpdo_sync = answered
                ax.fe = ax.ring[answered % RING] - actual if answered >= 0 else 0
            ax.tpdo_rx += 1
        elif kind == EMCY:
            if len(data) != 8:
                return
            em = codec.decode_emcy(bytes(data))
            ax.emcy = em
            ax.emcy_count += 1
            if em.code != 0:
                self.alarm(ax, "emcy", f"EMCY 0x{em.code:04X} {em.text}", emcy=em)
                if position_losing(em.code):
                    ax.referenced = False
        elif kind == HB:
            if len(data) != 1:
                return
            st = codec.decode_heartbeat(bytes(data))
            ax.hb_state = st
            ax.hb_ns = time.monotonic_ns()
            if st == codec.NmtState.BOOTUP:
                ax.bootups += 1
                ax.referenced = False
                if self.cy.monitoring:
                    self.alarm(ax, "nmt", "unexpected boot-up (drive reset)")
        elif len(data) == 8:  # SDO
            self.cy.sdo_responses[ax.node_id].put(bytes(data))

    def alarm(self, ax: AxisLive, source: str, text: str, emcy: codec.Emcy | None = None) -> None:
        em = emcy or ax.emcy if source in ("emcy", "statusword") else emcy
        info = FaultInfo(
            node_id=ax.node_id, source=source,
            emcy_code=em.code if em else None, error_register=em.register if em else None,
            register_bits=em.register_bits if em else (), vendor=em.vendor if em else b"",
            statusword=ax.statusword, text=text)
        ax.fault = info
        if ax.alarm and source != "emcy":
            return
        ax.alarm = True
        cy = self.cy
        cy.events.put(StreamEvent("fault", time.monotonic(), cy.sync_index, info.describe(),
                                  node_id=ax.node_id, fault=info))
        run = cy.stream
        if run is not None:
            run.stop("faulted", info.describe(), info)
        if cy.diagnosis is not None:  # after the stop is underway; never blocks
            cy.diagnosis.request(ax, info)

    def apply_diagnosis(self, diag: FaultDiagnosis) -> None:
        """Put the 0x603F codes read since the last cycle into the faults they belong to
        (``AxisLive.fault``, the stream's fault and message) and report each completed fault as
        a follow-up ``"fault"`` event (the cycle thread alone writes these)."""
        cy = self.cy
        done = diag.results
        while done:
            ax, info, code = done.popleft()
            ax.diag_pending -= 1
            if code is None:
                continue
            new = replace(info, error_code_603f=code)
            if ax.fault is info:
                ax.fault = new
            run = cy.stream
            if run is not None and run.fault is info:
                if run.message == info.describe():
                    run.message = new.describe()
                run.fault = new
            cy.events.put(StreamEvent("fault", time.monotonic(), cy.sync_index,
                                      new.describe(), node_id=ax.node_id, fault=new))

    def check(self, now_ns: int) -> None:
        """The stop checks after a cycle's drain; one alarm per drive at most."""
        cy = self.cy
        s = cy.sync_index
        hb_limit = self.hb_limit_ns
        tpdo_timeout = cy.tpdo_timeout_cycles
        sync_enabled = cy.sync_enabled
        run = cy.stream
        streaming = run is not None and run.result is None and run.stop_kind is None
        alarm = self.alarm
        for ax, window in zip(cy.axes, self.fe_windows):
            if ax.alarm:
                continue
            if sync_enabled and s - ax.tpdo_sync > tpdo_timeout:
                alarm(ax, "tpdo-timeout",
                            f"no TPDO1 for {s - ax.tpdo_sync} cycles (last answered SYNC {ax.tpdo_sync})")
                continue
            if ax.hb_ns and now_ns - ax.hb_ns > hb_limit:
                alarm(ax, "heartbeat-timeout",
                            f"no heartbeat for {(now_ns - ax.hb_ns) / 1e6:.0f} ms")
                continue
            sw = ax.statusword
            if sw is not None:
                st = _STATE_OF.get(sw)
                if st is None:
                    st = state_of(sw)
                if st is _FAULT or st is _FAULT_REACTION:
                    alarm(ax, "statusword", f"drive in {st.value}")
                    continue
                if streaming and st is _OP_ENABLED and abs(ax.fe) > window:
                    alarm(ax, "following-error",
                                f"following error {ax.fe} counts above window {window}")
                elif streaming and st is not _OP_ENABLED:
                    alarm(ax, "statusword", f"drive left operation enabled ({st.value})")
