"""DriveProcess: the drive layer in its own *motion process*.

The cycle thread must not share a GIL with a web server: with 50 HTTP clients in the same
process its p99 lateness rose 77 %. ``DriveProcess(config, simulated=..., sim_options=...)``
spawns (multiprocessing "spawn") a child that owns the bus, a :class:`~drivers.system.DriveSystem`
and — simulated — the :class:`~drivers.sim.SimulatedDrives` on the same channel
(:mod:`drivers.motion_process.server`). This object mirrors the DriveSystem API:

=======================  ============================================================
``commission/enable/``   command pipe, one request at a time; the child's own timeouts
``disable/reset_faults/``  apply, the pipe waits ``3 × timeout + 10 s`` at most
``home/start_stream``
``snapshot()``,          query pipe (never behind a homing); ``snapshot()`` of a dead
``actual_positions()``   child reports every axis faulted with the reason
``start_stream`` →       :class:`~drivers.motion_process.remote.RemoteStream`: a
                         :class:`~drivers.control.StreamControl` like the in-process
                         :class:`~drivers.cycle.stream.StreamHandle`
``events``               system :class:`~drivers.cycle.stream.EventQueue`, fed from the event pipe
``sim``                  :class:`~drivers.motion_process.remote.SimProxy`: the simulator's
                         methods by name (copies back)
``commissioned``         as of the last answer; False once the child is gone
=======================  ============================================================

Errors raised in the child come back as the same ``drivers.errors`` types with the same fields
(``DriveFault.fault``, ``DriveTimeout.node_id/observed``, ``StreamRefused.axis/index``,
``ConfigError.key``) and the child's traceback as ``__cause__``. A target array (up to
~300 000 × 4 int64, ≈ 10 MB) crosses once per stream.

Child gone (killed, crashed): every stream ends ``faulted`` with a ``FaultInfo`` of source
``"motion-process"``, every axis shows ``fault`` with the reason, calls raise
:class:`MotionProcessDied`; on a real bus the drives' heartbeat consumers (0x1016, 0x6007)
quick-stop them. Parent gone: the child aborts along the path and closes (see the child module).
No process exists before :meth:`open`.
"""
from __future__ import annotations

import atexit
import itertools
import logging
import multiprocessing
import os
import signal
import threading
import time
from collections.abc import Iterable
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import TYPE_CHECKING, Any

import numpy as np

from ..config import BusConfig
from ..control import DriveControl, DriveSnapshot, LatenessHistogram, SystemSnapshot
from ..cycle.rt import CycleTiming
from ..cycle.stream import EventQueue, StreamEvent, StreamResult
from ..errors import DriveError, DriveTimeout, FaultInfo, MotionProcessDied
from .pipes import Pipe, rpc_timeout
from .remote import RemoteStream, SimProxy
from .server import child_main, unpack_error

log = logging.getLogger("drivers.process")
START_TIMEOUT_S = 30.0
STREAM_START_TIMEOUT_S = 30.0
JOIN_TIMEOUT_S = 15.0
#: SDO transfers one drive's commissioning makes at most (writes with read-back, checks)
SDO_PER_DRIVE = 64
SOURCE = "motion-process"


class DriveProcess:
    """The drives on one bus, driven from a spawned motion process. Context manager;
    ``close()`` stops any stream along the path, disables the drives, NMT PRE-OPERATIONAL,
    joins the child (kills it as a last resort)."""

    def __init__(self, config: BusConfig, *, simulated: bool = False,
                 sim_options: dict | None = None, exit_report: str | None = None):
        self.config = config.validate()
        self.simulated = bool(simulated)
        self.sim_options = dict(sim_options or {})
        self.exit_report = exit_report  # the child writes a JSON report there when it ends
        self.events = EventQueue(config.events_maxsize)
        self.sim = SimProxy(self) if self.simulated else None
        self._proc: BaseProcess | None = None
        self._cmd: Pipe | None = None
        self._query: Pipe | None = None
        self._ev_conn: Connection | None = None
        self._reader: threading.Thread | None = None
        self._streams: dict[int, RemoteStream] = {}
        self._sids = itertools.count(1)
        self._commissioned = False
        self._failure: str | None = None
        self._closing = False
        self._bye: str | None = None
        self._last: SystemSnapshot | None = None
        self._lock = threading.Lock()

    # --- life cycle -----------------------------------------------------------------------
    def open(self) -> DriveProcess:
        if self._proc is not None:
            return self
        ctx = multiprocessing.get_context("spawn")
        cmd_p, cmd_c = ctx.Pipe()
        q_p, q_c = ctx.Pipe()
        ev_r, ev_w = ctx.Pipe(duplex=False)
        proc = ctx.Process(target=child_main, name=f"motion-{self.config.channel}", daemon=True,
                           args=(self.config, self.simulated, self.sim_options, cmd_c, q_c, ev_w,
                                 os.getpid(), self.exit_report))
        proc.start()
        for c in (cmd_c, q_c, ev_w):  # the child holds these now: its death gives EOF here
            c.close()
        self._proc, self._ev_conn = proc, ev_r
        self._cmd, self._query = (Pipe(name, conn, lambda: self._failure, self._died, self._answered)
                                  for name, conn in (("command", cmd_p), ("query", q_p)))
        try:
            if not cmd_p.poll(START_TIMEOUT_S):
                raise DriveTimeout(f"motion process did not start within {START_TIMEOUT_S} s",
                                   observed="no answer")
            _, ok, payload, _ = cmd_p.recv()
            if not ok:
                raise unpack_error(*payload)
        except (EOFError, OSError):
            self._terminate()
            raise MotionProcessDied(f"motion process exited while starting "
                                    f"({_exit_text(proc.exitcode)})") from None
        except BaseException:
            self._terminate()
            raise
        self._reader = threading.Thread(target=self._read_events, name="drivers-process-events",
                                        daemon=True)
        self._reader.start()
        atexit.register(self.close)
        return self

    def __enter__(self) -> DriveProcess:
        return self.open()

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self, timeout_s: float = 2.0) -> None:
        """Controlled abort, Shutdown, NMT pre-operational in the child, then join it."""
        if self._closing:
            return
        self._closing = True
        atexit.unregister(self.close)
        proc = self._proc
        if proc is None:
            return
        if self._failure is None and proc.is_alive():
            try:
                self._pipe(self._cmd).call("close", (timeout_s,), timeout=rpc_timeout(timeout_s, 2.0) + 10)
            except DriveError as exc:
                log.warning("motion process close: %s", exc)
        self._terminate()
        for s in list(self._streams.values()):
            s.finish(StreamResult("stopped", -1, None, "motion process closed"), None)
        self._commissioned = False

    def _terminate(self) -> None:
        proc = self._proc
        assert proc is not None  # only once started
        proc.join(JOIN_TIMEOUT_S if self._failure is None else 1.0)
        if proc.is_alive():
            log.error("motion process %s did not exit: killing it", proc.pid)
            proc.kill()
            proc.join(5.0)
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(5.0)
        for ch in (self._cmd, self._query):
            if ch is not None:
                ch.conn.close()
        if self._ev_conn is not None and (self._reader is None or not self._reader.is_alive()):
            self._ev_conn.close()

    # --- state ------------------------------------------------------------------------------
    @property
    def pid(self) -> int | None:
        return None if self._proc is None else self._proc.pid

    @property
    def alive(self) -> bool:
        return self._proc is not None and self._failure is None and self._proc.is_alive()

    @property
    def failure(self) -> str | None:
        """Why the motion process is gone (None while it runs or after a normal close)."""
        return self._failure

    def query(self, name: str, args: tuple[Any, ...] = ()) -> Any:
        """Ask the motion process ``name(*args)`` on the query pipe (never queued behind a
        command such as homing); :class:`MotionProcessDied` once it is gone."""
        return self._pipe(self._query).call(name, args)

    def _pipe(self, channel: Pipe | None) -> Pipe:
        if channel is None:
            raise DriveError("the motion process is not open (use it as a context manager)")
        return channel

    @property
    def commissioned(self) -> bool:
        return self._failure is None and not self._closing and self._commissioned

    def _answered(self, commissioned: bool) -> None:
        """Every answer says whether the drives are commissioned."""
        self._commissioned = commissioned

    def _died(self, why: str = "") -> MotionProcessDied:
        self._mark_dead(why or "no answer")
        return MotionProcessDied(self._failure or "motion process closed")

    def _mark_dead(self, why: str) -> None:
        with self._lock:
            if self._failure is not None or self._closing:
                return
            proc = self._proc
            assert proc is not None  # only the event reader, started with it, gets here
            proc.join(0.5)
            self._failure = (f"motion process (pid {proc.pid}) died ({_exit_text(proc.exitcode)},"
                             f" {why}); a real bus quick-stops the drives on the lost host "
                             "heartbeat")
            self._commissioned = False
        log.error("%s", self._failure)
        fault = FaultInfo(self.config.host_node_id, SOURCE, text=self._failure)
        self.events.put(StreamEvent("fault", time.monotonic(), -1, self._failure, fault=fault))
        for s in list(self._streams.values()):
            last = s.last_acked
            s.on_events([StreamEvent("state", time.monotonic(), -1, self._failure,
                                      state="faulted", fault=fault)])
            s.finish(StreamResult("faulted", last, fault, self._failure), None)

    def _read_events(self) -> None:
        conn = self._ev_conn
        assert conn is not None  # started by open()
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            kind = msg[0]
            if kind == "sys":
                for ev in msg[1]:
                    self.events.put(ev)
            elif kind == "stream":
                s = self._streams.get(msg[1])
                if s is not None:
                    s.on_events(msg[2])
            elif kind == "sync0":
                s = self._streams.get(msg[1])
                if s is not None:
                    s.started(msg[2])
            elif kind == "done":
                s = self._streams.get(msg[1])
                if s is not None:
                    s.finish(msg[2], msg[3])
            elif kind == "bye":
                self._bye = msg[1]
        if self._bye is None and not self._closing:
            self._mark_dead("event pipe closed")

    # --- commands -----------------------------------------------------------------------------
    def commission(self, timeout_s: float | None = None) -> None:
        cfg = self.config
        # the child's waits: three boot waits, then per drive its SDO writes and reads and the
        # mode check; the pipe must not give up before the child reports which one failed
        own = 3 * (cfg.boot_timeout_s if timeout_s is None else timeout_s) \
            + len(cfg.axes) * (SDO_PER_DRIVE * cfg.sdo_timeout_s + cfg.step_timeout_s)
        self._pipe(self._cmd).call("commission", (timeout_s,), timeout=own + 10.0)

    def enable(self, timeout_s: float | None = None, axes: Iterable[str] | None = None) -> None:
        axes = None if axes is None else list(axes)
        step = self.config.step_timeout_s
        self._pipe(self._cmd).call("enable", (timeout_s, axes),
                       timeout=rpc_timeout(timeout_s, 8 * step) + step)

    def disable(self, timeout_s: float | None = None) -> None:
        self._pipe(self._cmd).call("disable", (timeout_s,),
                       timeout=rpc_timeout(timeout_s, 2 * self.config.step_timeout_s))

    def reset_faults(self, timeout_s: float | None = None) -> None:
        default = 4 * self.config.step_timeout_s
        self._pipe(self._cmd).call("reset_faults", (timeout_s,),
                       timeout=rpc_timeout(5 * (default if timeout_s is None else timeout_s),
                                            default))

    def home(self, axes: Iterable[str] | None = None, timeout_s: float = 30.0) -> None:
        names = None if axes is None else list(axes)
        self._pipe(self._cmd).call("home", (names, timeout_s),
                                   timeout=rpc_timeout(len(names or self.config.axes) * timeout_s, 30.0))

    def start_stream(self, targets: np.ndarray, *, first_cycle: int = 0,
                     lease_cycles: int | None = None, from_outside: bool = False) -> RemoteStream:
        """Like ``DriveSystem.start_stream`` (validated in the child: ``StreamRefused`` with
        ``axis``/``index`` before any frame); the array crosses the pipe once."""
        sid = next(self._sids)
        stream = RemoteStream(self, sid)
        self._streams[sid] = stream
        for old in sorted(self._streams)[:-8]:
            if self._streams[old].done:
                del self._streams[old]
        try:
            stream.started(self._pipe(self._cmd).call("start_stream", (sid, np.asarray(targets)),
                                          {"first_cycle": first_cycle,
                                           "lease_cycles": lease_cycles,
                                           "from_outside": from_outside},
                                          timeout=STREAM_START_TIMEOUT_S))
        except BaseException:
            self._streams.pop(sid, None)
            raise
        return stream

    # --- observation ----------------------------------------------------------------------
    def actual_positions(self) -> np.ndarray:
        """Position actual of every axis, shape (n_axes,), int64 counts (latest TPDO1)."""
        return self.query("actual_positions")

    def lateness_histogram(self) -> LatenessHistogram:
        """The child cycle thread's ``LatenessHistogram`` (see DriveSystem); empty when gone."""
        if self._proc is None or self._failure is not None:
            return LatenessHistogram.empty()
        return self.query("lateness_histogram")

    def cycle_timing(self, measure_work: bool | None = None) -> CycleTiming:
        """The child cycle thread's ``drivers.cycle.rt.CycleTiming`` (see
        DriveSystem.cycle_timing)."""
        return self.query("cycle_timing", (measure_work,))

    def snapshot(self) -> SystemSnapshot:
        """``SystemSnapshot`` from the child; once the child is gone: every axis ``fault``
        with ``last_fault.source == "motion-process"`` and the reason."""
        if self._proc is None or (self._closing and self._failure is None):
            return SystemSnapshot.closed()
        if self._failure is None:
            try:
                self._last = self.query("snapshot")
                return self._last
            except MotionProcessDied:
                pass
        return self._dead_snapshot()

    def _dead_snapshot(self) -> SystemSnapshot:
        last = self._last
        prev = {d.node_id: d for d in last.drives} if last is not None else {}
        drives = []
        for a in self.config.axes:
            d = prev.get(a.node_id)
            drives.append(DriveSnapshot(
                name=a.name, node_id=a.node_id, state="fault", statusword=None,
                actual=None if d is None else d.actual, following_error=0,
                last_fault=FaultInfo(a.node_id, SOURCE, text=self._failure or ""), alarm=True,
                referenced=False, tpdo_age_cycles=None, heartbeat_state=None,
                heartbeat_age_ms=None))
        return SystemSnapshot(False, -1 if last is None else last.sync_index,
                              0 if last is None else last.deadline_misses,
                              0 if last is None else last.enobufs_retries, False, tuple(drives))


def _exit_text(code: int | None) -> str:
    if code is None:
        return "still running"
    if code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


if TYPE_CHECKING:  # mypy checks that the process answers every call of the Protocol
    _answers: type[DriveControl] = DriveProcess
