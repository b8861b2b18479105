"""Timing as ratios against the machine's own floor, measured side by side in one run.

    python3 bench/bench_ratio.py                          # 60 s per variant, 2 ms, SCHED_OTHER
    python3 bench/bench_ratio.py --sched-fifo             # everything (floor too) in SCHED_FIFO
    python3 bench/bench_ratio.py --duration 10 --only null,process   # quick look
    python3 bench/bench_ratio.py --only none --service both           # HTTP-load section only

Every variant runs for ``--duration`` seconds while the floor — ``bench/platform_floor.c``, the
empty C loop of absolute sleeps (clock_nanosleep TIMER_ABSTIME, timer slack 1 ns) — runs *at the
same time* in its own process, at the variant's cycle, with the same scheduling policy and CPU
affinity, from just before the variant's window opens until just after it closes. The host's
stalls (halted vCPUs woken late, other tenants, other processes on this machine) hit both in
the same seconds, so each ratio compares the variant with what the machine gave any program in
that very minute. (Alternating short slices of floor and variant was the other choice; it was
not taken because the stalls that make the misses come a few times a minute, in bursts that often
hit both vCPUs at once — bench_platform.py — so a slice scheme hands each burst to whichever
side happened to run, and the miss difference becomes noise.) The price: the floor's own
wake-ups (≈ 30 µs of CPU every cycle) are a little load on the variant and vice versa; the
``floor`` variant (a second C loop measured against the first) shows what ratio two identical
programs get, i.e. the ratio's own noise.

Variants (``--only``, comma-separated):

* ``floor``    — a second copy of the C loop (calibration: the ratios of identical programs);
* ``null``     — the drive layer's cycle thread (``drivers/cycle/cycler.py``) in this process on the
  null bus (four perfect drives inside the bus object: bench_cycle.NullDrivesBus), streaming;
* ``process``  — a ``DriveProcess`` (``drivers/motion_process/client.py``): the cycle thread in a
  motion process of its own, with the simulated drives on the virtual bus in that process, real-bus
  rules (2 misses, TPDO timeout 3), streaming;
* ``embedded`` — the embedded default exactly as the service opens it
  (``app.hardware.motion.Hardware`` on ``configs/simulator.toml``: 4 ms, the service's motion
  process and simulator options), streaming through its DriveProcess.

``--poll-hz N`` also queries the system's snapshot N times a second while measuring, as the
service's job monitor does (10 Hz at the default progress rate).

Streams are restarted (reset, enable) when a stop rule ends one early; the cycle thread's
counters (``DriveSystem.cycle_timing`` / ``DriveProcess.cycle_timing``: 1 µs lateness bins,
misses, the thread's CPU clock, and the CPU of the per-cycle work alone) are read at the window's
start and end, so restarts do not cut the measurement.

Columns: p50/p99/p99.9 wake lateness ÷ the floor's (after skipping missed deadlines, like both
loops do); misses per minute − the floor's; own work = thread CPU clock from the wake-up to the
end of the cycle's work (the sleep/wake itself excluded), per cycle; thread CPU = all of the
cycle thread's CPU per wake-up, sleep/wake included, next to the floor's (getrusage of the C
process). Targets: p99 ≤ 1.25 × floor, misses ≤ floor, own work ≤ 25 µs at 2 ms.
The split column divides own work: the native cycle core's own work per cycle it ran (a
running stream's steady cycles) with the share of the cycles it ran, then the rest (Python: the
hand-back every 64 ms, stream restarts, cycles with no stream) spread over all cycles, so that
own work = core × share + rest.

``--service on|off|both`` adds the HTTP-load section: the real service (a ``moldclean serve``
child process, the embedded default on its own virtual channel) runs the same job quiet and
with ``--clients`` pollers (bench_service_load.run_job), alternating, ``--repeat`` times, each
job with a floor alongside; ``on`` = ``[bus] sched_fifo = true``. Target: loaded p99 ≤ 1.1 ×
quiet p99 with sched_fifo on; reported with it off. The verdict compares each job's p99 ÷ its
own floor's (the median of the loaded jobs' ratios ÷ the quiet jobs'), because the floor of a
few-second job moves by 2-5 × from one job to the next on this VM; the raw ratio is printed
too. The job record gives p50/p99/max and the misses of the job's stream (no p99.9); the
cycle thread's CPU is read from ``/proc/PID/task/TID/schedstat`` (the same clock
as the thread CPU clock, readable from another process), found by its kernel name
``drivers-cycle``.
"""
from __future__ import annotations

import argparse
import collections
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))
sys.path.insert(0, str(ROOT / "tests"))  # the tests' helpers (tests/polling.py) their support imports

import bench_platform  # noqa: E402
from bench_cycle import make_config, null_system  # noqa: E402

from drivers.errors import DriveError, StreamRefused  # noqa: E402

TARGET_P99, TARGET_WORK_US, TARGET_LOADED = 1.25, 25.0, 1.1


def loadavg() -> str:
    return "/".join(f"{x:.1f}" for x in os.getloadavg())


# --- the floor ------------------------------------------------------------------------------
@dataclass
class Window:
    """One side of a measurement: lateness percentiles [µs], misses, seconds, CPU per wake."""

    p50: float
    p99: float
    p999: float
    max: float
    misses: int
    seconds: float
    wakes: int
    cpu_us: float  # all CPU per wake-up (sleep/wake included)
    work_us: float = float("nan")  # per-cycle work only
    core_share: float = float("nan")  # fraction of the measured cycles the native core ran
    core_us: float = float("nan")  # own work per cycle of those (a steady stream's cycle)
    rest_us: float = float("nan")  # the rest of own work (Python), spread over all cycles

    @property
    def misses_per_min(self) -> float:
        return self.misses / self.seconds * 60 if self.seconds > 0 else float("nan")


class Floor:
    """The C absolute-sleep loop in its own process, alongside a variant until :meth:`stop`."""

    def __init__(self, exe: Path, cycle_s: float, fifo: bool, cpus: set[int] | None):
        args = [str(exe), "sleep", "0", str(round(cycle_s * 1e6))] + (["fifo"] if fifo else [])
        self.proc = subprocess.Popen(args, stdout=subprocess.PIPE, text=True)
        if cpus:
            os.sched_setaffinity(self.proc.pid, cpus)
        self.t0 = time.monotonic()

    def stop(self) -> Window:
        self.proc.send_signal(signal.SIGTERM)
        seconds = time.monotonic() - self.t0
        events, (wakes, p50, p99, p999, mx, missed, _stops, cpu) = bench_platform.parse(self.proc)
        return Window(p50 / 1e3, p99 / 1e3, p999 / 1e3, mx / 1e3, missed, seconds, wakes, cpu / 1e3)


def window_of(t0, t1, seconds: float) -> Window:
    """A variant's Window from two ``drivers.cycle.rt.CycleTiming`` readings."""
    d = t1.since(t0)
    p50, p99, p999, mx = d.lateness_us((50, 99, 99.9, 100))
    nan = float("nan")
    return Window(p50, p99, p999, mx, d.misses, seconds, d.cycles,
                  d.cpu_ns / max(d.cycles, 1) / 1e3,
                  d.work_ns / d.work_cycles / 1e3 if d.work_cycles else nan,
                  d.native_work_cycles / d.work_cycles if d.work_cycles else nan,
                  d.native_work_ns / d.native_work_cycles / 1e3 if d.native_work_cycles else nan,
                  (d.work_ns - d.native_work_ns) / d.work_cycles / 1e3 if d.work_cycles else nan)


# --- streaming through the public API ------------------------------------------------------
def cos_targets(start: np.ndarray, n: int) -> np.ndarray:
    """Smooth targets from ``start`` (shape (n, n_axes) int64): start + A·(1 − cos), A = 200..800
    counts per axis, period 1000 cycles — never below the start (the embedded default parks at
    its lower limits)."""
    k = np.arange(n)
    amp = 200 * np.arange(1, len(start) + 1)
    return np.asarray(start, dtype=np.int64)[None, :] + np.rint(
        (1 - np.cos(2 * np.pi * k / 1000))[:, None] * amp / 2).astype(np.int64)


def keep_streaming(system, seconds: float, cycle: float) -> str:
    """Stream for ``seconds``; a stream that a stop rule ends early is followed by reset, enable
    and a new stream. Returns a summary of the outcomes."""
    end = time.monotonic() + seconds
    outcomes: collections.Counter = collections.Counter()
    first = True
    while (left := end - time.monotonic()) > 10 * cycle:
        if not first:
            try:
                system.reset_faults()
                system.enable()
            except DriveError as exc:
                outcomes[f"restart refused ({type(exc).__name__})"] += 1
                continue
        first = False
        try:
            h = system.start_stream(cos_targets(system.actual_positions(), int(left / cycle)))
        except StreamRefused as exc:
            outcomes[f"refused: {str(exc)[:40]}"] += 1
            continue
        res = h.wait(left + 60)
        why = "" if res.reason == "completed" else f" ({res.message.split(' (')[0][:40]})"
        outcomes[res.reason + why] += 1
    return "; ".join(f"{n}× {k}" for k, n in outcomes.most_common())


def poll_snapshots(system, hz: float, stop: threading.Event) -> None:
    """What the service's job monitor does to the motion process ``hz`` times a second."""
    while not stop.wait(1 / hz):
        system.snapshot()


def measure(system, a, cycle: float, exe: Path) -> tuple[Window, Window, str]:
    stop = threading.Event()
    poller = threading.Thread(target=poll_snapshots, args=(system, a.poll_hz, stop), daemon=True)
    fl = Floor(exe, cycle, a.sched_fifo, a.cpus)
    try:
        if a.poll_hz > 0:
            poller.start()
        t0 = system.cycle_timing(measure_work=True)
        w0 = time.monotonic()
        note = keep_streaming(system, a.duration, cycle)
        t1 = system.cycle_timing(measure_work=False)
        seconds = time.monotonic() - w0
    finally:
        floor = fl.stop()
        stop.set()
        if poller.is_alive():
            poller.join()
    return window_of(t0, t1, seconds), floor, note


def policy_and_core(system) -> str:
    """"other, native cycle": the cycle thread's scheduling policy and which cycle it ran."""
    ct = system.cycle_timing()
    return f"{ct.sched}, {ct.core} cycle"


def pin_thread(tid: int | None, cpus: set[int] | None) -> None:
    if cpus and tid is not None:
        os.sched_setaffinity(tid, cpus)


# --- variants -------------------------------------------------------------------------------
def v_floor(a, exe):
    fl = Floor(exe, a.cycle, a.sched_fifo, a.cpus)
    other = Floor(exe, a.cycle, a.sched_fifo, a.cpus)
    time.sleep(a.duration)
    var, floor = other.stop(), fl.stop()
    return "floor: a second C sleep loop (calibration)", a.cycle, var, floor, "-"


def v_null(a, exe):
    with null_system(a.cycle, a.sched_fifo) as (ds, _bus):
        pin_thread(ds.cycle_timing().tid, a.cpus)
        var, floor, note = measure(ds, a, a.cycle, exe)
        sched = policy_and_core(ds)
    return f"cycle thread, null bus, this process ({sched})", a.cycle, var, floor, note


def v_process(a, exe):
    from drivers.motion_process.client import DriveProcess

    cfg = make_config("virtual", f"ratio-{uuid.uuid4().hex[:8]}", a.cycle, a.sched_fifo)
    with DriveProcess(cfg, simulated=True) as dp:
        dp.commission()
        dp.enable()
        pin_thread(dp.cycle_timing().tid, a.cpus)
        var, floor, note = measure(dp, a, a.cycle, exe)
        sched = policy_and_core(dp)
    return (f"cycle thread + simulated drives, virtual bus, motion process ({sched})",
            a.cycle, var, floor, note)


def v_embedded(a, exe):
    from app.config.settings import load_settings
    from app.hardware.motion import Hardware

    s = load_settings(None)
    s = s.model_copy(update={"bus": s.bus.model_copy(update={"sched_fifo": a.sched_fifo})})
    hw = Hardware(s).open()
    try:
        dp = hw.system
        cycle = hw.config.cycle_s
        dp.enable()
        pin_thread(dp.cycle_timing().tid, a.cpus)
        var, floor, note = measure(dp, a, cycle, exe)
        sched = policy_and_core(dp)
    finally:
        hw.close()
    return f"embedded default, the service's motion process ({sched})", cycle, var, floor, note


VARIANTS = {"floor": v_floor, "null": v_null, "process": v_process, "embedded": v_embedded}


# --- the HTTP-load section ------------------------------------------------------------------
def cycle_thread_cpu_ns(root_pid: int) -> int | None:
    """sum_exec_runtime [ns] of the thread named ``drivers-cycle`` under ``root_pid``'s tree."""
    from tests.api.support import children

    todo, seen = [root_pid], []
    while todo:
        p = todo.pop()
        seen.append(p)
        todo += children(p)
    for p in seen:
        for task in Path(f"/proc/{p}/task").glob("*"):
            try:
                if (task / "comm").read_text().strip() == "drivers-cycle":
                    return int((task / "schedstat").read_text().split()[0])
            except OSError:
                continue
    return None


def service_section(a, exe, fifo: bool) -> list[tuple]:
    from bench_service_load import ready, run_job

    from tests.api.support import OP, Service, service_settings, small_request

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        cfg = Path(tmp) / "settings.json"
        settings = service_settings(cycle_ms=a.service_cycle_ms).model_dump(mode="json")
        settings["bus"]["sched_fifo"] = fifo
        cfg.write_text(json.dumps(settings))
        svc = Service(cfg, Path(tmp) / "data")
        cycle = a.service_cycle_ms / 1e3
        try:
            plan = svc.http.post("/api/v1/plans", headers=OP,
                                 json=small_request(layers=a.layers)).json()
            svc.http.post("/api/v1/drives/home", headers=OP, json={})
            ready(svc)
            run_job(svc, plan["id"], 0)  # a discarded first job: warms the service up
            for _ in range(a.repeat):
                for clients in (0, a.clients):
                    fl = Floor(exe, cycle, fifo, a.cpus)
                    c0, w0 = cycle_thread_cpu_ns(svc.proc.pid), time.monotonic()
                    r = run_job(svc, plan["id"], clients)
                    c1, seconds = cycle_thread_cpu_ns(svc.proc.pid), time.monotonic() - w0
                    floor = fl.stop()
                    t = r["timing"] or {}
                    misses = t.get("deadline_misses") or 0  # the job's stream's own
                    wakes = max(int(seconds / cycle) - misses, 1)
                    cpu = (c1 - c0) / wakes / 1e3 if c0 is not None and c1 is not None else float("nan")
                    var = Window(t.get("lateness_p50_us") or 0, t.get("lateness_p99_us") or 0,
                                 float("nan"), t.get("lateness_max_us") or 0, misses, seconds,
                                 wakes, cpu)
                    rate = r["polls"] / r["duration_s"] if r["duration_s"] > 0 else 0
                    rows.append((clients, var, floor, f"job {r['state']} in {seconds:.0f} s, "
                                                     f"{rate:.0f} GET/s, {r['errors']} errors"))
        finally:
            svc.stop()
    return rows


# --- output ---------------------------------------------------------------------------------
def f0(x: float) -> str:
    return "n/a" if x != x else f"{x:.0f}"


def f1(x: float) -> str:
    return "n/a" if x != x else f"{x:.1f}"


def split(w: Window) -> str:
    if w.core_share != w.core_share:
        return "-"
    return f"{f1(w.core_us)} ({w.core_share:.0%}) + {f1(w.rest_us)}"


def ratio(x: float, y: float) -> str:
    return "n/a" if x != x or y != y or y <= 0 else f"{x / y:.2f}"


def lat(w: Window) -> str:
    return f"{f0(w.p50)} / {f0(w.p99)} / {f0(w.p999)} / {f0(w.max)}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--duration", type=float, default=60.0, help="seconds per variant (default 60)")
    p.add_argument("--cycle", type=float, default=0.002, help="cycle [s] of floor/null/process")
    p.add_argument("--sched-fifo", action="store_true",
                   help="SCHED_FIFO 80 for the floor and the cycle threads (needs CAP_SYS_NICE)")
    p.add_argument("--cpus", default=None,
                   help="pin the floor and each cycle thread to these CPUs (e.g. 1); default: unpinned")
    p.add_argument("--only", default="floor,null,process,embedded",
                   help=f"comma-separated subset of {','.join(VARIANTS)} (or none)")
    p.add_argument("--poll-hz", type=float, default=0.0,
                   help="also query the system's snapshot this often while measuring (the "
                        "service's job monitor does it at its progress rate); default off")
    p.add_argument("--service", choices=("off", "on", "both", "none"), default="none",
                   help="HTTP-load section with [bus] sched_fifo on, off or both (default none)")
    p.add_argument("--clients", type=int, default=50)
    p.add_argument("--repeat", type=int, default=2, help="quiet/loaded job pairs per setting")
    p.add_argument("--layers", type=int, default=3, help="layers of the service's job")
    p.add_argument("--service-cycle-ms", type=float, default=4.0)
    a = p.parse_args(argv)
    a.cpus = {int(c) for c in a.cpus.split(",")} if a.cpus else None
    names = [x.strip() for x in a.only.split(",") if x.strip() and x.strip() != "none"]
    bad = [x for x in names if x not in VARIANTS]
    if bad:
        p.error(f"--only: unknown variant(s) {bad}; choose from {list(VARIANTS)}")
    print(f"# load before: {loadavg()}", file=sys.stderr)
    with tempfile.TemporaryDirectory() as tmp:
        exe = bench_platform.build(Path(tmp))
        results = []
        for name in names:
            print(f"# {name} ({a.duration:g} s) … load {loadavg()}", file=sys.stderr, flush=True)
            l0 = loadavg()
            results.append((*VARIANTS[name](a, exe), f"{l0.split('/')[0]}→{loadavg().split('/')[0]}"))
        service = []
        for fifo in {"on": (True,), "off": (False,), "both": (True, False)}.get(a.service, ()):
            print(f"# service, sched_fifo {fifo} … load {loadavg()}", file=sys.stderr, flush=True)
            l0 = loadavg()
            service.append((fifo, service_section(a, exe, fifo), f"{l0.split('/')[0]}→{loadavg().split('/')[0]}"))
    print(f"{a.duration:g} s per variant, floor alongside each; {os.cpu_count()} CPU, "
          f"kernel {os.uname().release}, python {sys.version.split()[0]}, "
          f"{'SCHED_FIFO 80' if a.sched_fifo else 'SCHED_OTHER'}, "
          f"{'pinned to CPU ' + ','.join(map(str, sorted(a.cpus))) if a.cpus else 'unpinned'}, "
          f"load average at the end {loadavg()}\n")
    if results:
        print("| variant | cycle ms | p50 ÷ floor | p99 ÷ floor | p99.9 ÷ floor | misses/min − floor's "
              "| own work µs/cycle | split: core µs (share) + rest µs | thread CPU µs/wake (floor's) "
              "| lateness p50/p99/p99.9/max µs | floor's | misses (floor's) | load 1-min | streams |")
        print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
        for name, cycle, v, fl, note, load in results:
            print(f"| {name} | {cycle * 1e3:g} | {ratio(v.p50, fl.p50)} | {ratio(v.p99, fl.p99)} "
                  f"| {ratio(v.p999, fl.p999)} | {v.misses_per_min - fl.misses_per_min:+.1f} "
                  f"| {f1(v.work_us)} | {split(v)} "
                  f"| {v.cpu_us:.0f} ({fl.cpu_us:.0f}) | {lat(v)} | {lat(fl)} | {v.misses} ({fl.misses}) "
                  f"| {load} | {note} |")
        print()
        calib = [v.misses_per_min - fl.misses_per_min for name, _c, v, fl, _n, _l in results
                 if name.startswith("floor:")]
        noise = f" (two C loops: {calib[0]:+.1f}/min)" if calib else ""
        for name, cycle, v, fl, _note, _load in results:
            if name.startswith("floor:"):
                print(f"- calibration, two identical C loops: p99 ratio {ratio(v.p99, fl.p99)}, "
                      f"misses {v.misses_per_min - fl.misses_per_min:+.1f}/min")
                continue
            checks = [f"p99 {v.p99 / fl.p99:.2f} × floor {'≤' if v.p99 <= TARGET_P99 * fl.p99 else '>'} "
                      f"{TARGET_P99} ({'met' if v.p99 <= TARGET_P99 * fl.p99 else 'MISSED'})",
                      f"misses {v.misses_per_min:.1f}/min vs floor {fl.misses_per_min:.1f}/min "
                      f"({'met' if v.misses_per_min <= fl.misses_per_min else 'MISSED'}{noise})"]
            if abs(cycle - 0.002) < 1e-9 and v.work_us == v.work_us:
                checks.append(f"own work {v.work_us:.1f} µs ({'met' if v.work_us <= TARGET_WORK_US else 'MISSED'})")
                if v.core_us == v.core_us:
                    checks.append(f"a steady cycle in the core {v.core_us:.1f} µs "
                                  f"({'met' if v.core_us <= TARGET_WORK_US else 'MISSED'}; "
                                  f"{v.core_share:.0%} of the cycles)")
            print(f"- {name}: " + "; ".join(checks))
    for fifo, rows, load in service:
        print(f"\nService under HTTP load, [bus] sched_fifo = {str(fifo).lower()}, "
              f"{a.service_cycle_ms:g} ms, {a.layers}-layer job, load {load}:\n")
        print("| job | p99 ÷ floor | misses/min − floor's | cycle thread CPU µs/wake (floor's) "
              "| lateness p50/p99/max µs | floor's p50/p99/max µs | misses (floor's) | note |")
        print("|---|---|---|---|---|---|---|---|")
        for clients, v, fl, note in rows:
            print(f"| {'quiet' if not clients else f'{clients} pollers'} | {ratio(v.p99, fl.p99)} "
                  f"| {v.misses_per_min - fl.misses_per_min:+.1f} | {f0(v.cpu_us)} ({fl.cpu_us:.0f}) "
                  f"| {f0(v.p50)} / {f0(v.p99)} / {f0(v.max)} | {f0(fl.p50)} / {f0(fl.p99)} / {f0(fl.max)} "
                  f"| {v.misses} ({fl.misses}) | {note} |")
        quiet = [v.p99 for c, v, _f, _n in rows if not c]
        loaded = [v.p99 for c, v, _f, _n in rows if c]
        nq = [v.p99 / f.p99 for c, v, f, _n in rows if not c and f.p99 > 0 and v.p99 > 0]
        nl = [v.p99 / f.p99 for c, v, f, _n in rows if c and f.p99 > 0 and v.p99 > 0]
        if quiet and loaded:
            r = float(np.median(loaded)) / max(float(np.median(quiet)), 1)
            mq = float(np.median(nq)) if nq else 0.0
            rn = float(np.median(nl)) / mq if nl and mq > 0 else float("nan")
            verdict = ("n/a" if rn != rn else "met" if rn <= TARGET_LOADED else "MISSED") \
                if fifo else "reported"
            print(f"\np99 median quiet {np.median(quiet):.0f} µs, with {a.clients} pollers "
                  f"{np.median(loaded):.0f} µs: loaded ÷ quiet = {r:.2f} as measured; each ÷ its "
                  f"floor: quiet {np.median(nq):.2f}, loaded {np.median(nl):.2f}, so loaded ÷ quiet "
                  f"against the floor = {rn:.2f} (target ≤ {TARGET_LOADED} with sched_fifo: {verdict})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
