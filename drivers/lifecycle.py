"""The lifecycle of the drives on one bus: open (bus, cycle thread, SDO client, fault
diagnosis), close (stop a stream along the path, disable, NMT pre-operational, stop the thread)
and the helpers every layer above uses. The bottom layer of :class:`drivers.system.DriveSystem`;
the step sequences (:mod:`drivers.sequences`) sit on it, observation and streaming on those.
"""
from __future__ import annotations

from collections.abc import Iterable
from typing import Self

import can

from .config import BusConfig
from .cycle.cycler import Cycler
from .cycle.diagnosis import FaultDiagnosis, diagnosis_timeout_s
from .cycle.live import AxisLive
from .cycle.stream import EventQueue
from .errors import DriveError
from .protocol import codec
from .protocol.cia402 import Controlword
from .protocol.sdo import SdoClient
from .transport.virtual_io import open_can

CAN_FILTERS = [{"can_id": base, "can_mask": 0x780, "extended": False}
               for base in (0x080, 0x180, 0x280, 0x580, 0x700)]


def open_bus(interface: str, channel: str, bitrate: int | None = None) -> can.BusABC:
    """The bus for ``interface``/``channel``, always explicit (no python-can config files/env):
    ``virtual`` is the in-process bus (:mod:`drivers.transport.virtual_io`), others python-can's."""
    kwargs: dict = {}
    if interface == "socketcan":
        kwargs["can_filters"] = CAN_FILTERS
    elif interface != "virtual" and bitrate:
        kwargs["bitrate"] = bitrate
    return open_can(interface, channel, **kwargs)



class DriveLifecycle:
    """The drives on one bus, opened and closed: the bus (owned or borrowed), the cycle thread,
    the SDO client and the fault diagnosis. Use the system as a context manager; ``close()``
    leaves the drives disabled."""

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
    def open(self) -> Self:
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

    def __enter__(self) -> Self:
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
                    cy.wait_for(lambda: not cy.tx_queue, timeout_s)
        finally:
            self._stop_threads("system closed")
            if self._owns_bus and self._bus is not None:
                self._bus.shutdown()

    def _stop_threads(self, why: str) -> None:
        """Stop the diagnosis and the cycle thread; a stream still open ends ``stopped`` with
        ``why``."""
        cy = self._cycler
        if self._diagnosis is not None:
            self._diagnosis.close()
        if cy is not None:
            cy.close()
            run = cy.stream
            if run is not None and not run.done.is_set():
                run.finish("stopped", why)

    def _crash_for_test(self) -> None:
        """Test hook: stop the cycle thread *without* any shutdown frames (like ``kill -9``)."""
        self._stop_threads("host stopped without shutdown (test crash)")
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
