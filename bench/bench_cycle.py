"""Cyclic timing of the drive layer on python-can's in-process virtual bus.

    python3 bench/bench_cycle.py --duration 600 --cycle 0.002      # the issue's 10 minutes
    python3 bench/bench_cycle.py                                   # 10 s smoke run

Compares (1) the drivers cycle thread streaming to 4 simulated drives (SYNC + 4 RPDO1 per cycle,
TPDO1 drained), (2) python-can's send_periodic (SYNC only: it cannot carry SYNC + 4 different
RPDOs), (3) a naive ``time.sleep(cycle)`` loop sending SYNC + 4 RPDOs. Prints a Markdown table:
wake lateness against the absolute schedule and SYNC-interval deviation (p50/p99/p99.9/max µs),
deadline misses (a SYNC interval > 1.5 cycles) and CPU per cycle.
"""
from __future__ import annotations

import argparse
import os
import sys
import threading
import time
import uuid

import can
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

from drivers import codec  # noqa: E402
from drivers.config import AxisDriveConfig, BusConfig  # noqa: E402
from drivers.sim import SimulatedDrives  # noqa: E402
from drivers.system import DriveSystem  # noqa: E402


def pct(a: np.ndarray) -> tuple[float, float, float, float]:
    if len(a) == 0:
        return (float("nan"),) * 4
    return (float(np.percentile(a, 50)), float(np.percentile(a, 99)),
            float(np.percentile(a, 99.9)), float(np.max(a)))


def interval_stats(ts: np.ndarray, cycle: float):
    iv = np.diff(ts)
    dev = np.abs(iv - cycle) * 1e6
    return dev, int((iv > 1.5 * cycle).sum())


class SyncRecorder:
    """Records the send timestamps of SYNC frames seen on the channel."""

    def __init__(self, channel: str):
        self.bus = can.Bus(interface="virtual", channel=channel)
        self.ts: list[float] = []
        self._stop = threading.Event()
        self._t = threading.Thread(target=self._run, daemon=True)
        self._t.start()

    def _run(self):
        while not self._stop.is_set():
            m = self.bus.recv(0.05)
            if m is not None and m.arbitration_id == codec.SYNC_ID:
                self.ts.append(m.timestamp)

    def close(self):
        self._stop.set()
        self._t.join()
        self.bus.shutdown()


def bench_drivers(duration: float, cycle: float, sched_fifo: bool):
    ch = f"bench-{uuid.uuid4().hex[:8]}"
    axes = tuple(AxisDriveConfig(n, i, 1000, 1e6, 1e8, 10_000, 20, 10**7, 35)
                 for i, n in enumerate("xyzc", 1))
    cfg = BusConfig("virtual", ch, 1_000_000, cycle, axes, sched_fifo=sched_fifo)
    with SimulatedDrives(("virtual", ch), (1, 2, 3, 4)) as sim, DriveSystem(cfg) as ds:
        ds.commission()
        ds.enable()
        n = int(duration / cycle)
        k = np.arange(n)
        tg = ds.actual_positions()[None, :] + np.rint(
            200 * np.sin(2 * np.pi * k / 1000)[:, None] * np.array([1, 2, 3, 4])).astype(np.int64)
        cy = ds.cycler
        cpu0, cyc0 = cy.cpu_ns_total, cy.cycles
        h = ds.start_stream(tg)
        res = h.wait(duration * 2 + 10)
        cpu = (cy.cpu_ns_total - cpu0) / max(cy.cycles - cyc0, 1) / 1000
        snap = h.snapshot()
        run_hist = h._run.hist
        lat = run_hist.summary()
        ts = np.array([r[1] for r in sim.trace()])[-n:]
        dev, misses = interval_stats(ts, cycle)
        return {"name": f"drivers cycle thread{' (FIFO ' + cy.sched + ')' if sched_fifo else ''}",
                "lat": (lat["p50_us"], lat["p99_us"], lat["p999_us"], lat["max_us"]),
                "dev": pct(dev), "misses": snap.deadline_misses, "iv_misses": misses,
                "cpu": cpu, "note": f"{res.reason} {res.message}; {len(ts)} SYNC; slack={cy.timer_slack}"}


def bench_send_periodic(duration: float, cycle: float):
    ch = f"bench-{uuid.uuid4().hex[:8]}"
    rec = SyncRecorder(ch)
    bus = can.Bus(interface="virtual", channel=ch)
    try:
        c0 = time.process_time()
        task = bus.send_periodic(can.Message(arbitration_id=codec.SYNC_ID, data=b"",
                                             is_extended_id=False), cycle)
        time.sleep(duration)
        task.stop()
        cpu_total = time.process_time() - c0
    finally:
        bus.shutdown()
        rec.close()
    ts = np.array(rec.ts)
    dev, misses = interval_stats(ts, cycle)
    return {"name": "python-can send_periodic (SYNC only)", "lat": (float("nan"),) * 4,
            "dev": pct(dev), "misses": misses, "iv_misses": misses,
            "cpu": cpu_total / max(len(ts), 1) * 1e6, "note": "process CPU incl. recorder"}


def bench_naive(duration: float, cycle: float):
    ch = f"bench-{uuid.uuid4().hex[:8]}"
    rec = SyncRecorder(ch)
    bus = can.Bus(interface="virtual", channel=ch)
    lat = []
    try:
        sync = can.Message(arbitration_id=codec.SYNC_ID, data=b"", is_extended_id=False)
        t_start = time.monotonic()
        c0 = time.thread_time()
        k = 0
        while time.monotonic() - t_start < duration:
            time.sleep(cycle)
            lat.append((time.monotonic() - (t_start + (k + 1) * cycle)) * 1e6)
            bus.send(sync)
            for n in (1, 2, 3, 4):
                bus.send(can.Message(arbitration_id=0x200 + n, data=codec.encode_rpdo1(0xF, k),
                                     is_extended_id=False))
            k += 1
        cpu = (time.thread_time() - c0) / max(k, 1) * 1e6
    finally:
        bus.shutdown()
        rec.close()
    ts = np.array(rec.ts)
    dev, misses = interval_stats(ts, cycle)
    return {"name": "naive time.sleep loop", "lat": pct(np.array(lat)), "dev": pct(dev),
            "misses": misses, "iv_misses": misses, "cpu": cpu,
            "note": f"drift vs schedule after {k} cycles: {lat[-1] / 1000:.1f} ms"}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=10.0, help="seconds per variant")
    p.add_argument("--cycle", type=float, default=0.002)
    p.add_argument("--sched-fifo", action="store_true")
    p.add_argument("--only", choices=("drivers", "periodic", "naive"), default=None)
    a = p.parse_args(argv)
    results = []
    if a.only in (None, "drivers"):
        results.append(bench_drivers(a.duration, a.cycle, a.sched_fifo))
    if a.only in (None, "periodic"):
        results.append(bench_send_periodic(a.duration, a.cycle))
    if a.only in (None, "naive"):
        results.append(bench_naive(a.duration, a.cycle))
    f = lambda t: " / ".join("n/a" if np.isnan(x) else f"{x:.0f}" for x in t)  # noqa: E731
    print(f"cycle {a.cycle * 1e3:g} ms, {a.duration:g} s per variant, python {sys.version.split()[0]}, "
          f"python-can {can.__version__}, {os.cpu_count()} CPU")
    print()
    print("| variant | wake lateness p50/p99/p99.9/max µs | SYNC interval deviation p50/p99/p99.9/max µs "
          "| deadline misses | CPU/cycle µs | note |")
    print("|---|---|---|---|---|---|")
    for r in results:
        print(f"| {r['name']} | {f(r['lat'])} | {f(r['dev'])} | {r['misses']} "
              f"(intervals > 1.5 T: {r['iv_misses']}) | {r['cpu']:.0f} | {r['note']} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
