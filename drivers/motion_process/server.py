"""The motion process itself: what runs in the child that
:class:`drivers.motion_process.client.DriveProcess` spawns. It owns the bus, the
:class:`~drivers.system.DriveSystem` (and its cycle thread) and, when simulated, the
:class:`~drivers.sim.SimulatedDrives` on the same channel (the in-process ``virtual`` bus only
connects buses of one process).

Threads in the child (the cycle thread aside):

* main — serves the *command* pipe (commission, enable, disable, reset_faults, home,
  start_stream, close), one request at a time; these wait on cycles for up to seconds;
* query — serves the *query* pipe (snapshots, stream hold/resume/abort, simulator calls) so an
  observation never waits behind a 60 s homing;
* forwarder — every ``FORWARD_PERIOD_S`` pushes the system events, the per-stream events and the
  end of every stream to the parent over the one-way event pipe, and polls for the parent's
  death (``os.getppid()`` changes, or the pipe breaks).

Parent gone (kill -9, crash, a closed connection): every running stream is aborted along the
path, the system closed as ``DriveSystem.close`` does (Shutdown at standstill, NMT
PRE-OPERATIONAL), then the process exits. SIGINT and SIGTERM are ignored: a Ctrl-C or a
control-group SIGTERM reaches the parent too, whose own shutdown decides what the motion does
(a job stopped by the service is ``interrupted``, not ``aborted``); the child follows the parent,
or stops on its own when the parent is gone.
"""
from __future__ import annotations

import builtins
import gc
import json
import os
import signal
import sys
import threading
import time
import traceback
from typing import Any

FORWARD_PERIOD_S = 0.01   # events / stream ends / parent-death poll (2.5 cycles at 4 ms)
STOP_TIMEOUT_S = 10.0     # controlled stop of a stream before the system is closed anyway
KEEP_STREAMS = 8          # finished stream handles kept for late snapshots
EXIT_GRACE_S = 5.0        # after a parent-gone stop, the process exits even if a thread hangs
COMMANDS = ("commission", "enable", "disable", "reset_faults", "home")


# --- exceptions across the pipe ------------------------------------------------------------
class RemoteTraceback(Exception):
    """The ``__cause__`` of an error re-raised in the parent: the child's formatted traceback."""

    def __init__(self, text: str):
        super().__init__(text)
        self.text = text

    def __str__(self) -> str:
        return "\n" + self.text


def pack_error(exc: BaseException) -> tuple:
    """(module, qualname, args, attributes, traceback text) — rebuilt by :func:`unpack_error`."""
    cls = type(exc)
    try:
        state = dict(vars(exc))
    except TypeError:
        state = {}
    tb = "".join(traceback.format_exception(cls, exc, exc.__traceback__))
    return cls.__module__, cls.__qualname__, tuple(exc.args), state, tb


def unpack_error(module: str, qualname: str, args: tuple, state: dict, tb: str) -> BaseException:
    """The same exception type with the same ``args`` and attributes (``DriveFault.fault``,
    ``DriveTimeout.node_id/observed``, ``StreamRefused.axis/index``, ``ConfigError.key``, …).

    Built without calling ``__init__`` (the drivers' errors take keyword-only fields, so the
    default ``cls(*args)`` of pickle would lose or refuse them). Builtins are rebuilt from their
    args; anything else becomes a ``DriveError`` naming the remote type."""
    from ..errors import DriveError

    exc: BaseException | None = None
    if module.startswith("drivers.") or module == "drivers":
        cls = getattr(sys.modules.get(module), qualname, None)
        if isinstance(cls, type) and issubclass(cls, BaseException):
            exc = cls.__new__(cls)
            exc.args = tuple(args)
            exc.__dict__.update(state)
    elif module == "builtins":
        cls = getattr(builtins, qualname, None)
        if isinstance(cls, type) and issubclass(cls, Exception):
            try:
                exc = cls(*args)
            except Exception:  # fall back to the wrapper below
                exc = None
    if exc is None:
        exc = DriveError(f"{qualname} in the motion process: {args[0] if args else ''}")
    exc.__cause__ = RemoteTraceback(tb)
    return exc


# --- the child ------------------------------------------------------------------------------
def child_main(config, simulated: bool, sim_options: dict, cmd_conn, query_conn, event_conn,
               parent_pid: int, exit_report: str | None) -> None:
    """Entry point of the spawned motion process."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    _Server(config, simulated, sim_options, cmd_conn, query_conn, event_conn, parent_pid,
            exit_report).run()


class _Server:
    def __init__(self, config, simulated, sim_options, cmd_conn, query_conn, event_conn,
                 parent_pid, exit_report):
        self.config, self.simulated, self.sim_options = config, simulated, dict(sim_options)
        self.cmd, self.query, self.event_conn = cmd_conn, query_conn, event_conn
        self.parent_pid, self.exit_report = parent_pid, exit_report
        self.system: Any = None
        self.sim: Any = None
        self.streams: dict[int, Any] = {}   # sid -> StreamHandle (recent ones)
        self.active: dict[int, Any] = {}    # sid -> StreamHandle not yet reported done
        self.lock = threading.Lock()
        self.claim = threading.Lock()
        self.stopping = threading.Event()   # shutdown claimed: serve loops end
        self.closed = threading.Event()     # system closed: forwarder flushes and ends
        self.finished = threading.Event()   # shutdown complete
        self.reason = ""
        self.forwarder: threading.Thread | None = None
        self.sim_sched = "other"

    def run(self) -> None:
        try:
            self._open()
        except BaseException as exc:  # reported to the parent, then exit
            self._reply(self.cmd, 0, False, pack_error(exc))
            self._close_sim()
            return
        # Everything that exists now (modules, the system, the simulator) lives as long as the
        # process: out of the collector's reach, a collection between streams (when GcGuard has
        # re-enabled it) only scans what was allocated since (5 ms → µs for ~30 k objects).
        # Run before the drives cycle with deadlines (pre-operational, no SYNC yet).
        gc.collect()
        gc.freeze()
        self._reply(self.cmd, 0, True, os.getpid())
        self.forwarder = threading.Thread(target=self._forward, name="motion-forwarder",
                                          daemon=True)
        self.forwarder.start()
        threading.Thread(target=self._serve, args=(self.query, self._on_query),
                         name="motion-query", daemon=True).start()
        self._serve(self.cmd, self._on_command)
        self.shutdown("parent connection closed")  # no-op after a close command

    def _open(self) -> None:
        from ..cycle.rt import thread_fifo
        from ..system import DriveSystem

        if self.simulated:
            from ..sim import SimulatedDrives
            from ..sim.drives import SIM_THREAD

            cfg = self.config
            self.sim = SimulatedDrives((cfg.interface, cfg.channel), cfg.node_ids,
                                       **self.sim_options).start()
            if cfg.sched_fifo:  # real drives have their own CPUs; the simulated ones need one too
                self.sim_sched = thread_fifo(SIM_THREAD, cfg.sched_priority - 1)
        self.system = DriveSystem(self.config).open()

    # --- request/response -------------------------------------------------------------------
    def _serve(self, conn, handler) -> None:
        while not self.stopping.is_set():
            try:
                if not conn.poll(0.2):
                    continue
                rid, name, args, kwargs = conn.recv()
            except (EOFError, OSError):
                self.shutdown("parent connection closed")
                return
            try:
                ok, payload = True, handler(name, args, kwargs)
            except BaseException as exc:  # every error goes back to the caller
                ok, payload = False, pack_error(exc)
            if not self._reply(conn, rid, ok, payload):
                self.shutdown("parent connection closed")
                return

    def _reply(self, conn, rid: int, ok: bool, payload) -> bool:
        commissioned = bool(self.system is not None and self.system.commissioned)
        try:
            conn.send((rid, ok, payload, commissioned))
            return True
        except (OSError, EOFError):
            return False
        except Exception as exc:  # an unpicklable result: say so
            try:
                conn.send((rid, False, pack_error(TypeError(f"result not transferable: {exc}")),
                           commissioned))
                return True
            except (OSError, EOFError):
                return False

    def _on_command(self, name: str, args: tuple, kwargs: dict):
        if name in COMMANDS:
            return getattr(self.system, name)(*args, **kwargs)
        if name == "start_stream":
            sid, targets = args
            handle = self.system.start_stream(targets, **kwargs)
            with self.lock:
                self.streams[sid] = self.active[sid] = handle
                for old in sorted(self.streams)[:-KEEP_STREAMS]:
                    if old not in self.active:
                        del self.streams[old]
            return handle.first_sync
        if name == "close":
            self.shutdown("closed by the parent", *args)
            self.stopping.set()
            return self.reason
        raise ValueError(f"unknown command {name!r}")

    def _on_query(self, name: str, args: tuple, kwargs: dict):
        if name == "snapshot":
            return self.system.snapshot()
        if name == "actual_positions":
            return self.system.actual_positions()
        if name == "lateness_histogram":
            return self.system.lateness_histogram()
        if name == "cycle_timing":
            return self.system.cycle_timing(*args, **kwargs)
        if name == "stream":
            sid, what = args
            with self.lock:
                handle = self.streams.get(sid)
            if handle is None:
                from ..errors import DriveError

                raise DriveError(f"stream {sid} is not known to the motion process")
            if what in ("hold", "resume", "abort", "halt"):
                return getattr(handle, what)()
            if what.startswith("rate:"):
                return handle.set_rate(float(what[5:]))
            if what.startswith("lease:"):
                return handle.renew(int(what[6:]))
            if what == "snapshot":
                return handle.snapshot()
            if what == "first_sync":
                return handle.first_sync
            raise ValueError(f"unknown stream request {what!r}")
        if name == "sim":
            what, a, kw = args
            if self.sim is None:
                from ..errors import DriveError

                raise DriveError("this motion process has no simulated drives")
            if what.startswith("_"):
                raise AttributeError(f"SimulatedDrives.{what} is not remote-callable")
            attr = getattr(self.sim, what)
            return attr(*a, **kw) if callable(attr) else attr
        if name == "ping":
            return os.getpid()
        raise ValueError(f"unknown query {name!r}")

    # --- events and the parent's life ---------------------------------------------------
    def _forward(self) -> None:
        events = self.system.events
        sent_sync0: set[int] = set()
        while True:
            final = self.closed.is_set()
            first = None if final else events.get(FORWARD_PERIOD_S)
            batch = ([first] if first is not None else []) + events.drain()
            msgs: list[tuple] = [("sys", batch)] if batch else []
            with self.lock:
                items = list(self.active.items())
            for sid, h in items:
                done = h.done
                evs = h.events().drain()
                if evs:
                    msgs.append(("stream", sid, evs))
                if done:
                    msgs.append(("done", sid, h.wait(0), h.first_sync))
                    with self.lock:
                        self.active.pop(sid, None)
                elif sid not in sent_sync0 and h.first_sync is not None:
                    sent_sync0.add(sid)
                    msgs.append(("sync0", sid, h.first_sync))
            try:
                for m in msgs:
                    self.event_conn.send(m)
                if final:
                    self.event_conn.send(("bye", self.reason))
            except (OSError, EOFError):
                if not final:
                    self._parent_gone("parent gone: event pipe broken")
                return
            if final:
                return
            if os.getppid() != self.parent_pid:
                self._parent_gone(f"parent process {self.parent_pid} died")
                return

    def _parent_gone(self, why: str) -> None:
        """Called from the forwarder: controlled stop, then leave even if the main thread is
        stuck in a command. If another thread already stops, that thread finishes the job."""
        watchdog = threading.Timer(STOP_TIMEOUT_S + EXIT_GRACE_S, os._exit, (3,))
        watchdog.daemon = True
        watchdog.start()
        if self.shutdown(why, wait=False):
            os._exit(0)
        watchdog.cancel()

    def shutdown(self, why: str, timeout_s: float = 2.0, wait: bool = True) -> bool:
        """Abort every stream along the path, close the system (Shutdown, PRE-OPERATIONAL),
        stop the simulator, write the exit report. The first caller does it (True; the first
        reason wins); a later caller waits until it is done (the main thread must not return,
        and end the process, while another thread is still stopping the drives)."""
        if not self.claim.acquire(blocking=False):
            if wait:
                self.finished.wait(STOP_TIMEOUT_S + EXIT_GRACE_S)
            return False
        self.reason = why
        self.stopping.set()
        results = []
        try:
            with self.lock:
                running = [(sid, h) for sid, h in self.streams.items() if not h.done]
            for _, h in running:
                h.abort()
            deadline = time.monotonic() + STOP_TIMEOUT_S
            for _, h in running:
                try:
                    h.wait(max(0.0, deadline - time.monotonic()))
                except Exception:  # DriveSystem.close finishes it below
                    pass
            if self.system is not None:
                self.system.close(timeout_s)
            with self.lock:
                for sid, h in sorted(self.streams.items()):
                    r = h.wait(0) if h.done else None
                    results.append({"stream": sid, "result": None if r is None else r.reason,
                                    "message": None if r is None else r.message,
                                    "last_cycle_acked": None if r is None else r.last_cycle_acked})
        finally:
            self.closed.set()
            f = self.forwarder
            if f is not None and f is not threading.current_thread():
                f.join(2.0)
            try:
                self._write_report(results)
            finally:
                self._close_sim()
                self.finished.set()
        return True

    def _write_report(self, streams: list[dict]) -> None:
        if not self.exit_report:
            return
        report: dict[str, Any] = {"pid": os.getpid(), "reason": self.reason, "streams": streams,
                                  "t_monotonic": time.monotonic()}
        if self.sim is not None:
            report["sim_states"] = {str(n): self.sim.state(n).value for n in self.sim.node_ids}
            report["trace"] = [list(r) for r in self.sim.trace()]
        tmp = f"{self.exit_report}.tmp"
        with open(tmp, "w") as fh:
            json.dump(report, fh)
        os.replace(tmp, self.exit_report)

    def _close_sim(self) -> None:
        if self.sim is not None:
            self.sim.stop()

