"""How a stream ends on the cycle thread: its acknowledged progress after each cycle,
completion once every row is acknowledged, the standstill wait after a stop and the disable that
follows, the release of the axes to a held target, and the abandon when no SYNC can be sent.

One :class:`StreamEnding` belongs to each :class:`drivers.cycle.cycler.Cycler` (its
:attr:`~drivers.cycle.cycler.Cycler.ending`) and sees it through
:class:`~drivers.cycle.cycle_state.CycleState`.
"""
from __future__ import annotations

from ..protocol.cia402 import State, decode_statusword
from .cycle_state import CycleState
from .stream import StreamRun


class StreamEnding:
    """The end of the cycler's streams (cycle thread only)."""

    def __init__(self, cycler: CycleState) -> None:
        self.cy = cycler

    def after_cycle(self, run: StreamRun) -> None:
        """After each cycle of a running stream: its acknowledged progress, and its end once
        every row is acknowledged or, after a stop, the axes stand still."""
        cy = self.cy
        s = cy.sync_index
        acked_sync = min([a.tpdo_sync for a in cy.axes])
        if run.sync0 is not None:
            # never past the stream's last cycle: the rows sent after it (while the final ack is
            # awaited) repeat the end, and two TPDOs drained in one cycle may ack one of them
            last = run.sent - 1 if run.final_sync is None else run.final_sync - run.sync0
            run.acked = max(run.acked, min(acked_sync - run.sync0, last))
        if run.stop_kind is None:
            if run.final_sync is not None and acked_sync >= run.final_sync:
                self.release(run, keep_enabled=True)
                run.finish("completed", "all targets sent and acknowledged")
            return
        if not run.standstill():
            return
        if run.stop_kind == "halted":  # at rest on the path, the drives kept enabled
            self.release(run, keep_enabled=True)
            run.finish("halted", run.message)
            return
        if run.disable_sync is None:
            run.disable_sync = s
            for ax in cy.axes:
                ax.controlword = 0x0006  # shutdown -> Ready to Switch On (known state)
            self.release(run, keep_enabled=False)
            return
        healthy_left = all(a.statusword is None or decode_statusword(a.statusword) != State.OPERATION_ENABLED
                           for a in cy.axes if not a.alarm)
        diag = cy.diagnosis  # the result waits (bounded) for a 0x603F read still under way
        if healthy_left and diag is not None and s - run.disable_sync <= diag.wait_cycles \
                and diag.pending():
            return
        if healthy_left or s - run.disable_sync > max(10, round(cy.cfg.step_timeout_s / cy.cfg.cycle_s)):
            cy.stream = None  # first: a thread woken by finish() finds no stream running
            run.finish(run.stop_kind, run.message)

    def abandon(self, run: StreamRun) -> None:
        """No SYNC gets out (persistent ENOBUFS, bus-off): no set-point can reach the drives, so
        a stop along the path is impossible. End the stream now; the drives' own SYNC-loss /
        heartbeat monitoring (0x6007) stops them, and Shutdown is sent once frames flow again."""
        cy = self.cy
        run.stop("stopped", f"no SYNC could be sent for {cy.sync_fail_streak} cycles")
        for ax in cy.axes:
            ax.controlword = 0x0006
        self.release(run, keep_enabled=False)
        cy.stream = None
        run.finish(run.stop_kind or "stopped",
                   f"{run.message}; abandoned: no SYNC sent for {cy.sync_fail_streak} cycles")

    def release(self, run: StreamRun, keep_enabled: bool) -> None:
        """The axes keep the stream's last row as their target; enabled (completed or held)
        or following their actual position (stopped, disabled)."""
        cy = self.cy
        row = run.last_row
        for ax in cy.axes:
            if row is not None:
                ax.hold_target = row[ax.index]
            ax.track_actual = not keep_enabled
        if keep_enabled:
            cy.stream = None
