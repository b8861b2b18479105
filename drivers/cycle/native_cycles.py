"""The cycle thread's side of the native core (:mod:`drivers.native`): when a stream may run
natively, the state going in, the state coming back, and the finish of a handed-back cycle.

One :class:`NativeCycles` belongs to each :class:`drivers.cycle.cycler.Cycler` that has a core and
runs on its cycle thread only, reading and writing the cycler's state through
:class:`~drivers.cycle.cycle_state.CycleState`. The core repeats the
Python cycle's steady case, so the rule here is: enter only when the Python cycle would do
nothing but that steady case (a running stream at full rate on integral rows, every drive
Operation Enabled with no alarm, nothing queued, no request, no diagnosis waiting, no miss
streak, no lease to watch), and on return put back exactly what the Python cycle would have changed.
"""
from __future__ import annotations

import ctypes
import time

import can

from .. import native
from ..protocol import codec
from ..protocol.cia402 import CW_OMS4, State, state_of
from ..transport.cycle_io import CycleIO
from ..transport.wire import parse_record
from .cycle_state import CycleState
from .live import RING
from .monitor import Monitor
from .stream import StreamEvent
from .tx_frames import TxFrames

_OP_ENABLED = State.OPERATION_ENABLED
_NMT_OP = codec.NmtState.OPERATIONAL
_C = native.C
#: the core hands back to Python at least this often [s] (snapshot freshness, waiters)
HANDBACK_S = 0.064


class NativeCycles:
    """The native-core glue of one cycler: whether the next cycles may run in the core, the
    state in and out of it, and the finish of a cycle it handed back."""

    def __init__(self, cycler: CycleState, core: native.Core, fe_windows: list[int]) -> None:
        self.cy = cycler
        self.core = core
        self.fe_windows = fe_windows  # per drive [counts], the monitor's

    @classmethod
    def attach(cls, cycler: CycleState, lib: ctypes.CDLL | None, io: CycleIO, tx: TxFrames,
               monitor: Monitor, hb_period_ns: int) -> NativeCycles | None:
        """The native cycles of ``cycler`` on its I/O path ``io``, or None without a library or
        on a path the core cannot drive (python-can's own ``send``/``recv``)."""
        if lib is None or not io.core_mode:
            return None
        cfg = cycler.cfg
        core = native.Core(
            lib, io.core_mode, io.core_fd, len(cycler.axes), cycler.cycle_ns, monitor.hb_limit_ns,
            hb_period_ns, max(1, round(HANDBACK_S / cfg.cycle_s)),
            bytes(tx.sync), bytes(tx.heartbeat),
            (io.wire.tx, io.wire.rx) if io.wire is not None else None,
            io.wire.doorbell if io.wire is not None else -1)
        return cls(cycler, core, monitor.fe_windows)

    def step(self, next_ns: int) -> tuple[int, int | None]:
        """From the deadline ``next_ns``: cycles in the core, and the finish of a cycle it
        handed back after its frames went out. Returns (the next deadline, None) when the
        cycles are done, or (that cycle's deadline, its wake-up time [ns]) when the cycle must
        run in Python from the start (a late wake-up, a SYNC not sent, a kick while it slept)."""
        cy = self.cy
        reason, next_ns = self.run(next_ns)
        st = self.core.st
        if reason in native.HANDED_OVER:  # its frames are out: Python finishes it
            t0 = int(st[_C.S_T0])
            self.finish(reason)
            if cy.measure_work:
                cy.work_ns_total += time.thread_time_ns() - t0
                cy.work_cycles += 1
            cy.cycles += 1
            next_ns += cy.cycle_ns
        if reason not in (_C.R_MISS, _C.R_REDO, _C.R_WOKE_KICKED):
            return next_ns, None
        if reason == _C.R_WOKE_KICKED:  # its SYNC goes out now, not at the core's wake-up
            return next_ns, time.monotonic_ns()
        return next_ns, int(st[_C.S_NOW])

    def ready(self) -> bool:
        """May the next cycles run in the core? (checked before every call)"""
        cy = self.cy
        self.core.arm()  # a kick from here on hands back
        run = cy.stream
        if run is None or run.result is not None or run.stop_kind is not None \
                or run.state != "running" or run.requests or run.sync0 is None \
                or run.final_sync is not None or run.lease_until is not None:
            return False
        sc = run.scaler
        u = sc.u
        if sc.r != 1.0 or sc.goal != 1.0 or u != int(u) or u >= sc.n - 1:
            return False
        if not cy.monitoring or cy.tx_queue or cy.consecutive_misses or cy.sync_fail_streak:
            return False
        diag = cy.diagnosis
        if diag is not None and diag.results:
            return False
        for ax in cy.axes:
            sw = ax.statusword
            if ax.alarm or ax.homing or sw is None or ax.actual is None \
                    or state_of(sw) is not _OP_ENABLED:
                return False
        if run.on_request is None:
            run.on_request = cy.kick
        return True

    def run(self, next_ns: int) -> tuple[int, int]:
        """Run the core from deadline ``next_ns``; put its state back. Returns (reason, the
        deadline of the cycle it stopped at). Only after :meth:`ready` said yes."""
        cy = self.cy
        core = self.core
        run = cy.stream
        assert run is not None  # ready() checked it
        sc = run.scaler
        st = core.st
        measure = cy.measure_work
        cpu = time.thread_time_ns
        t_in = cpu() if measure else 0
        # --- in
        core.set_targets(sc.targets)
        st[_C.S_NEXT_NS] = next_ns
        st[_C.S_SYNC] = cy.sync_index
        st[_C.S_U] = int(sc.u)
        sync0 = run.sync0
        assert sync0 is not None  # ready() checked it
        st[_C.S_SYNC0] = sync0
        st[_C.S_NEXT_HB] = cy.next_hb
        st[_C.S_ACKED] = run.acked
        st[_C.S_SENT] = run.sent
        st[_C.S_TPDO_TIMEOUT] = cy.tpdo_timeout_cycles
        st[_C.S_MEASURE] = 1 if measure else 0
        st[_C.S_WORK_NS] = st[_C.S_WORK_CYCLES] = st[_C.S_ENOBUFS] = st[_C.S_FAILURES] = 0
        core.wall[:] = cy.sync_wall
        rows: list[list[int]] = []
        for ax, window in zip(cy.axes, self.fe_windows):
            cw = ax.controlword
            if ax.ip_mode and cw & 0x0F == 0x0F:
                cw |= CW_OMS4
            sw, actual = ax.statusword, ax.actual
            assert sw is not None and actual is not None  # ready() checked them
            rows.append([ax.node_id, cw, sw, actual, ax.tpdo_sync, ax.fe, window,
                         ax.hb_ns, ax.tpdo_rx, 1 if ax.hb_state is _NMT_OP else 0, *ax.ring])
        core.ax[:] = rows
        t_out_in = cpu() - t_in if measure else 0
        if measure:
            cy.work_ns_total += t_out_in
        # --- the cycles (GIL released)
        reason = core.run()
        cy.native_reasons[reason] = cy.native_reasons.get(reason, 0) + 1
        t_out = cpu() if measure else 0
        # --- out
        s = st.tolist()
        nlat = s[_C.S_NLAT]
        if nlat:
            hist_add, run_add = cy.hist.add, run.hist.add
            for late_us in core.lat[:nlat].tolist():
                hist_add(late_us)
                run_add(late_us)
            cy.consecutive_misses = 0
            cy.sync_fail_streak = 0
            cy.sync_index = s[_C.S_SYNC]
            cy.sync_wall = core.wall.tolist()
            for ax, row in zip(cy.axes, core.ax.tolist()):
                ax.statusword = row[_C.A_SW]
                ax.actual = row[_C.A_ACTUAL]
                ax.tpdo_sync = row[_C.A_TPDO_SYNC]
                ax.fe = row[_C.A_FE]
                ax.tpdo_rx = row[_C.A_TPDO_RX]
                ax.hb_ns = row[_C.A_HB_NS]
                ax.ring = row[_C.A_RING:_C.A_RING + RING]
            u = s[_C.S_U]
            sc.u = float(u)
            run.sent = s[_C.S_SENT]
            run.acked = s[_C.S_ACKED]
            run.sync_index = cy.sync_index
            run.last_row = sc.targets[u - 1].tolist()
            cy.next_hb = s[_C.S_NEXT_HB]
        cy.enobufs_retries += s[_C.S_ENOBUFS]
        done = nlat - (1 if reason in native.HANDED_OVER else 0)
        cy.cycles += done
        cy.native_cycles += done
        if measure:
            cy.work_ns_total += s[_C.S_WORK_NS]
            cy.work_cycles += s[_C.S_WORK_CYCLES]
            cy.native_work_ns += s[_C.S_WORK_NS]
            cy.native_work_cycles += s[_C.S_WORK_CYCLES]
            cy.native_calls += 1
        if reason not in native.HANDED_OVER and nlat:
            cy.publish()
        if reason == _C.R_BADARG:  # never expected: say so once, and stop using the core
            cy.drop_core()
            cy.events.put(StreamEvent("bus", time.monotonic(), cy.sync_index,
                                        "native cycle core refused its arguments; every cycle "
                                        "runs in Python from now on"))
        if measure and reason not in native.HANDED_OVER:  # the hand-back is this thread's
            cy.work_ns_total += cpu() - t_out  # work too (a handed-over cycle counts it itself)
        if measure:
            cy.handback_ns += cpu() - t_out + t_out_in
        return reason, s[_C.S_NEXT_NS]

    def finish(self, reason: int) -> None:
        """Finish the cycle the core handed back after its frames went out."""
        cy = self.cy
        core = self.core
        now = int(core.st[_C.S_NOW])
        failures_before = cy.send_failures
        cy.send_failures += int(core.st[_C.S_FAILURES])
        received: tuple[can.Message, ...] = ()
        if reason == _C.R_RX:
            received = tuple(parse_record(r) for r in core.rx_records())
        cy.cycle_rest(cy.stream, failures_before, now + cy.half_cycle_ns, received)
