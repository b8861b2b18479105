"""The hardware the service owns: one motion process
(:class:`drivers.motion_process.client.DriveProcess`) with the CAN bus and the DriveSystem and, for
the embedded default (``[bus] simulated = true``), four simulated CiA 402 drives on the same bus
inside that process.

The cycle thread runs in that process, so it never shares a GIL with uvicorn, the API threads
or the job thread here. Created and opened only in the lifespan (or by ``moldclean run``),
closed there. Knows counts and drives, not molds. Every call here runs in a worker thread, never
on the event loop. If the motion process dies, every axis reads as faulted with the reason and
``reset()`` starts a new one (re-commissioning the drives).
"""
from __future__ import annotations

import logging
import threading
from typing import TYPE_CHECKING

import numpy as np

from drivers.control import DriveSnapshot, LatenessHistogram, StreamControl
from drivers.errors import DriveError, FaultInfo

from ..reasons import Reason, reason

if TYPE_CHECKING:  # imported when the process starts (see _start_process)
    from drivers.motion_process.client import DriveProcess
    from drivers.motion_process.remote import SimProxy

log = logging.getLogger("moldclean.hardware")
FAULT_STATES = ("fault", "fault_reaction_active")


class Hardware:
    def __init__(self, settings, *, sim_options: dict | None = None) -> None:
        self.settings = settings
        self.config = settings.to_bus_config()
        self.simulated = bool(settings.bus.simulated)
        self.sim_options = dict(sim_options or {})
        self.sim: SimProxy | None = None
        self.system: DriveProcess | None = None
        self._lock = threading.RLock()
        self.last_error: str = ""

    # ---- life cycle ----------------------------------------------------------------------
    def open(self) -> Hardware:
        with self._lock:
            self._start_process()
        self.ensure_commissioned(raise_=False)
        return self

    def _start_process(self) -> None:
        from drivers.motion_process.client import DriveProcess

        cfg = self.config
        opts = None
        if self.simulated:
            opts = {**simulator_options(self.settings, cfg), **self.sim_options}
        self.system = DriveProcess(cfg, simulated=self.simulated, sim_options=opts).open()
        self.sim = self.system.sim  # the simulator's calls, forwarded into the motion process

    def close(self) -> None:
        with self._lock:
            if self.system is not None:
                try:
                    self.system.close()
                except Exception:  # pragma: no cover - best effort on shutdown
                    log.exception("closing the motion process")
                self.system = None
                self.sim = None

    def _running(self) -> DriveProcess:
        """The motion process (between open() and close())."""
        if self.system is None:
            raise DriveError("the motion process is not running (the service is starting or stopping)")
        return self.system

    def ensure_commissioned(self, raise_: bool = True) -> bool:
        with self._lock:
            system = self._running()
            if system.commissioned:
                return True
            try:
                system.commission()  # [bus] boot_timeout_ms, sdo_timeout_ms
                self.last_error = ""
                return True
            except DriveError as exc:
                self.last_error = f"commissioning failed: {exc}"
                log.warning("%s", self.last_error)
                if raise_:
                    raise
                return False

    # ---- state ----------------------------------------------------------------------------
    def bus_load(self) -> float:
        return float(self.config.bus_load())

    def lateness_histogram(self) -> LatenessHistogram | None:
        """drivers' LatenessHistogram of the cycle thread, or None without a drive system."""
        return None if self.system is None else self.system.lateness_histogram()

    def drive_snapshots(self) -> tuple[DriveSnapshot, ...]:
        return () if self.system is None else self.system.snapshot().drives

    def readiness(self, for_motion: bool = False) -> tuple[bool, Reason]:
        """(ready, reason). Not ready: not commissioned, a drive in fault or alarm, and — for
        motion — an axis that is not referenced."""
        if self.system is None:
            return False, reason("drives.not_open")
        if self.system.failure:
            return False, reason("drives.failed", detail=self.system.failure)
        if not self.system.commissioned:
            return False, (reason("drives.commission_failed", detail=self.last_error)
                           if self.last_error else reason("drives.not_commissioned"))
        drives = self.drive_snapshots()
        bad = [d for d in drives if d.state in FAULT_STATES or d.alarm]
        if bad:
            d = bad[0]
            why = d.last_fault.describe() if d.last_fault else d.state
            return False, reason("drives.axis_fault", axis=d.name, node=d.node_id, fault=why)
        if for_motion:
            unref = [d.name for d in drives if not d.referenced]
            if unref:
                return False, reason("drives.unreferenced", axes=", ".join(unref))
        return True, reason("drives.ready")

    def drives(self) -> list[dict]:
        out = []
        for d in self.drive_snapshots():
            out.append({"axis": d.name, "node_id": d.node_id, "state": d.state,
                        "statusword": d.statusword,
                        "statusword_hex": None if d.statusword is None else f"0x{d.statusword:04X}",
                        "position": d.actual, "following_error": d.following_error,
                        "referenced": d.referenced, "alarm": d.alarm,
                        "last_fault": fault_json(d.last_fault),
                        "tpdo_age_cycles": d.tpdo_age_cycles,
                        "heartbeat_state": d.heartbeat_state,
                        "heartbeat_age_ms": None if d.heartbeat_age_ms is None
                        else round(d.heartbeat_age_ms, 1)})
        return out

    def unreferenced(self) -> list[str]:
        return [d.name for d in self.drive_snapshots() if not d.referenced]

    # ---- commands (caller makes sure no stream is active) ------------------------------------
    def prepare_motion(self, auto_home: bool, timeout_s: float | None = None) -> None:
        """Commission if needed, enable (``timeout_s`` for the whole walk, default 8 steps of
        ``[bus] state_step_timeout_ms``), home what is unreferenced when ``auto_home``."""
        with self._lock:
            self.ensure_commissioned()
            system = self._running()
            system.enable(timeout_s)
            if auto_home and self.unreferenced():
                system.home(self.unreferenced(), timeout_s=60.0)

    def home(self, axes: list[str] | None, force: bool = False, timeout_s: float = 60.0) -> None:
        with self._lock:
            self.ensure_commissioned()
            system = self._running()
            system.enable()  # [bus] state_step_timeout_ms a step
            todo = axes if axes is not None else (
                [d.name for d in self.drive_snapshots()] if force else self.unreferenced())
            if not force:
                todo = [a for a in todo if a in self.unreferenced()]
            if todo:
                system.home(todo, timeout_s=timeout_s)

    def reset(self) -> None:
        with self._lock:
            system = self._running()
            if system.failure:  # the motion process died: a new one, drives re-commissioned
                log.warning("restarting the motion process after: %s", system.failure)
                system.close()
                self._start_process()
                system = self._running()
            if not system.commissioned:
                self.ensure_commissioned()
                return
            system.reset_faults()

    def quick_stop(self) -> None:
        with self._lock:
            if self.system is not None and self.system.commissioned:
                self.system.disable()

    def actual_positions(self) -> np.ndarray:
        """Position actual of every axis, shape (n_axes,), int64 counts."""
        return self._running().actual_positions()

    def start_stream(self, targets: np.ndarray, lease_cycles: int | None = None,
                     from_outside: bool = False) -> StreamControl:
        """Stream ``targets`` (shape (n, n_axes), int64 counts, one row per cycle); with
        ``lease_cycles`` it halts unless renewed that often (a jog's deadman); with
        ``from_outside`` an axis outside its soft limits may move back into them."""
        return self._running().start_stream(targets, lease_cycles=lease_cycles,
                                            from_outside=from_outside)


def simulator_options(settings, cfg) -> dict:
    """Keyword options of the embedded simulated drives (``drivers.sim.SimulatedDrives``) for
    ``settings`` and its bus config ``cfg``: at the park position, the configured heartbeat and
    host node."""
    park = np.asarray(settings.machine.park, dtype=float)
    ppu = np.array([settings.axis(a.name).pulses_per_unit for a in cfg.axes])
    return {"positions": {a.node_id: float(np.rint(p * k)) for a, p, k in zip(cfg.axes, park, ppu)},
            "heartbeat_ms": cfg.drive_heartbeat_ms, "host_node_id": cfg.host_node_id,
            # in-process drives stall with the host: they tolerate the SYNC gap the host
            # itself tolerates ([bus] max_consecutive_misses), never less than 3
            "sync_loss_periods": max(3.0, cfg.max_consecutive_misses + 1.0)}


def fault_json(fault: FaultInfo | None) -> dict | None:
    if fault is None:
        return None
    return {"node_id": fault.node_id, "source": fault.source, "emcy_code": fault.emcy_code,
            "emcy_hex": None if fault.emcy_code is None else f"0x{fault.emcy_code:04X}",
            "error_register": fault.error_register, "register_bits": list(fault.register_bits),
            "error_code_603f": fault.error_code_603f, "text": fault.text,
            "description": fault.describe()}
