"""Helpers of the drive-layer HIL scenarios (tests/hil/test_drives_hil.py).

The simulated drives run as their own process (``moldclean drives-sim ... --control``) on a
vcan interface of the test's own; the host's DriveSystem runs in the test process or, when it
must be stopped or killed, in a snippet process that imports this module.
"""
from __future__ import annotations

import csv
import os
import signal
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np

from drivers.config import AxisDriveConfig, BusConfig

from .guest import HOST_PRIORITY, SIM_PRIORITY, TIMING

CYCLE_S = float(os.environ.get("MOLDCLEAN_HIL_CYCLE_S", TIMING.cycle_s))
# the scenarios whose rule is "3 cycles" (TPDO silence, SYNC loss) and ENOBUFS
STRICT_CYCLE_S = max(CYCLE_S, TIMING.strict_cycle_s)
# The scenarios that are not about a monitor run with tolerant limits (each scenario that is
# about one sets its production value); the waiting time-outs follow the measured stalls.
MAX_MISSES = int(os.environ.get("MOLDCLEAN_HIL_MAX_MISSES", "30"))
HEARTBEAT_TIMEOUT_MS = int(os.environ.get("MOLDCLEAN_HIL_HEARTBEAT_TIMEOUT_MS",
                                          TIMING.heartbeat_timeout_ms))
TPDO_TIMEOUT_CYCLES = int(os.environ.get("MOLDCLEAN_HIL_TPDO_TIMEOUT_CYCLES", "10"))
# a TPDO answered several cycles late is compared with a newer target by the host
FOLLOWING_ERROR_WINDOW = int(os.environ.get("MOLDCLEAN_HIL_FOLLOWING_ERROR_WINDOW", "20000"))
NODES = (1, 2, 3, 4)
START = {1: 1000, 2: -2000, 3: 0, 4: 12345}
A_MAX = 50_000.0  # counts/s²: 5 counts/cycle² at 10 ms, so host stops take tens of cycles
QUICK_STOP_DECEL = 200_000  # counts/s² (0x6085): a visible quick-stop distance
MAX_STEP = 400


def hil_config(channel: str, **kw) -> BusConfig:
    axes = tuple(AxisDriveConfig(name, node, max_step=MAX_STEP, v_max=100_000.0, a_max=A_MAX,
                                 following_error_window=FOLLOWING_ERROR_WINDOW, following_error_timeout_ms=40,
                                 quick_stop_decel=QUICK_STOP_DECEL, homing_method=35)
                 for name, node in zip("xyzc", NODES))
    kw.setdefault("max_consecutive_misses", MAX_MISSES)
    kw.setdefault("heartbeat_timeout_ms", HEARTBEAT_TIMEOUT_MS)
    kw.setdefault("tpdo_timeout_cycles", TPDO_TIMEOUT_CYCLES)
    kw.setdefault("cycle_s", CYCLE_S)
    kw.setdefault("sched_fifo", TIMING.fifo)  # the UML guest is root: its scheduler honours it
    kw.setdefault("sched_priority", HOST_PRIORITY)
    kw.setdefault("step_timeout_s", TIMING.step_timeout_s)
    kw.setdefault("sdo_timeout_s", TIMING.sdo_timeout_s)
    kw.setdefault("boot_timeout_s", TIMING.boot_timeout_s)
    return BusConfig(interface="socketcan", channel=channel, bitrate=1_000_000, axes=axes, **kw)


def move(start, velocity, n: int, n_acc: int) -> np.ndarray:
    """A multi-axis move: every axis accelerates with a cosine ramp over ``n_acc`` cycles to
    ``velocity`` (counts/cycle, per axis), cruises, decelerates the same way; ``n`` rows of
    absolute int64 counts, row 0 = ``start``, the last two rows equal (at rest)."""
    k = np.arange(n - 1, dtype=float)
    up = 0.5 - 0.5 * np.cos(np.pi * np.clip(k / n_acc, 0.0, 1.0))
    down = 0.5 - 0.5 * np.cos(np.pi * np.clip((n - 2 - k) / n_acc, 0.0, 1.0))
    speed = np.minimum(up, down)  # 0 at both ends
    s = np.concatenate([[0.0], np.cumsum(speed)])
    out = np.asarray(start, dtype=float)[None, :] + s[:, None] * np.asarray(velocity, float)[None, :]
    return np.rint(out).astype(np.int64)


def polyline_distance(points: np.ndarray, path: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Distance of each point (m, d) to the polyline ``path`` (n, d), and the index of the
    nearest segment."""
    a = path[:-1].astype(float)
    ab = np.diff(path, axis=0).astype(float)
    ll = np.maximum((ab * ab).sum(axis=1), 1e-12)
    dist = np.empty(len(points))
    seg = np.empty(len(points), dtype=int)
    for i, p in enumerate(points.astype(float)):
        t = np.clip(((p - a) * ab).sum(axis=1) / ll, 0.0, 1.0)
        d = np.linalg.norm(a + t[:, None] * ab - p, axis=1)
        j = int(np.argmin(d))
        dist[i], seg[i] = d[j], j
    return dist, seg


def read_trace(path: str | Path) -> tuple[list[str], list[tuple]]:
    """The simulator's trace CSV: header and rows ``(sync, t_s, target_1, ...)`` (ints; a
    node without a value yet gives None)."""
    with open(path, newline="") as fh:
        rows = list(csv.reader(fh))
    out = [(int(r[0]), float(r[1]), *(int(v) if v != "" else None for v in r[2:]))
           for r in rows[1:]]
    return rows[0], out


def sim_argv(channel: str, trace: str | Path, **options) -> list[str]:
    argv = ["drives-sim", "--interface", "socketcan", "--channel", channel,
            "--nodes", ",".join(map(str, NODES)), "--trace", str(trace), "--control",
            "--positions", ",".join(f"{n}:{p}" for n, p in START.items())]
    if TIMING.fifo:
        argv += ["--sched-fifo", str(SIM_PRIORITY)]
    for key, value in options.items():
        argv += [f"--{key.replace('_', '-')}", str(value)]
    return argv


SIM_CODE = """
    import json, sys
    from app.cli import main
    sys.exit(main(json.loads({argv!r})))
"""


def output_of(proc) -> str:
    """A snippet's output, also after it exited (``Snippet.output`` raises ValueError once
    ``wait()`` has closed the pipe: conftest's ``_drain`` asks the closed file for its fileno)."""
    if proc.proc.stdout.closed:
        return proc._out.decode(errors="replace")
    return proc.output


class SimProcess:
    """``moldclean drives-sim`` in its own process (started through the ``snippet`` fixture)."""

    def __init__(self, snippet_factory, channel: str, trace: Path, **options):
        import json

        self.trace_path = trace
        self.proc = snippet_factory(SIM_CODE.format(argv=json.dumps(sim_argv(channel, trace,
                                                                             **options))),
                                    channel=channel, ready=False)
        self.proc.wait_for("drives-sim: nodes", timeout=60)
        if TIMING.fifo:  # the harness depends on it: the scheduler runs the drives first
            self.proc.wait_for(f"scheduling fifo:{SIM_PRIORITY}", timeout=5)

    def stop(self) -> list[tuple]:
        """SIGTERM; the simulator writes its trace and exits 0. Returns the trace rows."""
        os.kill(self.proc.pid, signal.SIGTERM)
        rc = self.proc.wait(30)
        out = output_of(self.proc)
        assert rc == 0 and "SYNC rows written" in out, f"drives-sim exit {rc}:\n{out}"
        header, rows = read_trace(self.trace_path)
        assert header == ["sync", "t_s"] + [f"target_{n}" for n in NODES], header
        return rows


class Recorder:
    """Records every frame a (filtered) bus receives, in a thread, until ``stop()``."""

    def __init__(self, bus: can.BusABC):
        self.bus = bus
        self.frames: list[can.Message] = []
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="hil-recorder", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        while not self._stop.is_set():
            msg = self.bus.recv(timeout=0.05)
            if msg is not None:
                with self._cond:
                    self.frames.append(msg)
                    self._cond.notify_all()

    def snapshot(self) -> list[can.Message]:
        with self._cond:
            return list(self.frames)

    def wait_for(self, predicate: Callable[[list[can.Message]], bool], timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        with self._cond:
            while not predicate(self.frames):
                left = deadline - time.monotonic()
                if left <= 0:
                    return False
                self._cond.wait(left)
            return True

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2)
