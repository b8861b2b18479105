"""The cycle thread's side of the native core (:mod:`drivers.native`): when a stream may run
natively, the state going in, the state coming back, and the finish of a handed-back cycle.

Mixed into :class:`drivers.cycle.cycler.Cycler`; runs on the cycle thread only. The core repeats the
Python cycle's steady case, so the rule here is: enter only when the Python cycle would do
nothing but that steady case (a running stream at full rate on integral rows, every drive
Operation Enabled with no alarm, nothing queued, no request, no diagnosis waiting, no miss
streak), and on return put back exactly what the Python cycle would have changed.
"""
from __future__ import annotations

import time

from .. import native
from ..protocol import codec
from ..protocol.cia402 import CW_OMS4, State, state_of
from ..transport.wire import parse_record
from .live import RING
from .stream import StreamEvent

_OP_ENABLED = State.OPERATION_ENABLED
_NMT_OP = codec.NmtState.OPERATIONAL
_C = native


class NativeCycles:
    """Mixin: the native-core glue of :class:`~drivers.cycle.cycler.Cycler`."""

    #: counters for the benches: cycles run in the core; with ``measure_work``, the core's own
    #: CPU, the calls, and the CPU of going in and out of it (Python, per call)
    native_cycles = 0
    native_work_ns = 0
    native_work_cycles = 0
    native_calls = 0
    handback_ns = 0
    native_reasons: dict[int, int]  # R_* -> calls that ended so (set by Cycler.__init__)

    def _native_ready(self, core: native.Core) -> bool:
        """May the next cycles run in the core? (checked before every call)"""
        core.arm()  # a kick from here on hands back
        run = self.stream
        if run is None or run.result is not None or run.stop_kind is not None \
                or run.state != "running" or run.requests or run.sync0 is None \
                or run.final_sync is not None:
            return False
        sc = run.scaler
        u = sc.u
        if sc.r != 1.0 or sc.goal != 1.0 or u != int(u) or u >= sc.n - 1:
            return False
        if not self.monitoring or self._queue or self.consecutive_misses or self.sync_fail_streak:
            return False
        diag = self.diagnosis
        if diag is not None and diag.results:
            return False
        for ax in self.axes:
            sw = ax.statusword
            if ax.alarm or ax.homing or sw is None or ax.actual is None \
                    or state_of(sw) is not _OP_ENABLED:
                return False
        if run.on_request is None:
            run.on_request = self.kick
        return True

    def _native(self, core: native.Core, next_ns: int) -> tuple[int, int]:
        """Run the core from deadline ``next_ns``; put its state back. Returns (reason, the
        deadline of the cycle it stopped at)."""
        run = self.stream
        sc = run.scaler
        st = core.st
        measure = self.measure_work
        cpu = time.thread_time_ns
        t_in = cpu() if measure else 0
        # --- in
        core.set_targets(sc.targets)
        st[_C.S_NEXT_NS] = next_ns
        st[_C.S_SYNC] = self.sync_index
        st[_C.S_U] = int(sc.u)
        st[_C.S_SYNC0] = run.sync0
        st[_C.S_NEXT_HB] = self._next_hb
        st[_C.S_ACKED] = run.acked
        st[_C.S_SENT] = run.sent
        st[_C.S_TPDO_TIMEOUT] = self._tpdo_timeout_cycles
        st[_C.S_MEASURE] = 1 if measure else 0
        st[_C.S_WORK_NS] = st[_C.S_WORK_CYCLES] = st[_C.S_ENOBUFS] = st[_C.S_FAILURES] = 0
        core.wall[:] = self._sync_wall
        rows = []
        for ax, window in zip(self.axes, self._fe_windows):
            cw = ax.controlword
            if ax.ip_mode and cw & 0x0F == 0x0F:
                cw |= CW_OMS4
            rows.append([ax.node_id, cw, ax.statusword, ax.actual, ax.tpdo_sync, ax.fe, window,
                         ax.hb_ns, ax.tpdo_rx, 1 if ax.hb_state is _NMT_OP else 0, *ax.ring])
        core.ax[:] = rows
        t_out_in = cpu() - t_in if measure else 0
        if measure:
            self.work_ns_total += t_out_in
        # --- the cycles (GIL released)
        reason = core.run()
        self.native_reasons[reason] = self.native_reasons.get(reason, 0) + 1
        t_out = cpu() if measure else 0
        # --- out
        s = st.tolist()
        nlat = s[_C.S_NLAT]
        if nlat:
            hist_add, run_add = self.hist.add, run.hist.add
            for late_us in core.lat[:nlat].tolist():
                hist_add(late_us)
                run_add(late_us)
            self.consecutive_misses = 0
            self.sync_fail_streak = 0
            self.sync_index = s[_C.S_SYNC]
            self._sync_wall = core.wall.tolist()
            for ax, row in zip(self.axes, core.ax.tolist()):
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
            run.sync_index = self.sync_index
            run.last_row = sc.targets[u - 1].tolist()
            self._next_hb = s[_C.S_NEXT_HB]
        self.enobufs_retries += s[_C.S_ENOBUFS]
        done = nlat - (1 if reason in native.HANDED_OVER else 0)
        self.cycles += done
        self.native_cycles += done
        if measure:
            self.work_ns_total += s[_C.S_WORK_NS]
            self.work_cycles += s[_C.S_WORK_CYCLES]
            self.native_work_ns += s[_C.S_WORK_NS]
            self.native_work_cycles += s[_C.S_WORK_CYCLES]
            self.native_calls += 1
        if reason not in native.HANDED_OVER and nlat:
            self._publish()
        if reason == native.R_BADARG:  # never expected: say so once, and stop using the core
            self.core = None
            self.events.put(StreamEvent("bus", time.monotonic(), self.sync_index,
                                        "native cycle core refused its arguments; every cycle "
                                        "runs in Python from now on"))
        if measure and reason not in native.HANDED_OVER:  # the hand-back is this thread's
            self.work_ns_total += cpu() - t_out  # work too (a handed-over cycle counts it itself)
        if measure:
            self.handback_ns += cpu() - t_out + t_out_in
        return reason, s[_C.S_NEXT_NS]

    def _finish_native(self, core: native.Core, reason: int) -> None:
        """Finish the cycle the core handed back after its frames went out."""
        now = int(core.st[_C.S_NOW])
        failures_before = self.send_failures
        self.send_failures += int(core.st[_C.S_FAILURES])
        received = ()
        if reason == native.R_RX:
            received = tuple(parse_record(r) for r in core.rx_records())
        self._cycle_rest(self.stream, failures_before, now + self._half_cycle_ns, received)
