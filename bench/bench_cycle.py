"""Cyclic timing of the drive layer's cycle thread, against python-can's send_periodic and a naive
``time.sleep`` loop.

    python3 bench/bench_cycle.py                                  # host: 600 s per drivers variant
    python3 bench/bench_cycle.py --duration 20 --ref-duration 10  # quick look
    scripts/hil .venv/bin/python bench/bench_cycle.py --interface socketcan --channel vcan0 \\
        --cycle 0.004 --duration 60 --ref-duration 30 --no-work-cpu   # UML, simulator in its own process

Variants (``--only`` picks a comma-separated subset):

* ``virtual`` — DriveSystem streaming to the 4 simulated drives on the in-process ``virtual``
  bus (:mod:`drivers.transport.virtual_io`). The simulator runs in the *same* process (``virtual`` cannot
  cross processes), so the cycle thread's CPU includes the bus's delivery of every frame into
  the simulator's queue, and the two threads share the GIL.
* ``null`` — the same DriveSystem on :class:`NullDrivesBus`: four perfect drives inside the bus
  object (no threads, no copies; every SYNC queues the 4 TPDO1 answers with the last targets).
  This isolates the cycle thread's own cost.
* ``socketcan`` — DriveSystem on a real SocketCAN channel (``--interface socketcan --channel
  vcan0``), the simulator in a separate process (``drivers.sim.cli``); SYNC timestamps are
  the simulator's kernel receive times from its trace.
* ``floor`` — an empty loop of absolute sleeps (the same sleeper the cycle thread uses): the
  platform's own wake lateness and the CPU a sleep/wake costs, with no work at all.
* ``periodic`` — python-can ``send_periodic`` of SYNC only (it cannot carry SYNC + 4 different
  RPDOs); on socketcan the kernel BCM sends it, on virtual a python-can thread.
* ``naive`` — ``time.sleep(cycle)`` then SYNC + 4 RPDOs built each cycle.

Columns: wake lateness = wake-up time minus the absolute deadline ``start + k·cycle`` (µs);
SYNC-interval deviation = |interval − cycle| between consecutive SYNCs as timestamped on the bus;
deadline misses = deadlines the loop skipped (intervals > 1.5 cycles in brackets); CPU/cycle =
the sending thread's CPU time (user + system, read from its CPU clock) per cycle, including the
sleep/wake itself; "work" = thread CPU between the wake-up and the end of the cycle's work only.
"""
from __future__ import annotations

import argparse
import array
import collections
import contextlib
import os
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
import uuid

import can
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from drivers.config import AxisDriveConfig, BusConfig  # noqa: E402
from drivers.cycle import rt  # noqa: E402
from drivers.errors import DriveError, StreamRefused  # noqa: E402
from drivers.protocol import codec  # noqa: E402
from drivers.system import DriveSystem  # noqa: E402
from drivers.transport.virtual_io import open_can  # noqa: E402

REPO = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
NODES = (1, 2, 3, 4)


def loadavg() -> str:
    try:
        with open("/proc/loadavg") as fh:
            return fh.read().split()[0]
    except OSError:
        return "?"


def pct(a) -> tuple[float, ...]:
    a = np.asarray(a, dtype=float)
    if len(a) == 0:
        return (float("nan"),) * 4
    return (float(np.percentile(a, 50)), float(np.percentile(a, 99)),
            float(np.percentile(a, 99.9)), float(np.max(a)))


def thread_cpu_ns(cy) -> int:
    """The cycle thread's CPU clock, read from this thread (costs the loop nothing)."""
    return cy.thread_cpu_ns() or 0


def interval_stats(ts, cycle: float):
    iv = np.diff(np.asarray(ts, dtype=float))
    return np.abs(iv - cycle) * 1e6, int((iv > 1.5 * cycle).sum())


class NullDrivesBus(can.BusABC):
    """A python-can bus with four perfect CiA 402 drives inside it: every SYNC queues each
    node's TPDO1 (statusword 0x1237 = Operation Enabled + CSP following, position actual = the
    last RPDO1 target), every 25th SYNC its heartbeat. Frames are prebuilt and reused, nothing
    is copied, no thread runs: what the cycle thread spends on it is a few list operations."""

    _PDO = struct.Struct("<Hi")
    native_wire = True  # drivers.transport.wire: frames exist only in answer to sends

    def __init__(self, nodes=NODES, positions: dict[int, int] | None = None, hb_every: int = 25):
        self._rx: collections.deque = collections.deque()
        self._nodes = tuple(nodes)
        positions = positions or {}
        self._target = {codec.RPDO1_BASE + n: int(positions.get(n, 0)) for n in self._nodes}
        self._tpdo = [(codec.RPDO1_BASE + n, can.Message(arbitration_id=codec.TPDO1_BASE + n,
                                                          data=bytearray(6), is_extended_id=False))
                      for n in self._nodes]
        self._hb = [can.Message(arbitration_id=codec.HEARTBEAT_BASE + n, data=b"\x05",
                                is_extended_id=False) for n in self._nodes]
        self._hb_every = hb_every
        self.syncs = 0
        self.sync_wall = array.array("d")  # time.time() of every SYNC (like virtual's timestamp)
        super().__init__(channel="null")
        self.channel_info = "null drives"

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        cid = msg.arbitration_id
        if cid == codec.SYNC_ID:
            ts = time.time()
            self.sync_wall.append(ts)
            pack, tgt, rx = self._PDO.pack_into, self._target, self._rx
            for rpdo, m in self._tpdo:
                pack(m.data, 0, 0x1237, tgt[rpdo])
                m.timestamp = ts
                rx.append(m)
            self.syncs += 1
            if self.syncs % self._hb_every == 0:
                for m in self._hb:
                    m.timestamp = ts
                    rx.append(m)
        elif cid in self._target:
            self._target[cid] = self._PDO.unpack_from(msg.data)[1]

    def _recv_internal(self, timeout):
        try:
            return self._rx.popleft(), True
        except IndexError:
            return None, False


def make_config(interface: str, channel: str, cycle: float, sched_fifo: bool) -> BusConfig:
    axes = tuple(AxisDriveConfig(n, i, 1000, 1e6, 1e8, 10_000, 20, 10**7, 35)
                 for i, n in enumerate("xyzc", 1))
    return BusConfig(interface, channel, 1_000_000, cycle, axes, sched_fifo=sched_fifo)


def sine_targets(start: np.ndarray, n: int) -> np.ndarray:
    k = np.arange(n)
    return start[None, :] + np.rint(
        200 * np.sin(2 * np.pi * k / 1000)[:, None] * np.array([1, 2, 3, 4])).astype(np.int64)


def stream(ds: DriveSystem, duration: float, cycle: float, work_cpu: bool) -> dict:
    """Stream duration/cycle rows and measure the cycle thread while streaming.

    The production stop rules stay on (e.g. > 2 consecutive deadline misses stops the stream).
    When a stream ends early, the drives are reset/re-enabled and a new stream continues with
    the remaining rows, so the whole duration is measured; the outcomes are counted."""
    cy = ds.cycler
    total = int(round(duration / cycle))
    left = total
    hist = rt.Histogram()
    misses = cycles = cpu = work = work_n = 0
    segments: list[tuple[int, int]] = []
    outcomes: collections.Counter = collections.Counter()
    causes: collections.Counter = collections.Counter()
    refused: collections.Counter = collections.Counter()
    load0 = loadavg()
    give_up = time.monotonic() + 2 * duration + 120
    while left > 0 and time.monotonic() < give_up:
        for attempt in range(8):
            if segments or attempt:  # the previous stream stopped early: recover like an operator
                try:
                    ds.reset_faults()
                    ds.enable()
                except DriveError as exc:  # e.g. an enable step timed out on a starved host
                    refused[type(exc).__name__] += 1
                    continue
            tg = sine_targets(ds.actual_positions(), left)
            cy.measure_work = work_cpu
            w0, wn0 = getattr(cy, "work_ns_total", 0), getattr(cy, "work_cycles", 0)
            miss0, cyc0, cpu0 = cy.deadline_misses, cy.cycles, thread_cpu_ns(cy)
            try:
                h = ds.start_stream(tg)
                break
            except StreamRefused as exc:  # an alarm came back between reset and start
                refused[str(exc)[:60]] += 1
        else:
            raise DriveError(f"could not restart the stream: {dict(refused)}")
        res = h.wait(left * cycle * 2 + 30)
        cpu1, cyc1, miss1 = thread_cpu_ns(cy), cy.cycles, cy.deadline_misses
        cy.measure_work = False
        run = h._run
        for i, c in enumerate(run.hist.bins):
            hist.bins[i] += c
        hist.count += run.hist.count
        hist.max_us = max(hist.max_us, run.hist.max_us)
        misses += miss1 - miss0
        cycles += cyc1 - cyc0
        cpu += cpu1 - cpu0
        work += getattr(cy, "work_ns_total", 0) - w0
        work_n += getattr(cy, "work_cycles", 0) - wn0
        sent = min(run.sent, left)
        segments.append((h.first_sync, sent))
        outcomes[res.reason] += 1
        if res.reason != "completed":
            causes[res.message.split(" (")[0][:48]] += 1
        left -= max(sent, 1)
    lat = hist.summary()
    return {
        "lat": (lat["p50_us"], lat["p99_us"], lat["p999_us"], lat["max_us"]),
        "misses": misses, "cycles": cycles,
        "cpu": cpu / max(cycles, 1) / 1000,
        "work": work / work_n / 1000 if work_cpu and work_n else float("nan"),
        "segments": segments, "load": f"{load0}→{loadavg()}",
        "result": ", ".join(f"{n}× {k}" for k, n in outcomes.items())
                  + ("" if not causes else " (" + "; ".join(f"{n}× {k}" for k, n in causes.items()) + ")")
                  + ("" if not refused else f"; restart refused {sum(refused.values())}×"),
        "slack": cy.timer_slack, "sched": cy.sched,
    }


def segment_intervals(segments, sync_time, cycle: float):
    """SYNC-interval deviations within each streamed segment; ``sync_time(i)`` → seconds|None."""
    devs, over, n = [], 0, 0
    for first, count in segments:
        ts = [t for t in (sync_time(first + k) for k in range(count)) if t is not None]
        n += len(ts)
        d, o = interval_stats(ts, cycle)
        devs.append(d)
        over += o
    return pct(np.concatenate(devs) if devs else []), over, n


def bench_virtual(a) -> dict:
    from drivers.sim import SimulatedDrives

    ch = f"bench-{uuid.uuid4().hex[:8]}"
    cfg = make_config("virtual", ch, a.cycle, a.sched_fifo)
    with SimulatedDrives(("virtual", ch), NODES) as sim, DriveSystem(cfg) as ds:
        ds.commission()
        ds.enable()
        r = stream(ds, a.duration, a.cycle, a.work_cpu)
        t_of = {row[0]: row[1] for row in sim.trace()}
    r["dev"], r["iv_misses"], n = segment_intervals(r["segments"], t_of.get, a.cycle)
    r["name"] = "drivers cycle thread, virtual bus, 4 simulated drives in-process"
    r["note"] = f"{r['result']}; {n} SYNC"
    return r


@contextlib.contextmanager
def null_system(cycle: float, sched_fifo: bool):
    """A DriveSystem on a :class:`NullDrivesBus`, cycling and enabled: yields (system, bus)."""
    cfg = make_config("virtual", "null", cycle, sched_fifo)
    positions = {1: 1000, 2: -2000, 3: 0, 4: 12345}
    bus = NullDrivesBus(positions=positions)
    try:
        with DriveSystem(cfg, bus=bus) as ds:
            cy = ds.cycler
            for ax in cy.axes:  # no SDO server in the null bus: start cycling directly
                ax.controlword = 0x000F
                # the null drives adopt every RPDO1 target: hold them where they are from the
                # first RPDO1 on (a 0 sent before the first TPDO1 would move them there)
                ax.hold_target, ax.track_actual = positions[ax.node_id], False
            cy.sync_enabled = True
            if not cy.wait_for(lambda: all(x.tpdo_sync >= 0 for x in cy.axes), 5):
                raise DriveError("null bus gave no TPDO1")
            cy.monitoring = True
            ds.commissioned = True
            ds.enable()
            yield ds, bus
    finally:
        bus.shutdown()


def bench_null(a) -> dict:
    with null_system(a.cycle, a.sched_fifo) as (ds, bus):
        r = stream(ds, a.duration, a.cycle, a.work_cpu)
    wall = bus.sync_wall
    r["dev"], r["iv_misses"], n = segment_intervals(
        r["segments"], lambda i: wall[i] if 0 <= i < len(wall) else None, a.cycle)
    r["name"] = "drivers cycle thread, null bus (perfect drives inside the bus object)"
    r["note"] = f"{r['result']}; {n} SYNC"
    return r


def bench_socketcan(a) -> dict:
    trace = os.path.join(tempfile.mkdtemp(prefix="bench-cycle-"), "trace.csv")
    code = "import sys; from drivers.sim.cli import main; sys.exit(main(sys.argv[1:]))"
    sim = subprocess.Popen([sys.executable, "-c", code, "--interface", a.interface,
                            "--channel", a.channel, "--nodes", ",".join(map(str, NODES)),
                            "--trace", trace, "--sync-loss-periods", "12"], cwd=REPO)
    try:
        cfg = make_config(a.interface, a.channel, a.cycle, a.sched_fifo)
        with DriveSystem(cfg) as ds:
            deadline = time.monotonic() + 20
            while True:  # the simulator process needs a moment to open its socket
                try:
                    ds.commission(timeout_s=2)
                    break
                except DriveError:
                    if time.monotonic() > deadline or sim.poll() is not None:
                        raise
            ds.enable()
            r = stream(ds, a.duration, a.cycle, a.work_cpu)
    finally:
        sim.send_signal(signal.SIGTERM)
        sim.wait(30)
    with open(trace) as fh:
        next(fh)
        t_of = {int(row[0]): float(row[1]) for row in (line.split(",") for line in fh)}
    r["dev"], r["iv_misses"], n = segment_intervals(r["segments"], t_of.get, a.cycle)
    r["name"] = f"drivers cycle thread, {a.interface} {a.channel}, simulator in another process"
    r["note"] = f"{r['result']}; {n} SYNC"
    return r


def bench_floor(a) -> dict:
    """Absolute sleeps and nothing else, in a thread with the cycle thread's timer slack."""
    out: dict = {}

    def loop():
        rt.set_timer_slack_ns(1)
        if a.sched_fifo:
            rt.try_sched_fifo(80)
        sleeper = rt.AbsSleeper()
        cyc = round(a.cycle * 1e9)
        n = int(a.ref_duration / a.cycle)
        lat = array.array("q")
        misses = 0
        c0 = time.thread_time_ns()
        nxt = time.monotonic_ns() + cyc
        for _ in range(n):
            sleeper.sleep_until_ns(nxt)
            late = time.monotonic_ns() - nxt
            if late >= cyc:
                misses += late // cyc
                nxt += late // cyc * cyc
                late %= cyc
            lat.append(late)
            nxt += cyc
        out.update(cpu=(time.thread_time_ns() - c0) / n / 1000, lat=np.asarray(lat) / 1000,
                   misses=misses, n=n)

    load0 = loadavg()
    t = threading.Thread(target=loop, name="bench-floor")
    t.start()
    t.join()
    return {"name": "floor: empty loop of absolute sleeps (no frames, no work)",
            "lat": pct(out["lat"]), "dev": (float("nan"),) * 4, "misses": out["misses"],
            "iv_misses": "n/a", "cpu": out["cpu"], "work": 0.0, "load": f"{load0}→{loadavg()}",
            "note": f"{out['n']} wake-ups"}


class SyncRecorder:
    """Receives the SYNC frames on the channel in a thread of its own; keeps their timestamps."""

    def __init__(self, interface: str, channel: str):
        kw = {"can_filters": [{"can_id": codec.SYNC_ID, "can_mask": 0x7FF, "extended": False}]} \
            if interface == "socketcan" else {}
        self.bus = open_can(interface, channel, **kw)
        self.ts: list[float] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            m = self.bus.recv(0.05)
            if m is not None and m.arbitration_id == codec.SYNC_ID and not m.is_extended_id:
                self.ts.append(m.timestamp)

    def close(self):
        self._stop.set()
        self._t.join()
        self.bus.shutdown()


def ref_channel(a) -> str:
    return a.channel if a.interface != "virtual" else f"bench-{uuid.uuid4().hex[:8]}"


def bench_send_periodic(a) -> dict:
    ch = ref_channel(a)
    rec = SyncRecorder(a.interface, ch)
    bus = open_can(a.interface, ch)
    load0 = loadavg()
    try:
        task = bus.send_periodic(can.Message(arbitration_id=codec.SYNC_ID, data=b"",
                                             is_extended_id=False), a.cycle)
        th = getattr(task, "thread", None)
        c0 = rt.thread_cpu_ns(th.ident) if th is not None else None
        time.sleep(a.ref_duration)
        c1 = rt.thread_cpu_ns(th.ident) if th is not None else None
        task.stop()
    finally:
        bus.shutdown()
        rec.close()
    n = max(len(rec.ts), 1)
    dev, misses = interval_stats(rec.ts, a.cycle)
    dev = pct(dev)
    cpu = (c1 - c0) / n / 1000 if c0 is not None and c1 is not None else float("nan")
    return {"name": "python-can send_periodic (SYNC only)", "lat": (float("nan"),) * 4,
            "dev": dev, "misses": misses, "iv_misses": misses, "cpu": cpu,
            "work": float("nan"), "load": f"{load0}→{loadavg()}",
            "note": (f"{type(task).__name__}" + ("" if th is not None else ": kernel BCM, no user CPU"))
                    + f", {len(rec.ts)} SYNC"}


def bench_naive(a) -> dict:
    ch = ref_channel(a)
    rec = SyncRecorder(a.interface, ch)
    bus = open_can(a.interface, ch)
    lat = array.array("d")
    load0 = loadavg()
    try:
        sync = can.Message(arbitration_id=codec.SYNC_ID, data=b"", is_extended_id=False)
        t_start = time.monotonic()
        c0 = time.thread_time()
        k = 0
        while time.monotonic() - t_start < a.ref_duration:
            time.sleep(a.cycle)
            lat.append((time.monotonic() - (t_start + (k + 1) * a.cycle)) * 1e6)
            bus.send(sync)
            for n in NODES:
                bus.send(can.Message(arbitration_id=codec.RPDO1_BASE + n,
                                     data=codec.encode_rpdo1(0xF, k), is_extended_id=False))
            k += 1
        cpu = (time.thread_time() - c0) / max(k, 1) * 1e6
    finally:
        bus.shutdown()
        rec.close()
    dev, misses = interval_stats(rec.ts, a.cycle)
    dev = pct(dev)
    return {"name": "naive time.sleep loop (SYNC + 4 RPDO)", "lat": pct(lat), "dev": dev,
            "misses": misses, "iv_misses": misses, "cpu": cpu, "work": float("nan"),
            "load": f"{load0}→{loadavg()}",
            "note": f"drifts {lat[-1] / 1000:.0f} ms behind the schedule after {k} cycles"}


VARIANTS = {"virtual": bench_virtual, "null": bench_null, "socketcan": bench_socketcan,
            "floor": bench_floor, "periodic": bench_send_periodic, "naive": bench_naive}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=600.0,
                   help="seconds streamed per drivers variant (virtual/null/socketcan); default 600")
    p.add_argument("--ref-duration", type=float, default=None,
                   help="seconds per reference variant (floor/periodic/naive); default = --duration")
    p.add_argument("--cycle", type=float, default=0.002)
    p.add_argument("--interface", default="virtual", help="virtual (host) or socketcan (vcan0)")
    p.add_argument("--channel", default="vcan0", help="channel for --interface socketcan")
    p.add_argument("--sched-fifo", action="store_true", help="SCHED_FIFO for the cycle thread")
    p.add_argument("--work-cpu", action=argparse.BooleanOptionalAction, default=True,
                   help="also time the per-cycle work with the thread's CPU clock (two clock reads "
                        "a cycle: free on the host, a syscall each in UML)")
    p.add_argument("--only", default=None, help=f"comma-separated subset of {','.join(VARIANTS)}")
    a = p.parse_args(argv)
    if a.ref_duration is None:
        a.ref_duration = a.duration
    if a.only:
        names = [x.strip() for x in a.only.split(",") if x.strip()]
        bad = [x for x in names if x not in VARIANTS]
        if bad:
            p.error(f"--only: unknown variant(s) {bad}; choose from {list(VARIANTS)}")
    elif a.interface == "virtual":
        names = ["virtual", "null", "floor", "periodic", "naive"]
    else:
        names = ["socketcan", "floor", "periodic", "naive"]
    if a.interface == "virtual" and "socketcan" in names:
        p.error("the socketcan variant needs --interface socketcan")
    if a.interface != "virtual" and {"virtual", "null"} & set(names):
        p.error("virtual/null are host variants: use --interface virtual")
    results = []
    for name in names:
        print(f"# running {name} …", file=sys.stderr, flush=True)
        results.append(VARIANTS[name](a))
    f = lambda t: " / ".join("n/a" if np.isnan(x) else f"{x:.0f}" for x in t)  # noqa: E731
    g = lambda x: "n/a" if isinstance(x, float) and np.isnan(x) else f"{x:.0f}"  # noqa: E731
    print(f"cycle {a.cycle * 1e3:g} ms, drivers variants {a.duration:g} s, references "
          f"{a.ref_duration:g} s, interface {a.interface}"
          f"{' ' + a.channel if a.interface != 'virtual' else ''}, python {sys.version.split()[0]}, "
          f"python-can {can.__version__}, {os.cpu_count()} CPU, MOLDCLEAN_HIL={os.environ.get('MOLDCLEAN_HIL', '-')}"
          f"{', SCHED_FIFO requested' if a.sched_fifo else ''}")
    print()
    print("| variant | wake lateness p50/p99/p99.9/max µs | SYNC interval deviation p50/p99/p99.9/max µs "
          "| deadline misses (intervals > 1.5 T) | CPU/cycle µs: thread (work) | load 1-min before→after | note |")
    print("|---|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['name']} | {f(r['lat'])} | {f(r['dev'])} | {r['misses']} ({r['iv_misses']}) "
              f"| {g(r['cpu'])} ({g(r['work'])}) | {r['load']} | {r['note']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
