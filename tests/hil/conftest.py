"""Harness for hardware-in-the-loop tests on real Linux SocketCAN.

Every test under ``tests/hil/`` is marked ``hil`` automatically, so the host suite
(``pytest -m "not hil"``) leaves them out and ``scripts/hil .venv/bin/python -m pytest -m hil``
runs them where vcan0 exists (natively, or inside User-Mode Linux). Without a real vcan0 they
fail, on purpose, with a message that says how to run them; they never skip silently.

Fixtures (see docs/hil.md for examples):

``socketcan``      -> ``SocketCan(interface="socketcan", channel="vcan0")``; ``.bus(**kw)`` opens
                      a python-can Bus with interface and channel passed explicitly.
``open_bus``       -> ``open_bus(**kw)``: like ``socketcan.bus`` but shut down after the test.
``private_vcan``   -> a ``SocketCan`` on a fresh vcan interface of its own (deleted afterwards),
                      for tests that must not see anybody else's frames.
``snippet``        -> ``snippet(code, channel=None, ready=True)`` runs a Python snippet in a
                      separate process on the channel; the snippet calls ``ready()`` once its
                      bus is open; ``.kill9()`` kills it with SIGKILL. Leftovers are killed.
``netctl``         -> tc / ip helpers: ``.tbf(dev, rate=..., burst=..., limit=...)`` context
                      manager, ``.link_down(dev)`` context manager, ``.tc(*args)``, ``.ip(*args)``,
                      ``.qdisc(dev)``, ``.is_up(dev)``. Changes are undone after the test.
``recv_until``     -> ``recv_until(bus, stop, timeout)``: frames received until ``stop(msg)`` is
                      true (the stopping frame included) or the deadline passes.
"""
from __future__ import annotations

import contextlib
import dataclasses
import errno
import itertools
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import can
import pytest

HIL_DIR = Path(__file__).resolve().parent
REPO_ROOT = HIL_DIR.parent.parent
INTERFACE = "socketcan"
CHANNEL = os.environ.get("MOLDCLEAN_HIL_CHANNEL", "vcan0")
ARPHRD_CAN = 280
HOW_TO_RUN = ("Run them through the harness, which provides vcan0 (inside User-Mode Linux when the "
              "kernel has no AF_CAN):\n    scripts/hil .venv/bin/python -m pytest -m hil\n"
              "or the whole suite with scripts/test.")


# ------------------------------------------------------------------------------------------------
# Marking and the real-SocketCAN requirement

@pytest.hookimpl(tryfirst=True)
def pytest_collection_modifyitems(config, items):
    """Mark every test in this directory ``hil`` (before ``-m`` deselects anything)."""
    for item in items:
        if HIL_DIR in Path(str(item.fspath)).resolve().parents:
            item.add_marker(pytest.mark.hil)


def pytest_terminal_summary(terminalreporter):
    """One line with what the guest delivered this session and the limits derived from it."""
    if os.environ.get("MOLDCLEAN_HIL"):
        from .guest import TIMING

        terminalreporter.write_line(f"HIL {os.environ['MOLDCLEAN_HIL']} {TIMING.describe()}")


def socketcan_problem(channel: str) -> str | None:
    """Why ``channel`` is not a usable real SocketCAN interface, or None if it is."""
    try:
        sock = socket.socket(socket.AF_CAN, socket.SOCK_RAW, socket.CAN_RAW)
    except (AttributeError, OSError) as exc:
        code = getattr(exc, "errno", None)
        return f"this kernel has no AF_CAN (socket(AF_CAN) failed: errno {code}, {exc})"
    with sock:
        try:
            sock.bind((channel,))
        except OSError as exc:
            return f"cannot bind a CAN_RAW socket to {channel!r} ({exc}); no such CAN interface"
    sys_dir = Path("/sys/class/net") / channel
    try:
        kind = int((sys_dir / "type").read_text())
        flags = int((sys_dir / "flags").read_text(), 16)
    except OSError as exc:
        return f"cannot read {sys_dir} ({exc})"
    if kind != ARPHRD_CAN:
        return f"{channel} is not a CAN interface (type {kind})"
    if not flags & 0x1:
        return f"{channel} exists but is down (ip link set {channel} up)"
    return None


@dataclasses.dataclass(frozen=True)
class SocketCan:
    """Where HIL tests talk: python-can ``interface`` and ``channel``, always passed explicitly."""

    interface: str = INTERFACE
    channel: str = CHANNEL

    def kwargs(self) -> dict:
        return {"interface": self.interface, "channel": self.channel}

    def bus(self, **kwargs) -> can.BusABC:
        return can.Bus(interface=self.interface, channel=self.channel, **kwargs)


@pytest.fixture(scope="session")
def socketcan() -> SocketCan:
    """The real SocketCAN channel (vcan0). Fails, never skips, when it is not there."""
    problem = socketcan_problem(CHANNEL)
    if problem:
        pytest.fail(f"HIL tests need a real SocketCAN {CHANNEL}: {problem}.\n{HOW_TO_RUN}",
                    pytrace=False)
    return SocketCan()


@pytest.fixture(autouse=True)
def _no_thread_left():
    """Like the drive tests: a HIL test leaves no thread of its own running."""
    before = set(threading.enumerate())
    yield
    deadline = time.monotonic() + 3.0
    extra: list[threading.Thread] = []
    while time.monotonic() < deadline:
        extra = [t for t in threading.enumerate() if t not in before and t.is_alive()]
        if not extra:
            return
        extra[0].join(0.05)
    assert not extra, f"threads left running: {[t.name for t in extra]}"


# ------------------------------------------------------------------------------------------------
# Buses

@pytest.fixture
def open_bus(socketcan: SocketCan) -> Iterator[Callable[..., can.BusABC]]:
    """Factory of python-can buses on the HIL channel; all are shut down after the test."""
    buses: list[can.BusABC] = []

    def make(channel: str | None = None, **kwargs) -> can.BusABC:
        bus = can.Bus(interface=socketcan.interface, channel=channel or socketcan.channel, **kwargs)
        buses.append(bus)
        return bus

    yield make
    for bus in reversed(buses):
        bus.shutdown()


def recv_until(bus: can.BusABC, stop: Callable[[can.Message], bool],
               timeout: float) -> list[can.Message]:
    """Frames received until ``stop(msg)`` holds (that frame included) or ``timeout`` s pass."""
    frames: list[can.Message] = []
    deadline = time.monotonic() + timeout
    while (left := deadline - time.monotonic()) > 0:
        msg = bus.recv(timeout=left)
        if msg is None:
            break
        frames.append(msg)
        if stop(msg):
            break
    return frames


@pytest.fixture(name="recv_until")
def _recv_until_fixture() -> Callable[..., list[can.Message]]:
    return recv_until


# ------------------------------------------------------------------------------------------------
# Network control: tc qdiscs, link state, private vcan interfaces

class NetCtl:
    """``tc``/``ip`` on the HIL interfaces; every change is undone by ``close()``."""

    def __init__(self) -> None:
        self._undo: list[Callable[[], None]] = []
        for tool in ("tc", "ip"):
            if shutil.which(tool) is None and not Path(f"/usr/sbin/{tool}").exists():
                pytest.fail(f"'{tool}' (iproute2) is missing: apt-get install -y iproute2",
                            pytrace=False)

    @staticmethod
    def _run(tool: str, *args: str, check: bool = True) -> subprocess.CompletedProcess:
        exe = shutil.which(tool) or f"/usr/sbin/{tool}"
        proc = subprocess.run([exe, *args], capture_output=True, text=True, timeout=30)
        if check and proc.returncode != 0:
            hint = " (needs root / CAP_NET_ADMIN)" if "ermission" in proc.stderr else ""
            raise AssertionError(f"{tool} {' '.join(args)} failed{hint}: "
                                 f"{proc.stderr.strip() or proc.stdout.strip()}")
        return proc

    def tc(self, *args: str) -> str:
        return self._run("tc", *args).stdout

    def ip(self, *args: str) -> str:
        return self._run("ip", *args).stdout

    def qdisc(self, dev: str = CHANNEL) -> str:
        """The root qdisc line of ``dev`` as ``tc qdisc show`` prints it."""
        return self.tc("qdisc", "show", "dev", dev).strip()

    def is_up(self, dev: str = CHANNEL) -> bool:
        flags = int((Path("/sys/class/net") / dev / "flags").read_text(), 16)
        return bool(flags & 0x1)

    def _clear_root(self, dev: str) -> None:
        proc = self._run("tc", "qdisc", "del", "dev", dev, "root", check=False)
        if proc.returncode != 0 and "No such file" not in proc.stderr \
                and "Cannot delete qdisc with handle of zero" not in proc.stderr \
                and "Cannot find device" not in proc.stderr:
            raise AssertionError(f"tc qdisc del dev {dev} root failed: {proc.stderr.strip()}")

    @contextlib.contextmanager
    def tbf(self, dev: str = CHANNEL, rate: str = "1mbit", burst: str = "1kb",
            limit: str = "1kb") -> Iterator[str]:
        """A token-bucket root qdisc on ``dev``: serialization delay, and ENOBUFS once its queue
        (``limit`` bytes; a classic CAN frame counts 16) is full. Removed on exit."""
        self._clear_root(dev)
        self.tc("qdisc", "add", "dev", dev, "root", "tbf", "rate", rate, "burst", burst,
                "limit", limit)
        undo = lambda: self._clear_root(dev)  # noqa: E731
        self._undo.append(undo)
        try:
            yield self.qdisc(dev)
        finally:
            self._undo.remove(undo)
            undo()

    @contextlib.contextmanager
    def link_down(self, dev: str = CHANNEL) -> Iterator[None]:
        """``ip link set dev down`` for the block (bus loss), back up afterwards."""
        self.ip("link", "set", dev, "down")
        undo = lambda: self.ip("link", "set", dev, "up")  # noqa: E731
        self._undo.append(undo)
        try:
            yield
        finally:
            self._undo.remove(undo)
            undo()

    def add_vcan(self, name: str) -> None:
        self.ip("link", "add", "dev", name, "type", "vcan")
        self._undo.append(lambda: self._run("ip", "link", "del", "dev", name, check=False))
        self.ip("link", "set", name, "up")

    def close(self) -> None:
        errors = []
        while self._undo:
            try:
                self._undo.pop()()
            except Exception as exc:  # keep undoing the rest
                errors.append(exc)
        if errors:
            raise errors[0]


@pytest.fixture
def netctl(socketcan: SocketCan) -> Iterator[NetCtl]:
    ctl = NetCtl()
    yield ctl
    ctl.close()


_vcan_numbers = itertools.count(1)


@pytest.fixture
def private_vcan(netctl: NetCtl) -> SocketCan:
    """A vcan interface of the test's own (``vhilN``), up, deleted after the test."""
    name = f"vhil{os.getpid() % 10000}{next(_vcan_numbers)}"[:15]
    netctl.add_vcan(name)
    return SocketCan(channel=name)


# ------------------------------------------------------------------------------------------------
# Python snippets in separate processes

READY = "@@HIL-READY"
PRELUDE = f'''\
import os, sys
import can
HIL_INTERFACE = os.environ["MOLDCLEAN_HIL_INTERFACE"]
HIL_CHANNEL = os.environ["MOLDCLEAN_HIL_CHANNEL"]
def open_bus(**kwargs):
    return can.Bus(interface=HIL_INTERFACE, channel=HIL_CHANNEL, **kwargs)
def ready():
    print({READY!r}, flush=True)
'''


def thread_states(pid: int) -> str:
    """One line per thread of ``pid`` from /proc: name, state, policy, priority, CPU ticks."""
    lines = []
    for task in sorted(Path(f"/proc/{pid}/task").glob("*")):
        try:
            stat = (task / "stat").read_text()
        except OSError:
            continue
        name = stat[stat.index("(") + 1:stat.rindex(")")]
        f = stat[stat.rindex(")") + 2:].split()  # fields from 3 (state) on
        utime, stime, prio, policy = int(f[11]), int(f[12]), f[15], f[38]
        lines.append(f"  {task.name} {name} {f[0]} policy {policy} prio {prio} "
                     f"cpu {utime + stime}")
    return "\n".join(lines) or "  (gone)"


class Snippet:
    """A Python snippet running in its own process (stdout+stderr captured)."""

    def __init__(self, code: str, bus: SocketCan, env: dict | None = None) -> None:
        # PYTHONFAULTHANDLER: a snippet that will not exit is sent SIGABRT and prints where
        # each of its threads was (``wait``)
        full_env = dict(os.environ, PYTHONUNBUFFERED="1", PYTHONFAULTHANDLER="1",
                        MOLDCLEAN_HIL_INTERFACE=bus.interface,
                        MOLDCLEAN_HIL_CHANNEL=bus.channel, **(env or {}))
        self.code = PRELUDE + textwrap.dedent(code)
        self.proc = subprocess.Popen([sys.executable, "-c", self.code], cwd=REPO_ROOT,
                                     env=full_env, stdin=subprocess.DEVNULL,
                                     stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
        self._out = bytearray()

    @property
    def pid(self) -> int:
        return self.proc.pid

    @property
    def output(self) -> str:
        self._drain(0)
        return self._out.decode(errors="replace")

    def _drain(self, timeout: float) -> bool:
        """Read what is available within ``timeout``; False once the pipe is closed."""
        fd = self.proc.stdout.fileno()
        if self.proc.stdout.closed:
            return False
        ready, _, _ = select.select([fd], [], [], max(timeout, 0))
        if not ready:
            return True
        chunk = os.read(fd, 65536)
        if not chunk:
            self.proc.stdout.close()
            return False
        self._out += chunk
        return True

    def wait_for(self, text: str, timeout: float = 30.0) -> None:
        """Wait until the snippet has printed ``text``; fail with its output otherwise."""
        deadline = time.monotonic() + timeout
        while text.encode() not in self._out:
            left = deadline - time.monotonic()
            if left <= 0 or not self._drain(left):
                if text.encode() in self._out:
                    return
                status = self.proc.poll()
                raise AssertionError(
                    f"snippet pid {self.pid} did not print {text!r} within {timeout} s "
                    f"(exit status {status}); output:\n{self._out.decode(errors='replace')}")

    def wait_ready(self, timeout: float = 30.0) -> None:
        self.wait_for(READY, timeout)

    def kill9(self, timeout: float = 10.0) -> int:
        """SIGKILL the snippet (no cleanup code of its own runs) and reap it."""
        os.kill(self.pid, signal.SIGKILL)
        status = self.proc.wait(timeout)
        assert status == -signal.SIGKILL, f"snippet exited with {status} before the kill"
        return status

    def wait(self, timeout: float = 30.0) -> int:
        """Wait for a normal exit; returns the exit status. A snippet still running after
        ``timeout`` fails the test with what its threads were doing: their scheduler states
        and, from SIGABRT (the fault handler), their Python stacks."""
        deadline = time.monotonic() + timeout
        while self._drain(max(0.0, deadline - time.monotonic())) and time.monotonic() < deadline:
            pass
        try:
            return self.proc.wait(max(0.0, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            threads = thread_states(self.pid)
            os.kill(self.pid, signal.SIGABRT)
            end = time.monotonic() + 10
            while self._drain(max(0.0, end - time.monotonic())) and time.monotonic() < end:
                pass
            raise AssertionError(
                f"snippet pid {self.pid} still running {timeout} s after it was asked to exit; "
                f"threads (name state policy priority cpu-ticks):\n{threads}\n"
                f"output:\n{self._out.decode(errors='replace')}") from None

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.kill()
            self.proc.wait(10)
        if not self.proc.stdout.closed:
            self.proc.stdout.close()


@pytest.fixture
def snippet(socketcan: SocketCan) -> Iterator[Callable[..., Snippet]]:
    """Factory: ``snippet(code, channel=None, ready=True, env=None, timeout=30)``.

    The code runs under ``sys.executable`` with ``can`` imported and ``HIL_INTERFACE``,
    ``HIL_CHANNEL``, ``open_bus(**kw)`` and ``ready()`` defined. With ``ready=True`` the factory
    returns once the snippet has called ``ready()``. Processes still running after the test are
    killed."""
    started: list[Snippet] = []

    def start(code: str, channel: SocketCan | str | None = None, ready: bool = True,
              env: dict | None = None, timeout: float = 30.0) -> Snippet:
        if isinstance(channel, str):
            channel = SocketCan(channel=channel)
        proc = Snippet(code, channel or socketcan, env)
        started.append(proc)
        if ready:
            proc.wait_ready(timeout)
        return proc

    yield start
    for proc in started:
        proc.close()


def send_retrying(bus: can.BusABC, msg: can.Message, deadline: float,
                  pause_s: float = 0.0005) -> int:
    """Send ``msg`` by ``deadline`` (time.monotonic), retrying while the kernel answers ENOBUFS
    (qdisc queue full); returns the number of retries.

    python-can raises ENOBUFS at once whatever ``timeout`` says, so that loop is ours. A full
    socket send buffer is the other case (a qdisc whose limit exceeds SO_SNDBUF): there
    ``send(timeout=...)`` waits in select() and raises "Transmit buffer full" with
    ``error_code`` None only when the time is up."""
    retries = 0
    while True:
        try:
            bus.send(msg, timeout=max(0.0, deadline - time.monotonic()))
            return retries
        except can.CanOperationError as exc:
            if exc.error_code != errno.ENOBUFS or time.monotonic() > deadline:
                raise
            retries += 1
            time.sleep(pause_s)


@pytest.fixture(name="send_retrying")
def _send_retrying_fixture() -> Callable[..., int]:
    return send_retrying
