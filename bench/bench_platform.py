"""The machine's own timing floor, measured in C (no Python, no CAN): can *any* cycle thread
on this machine meet the drive layer's targets (p99 wake lateness ≤ 100 µs, zero missed
cycles, ≤ 50 µs CPU per cycle)?

It builds ``bench/platform_floor.c`` with the system C compiler into a temporary directory and
runs, each for ``--duration`` seconds at ``--cycle-us``:

* ``sleep``        — one absolute-deadline loop (clock_nanosleep, timer slack 1 ns), normal
  scheduling; the same skip-never-burst rule and the same stop rule (a wake-up that missed
  ≥ 3 deadlines = "more than 2 consecutive misses") as ``drivers/cycle/cycler.py``;
* ``sleep fifo``   — the same under SCHED_FIFO 80 (needs root / CAP_SYS_NICE);
* ``2 sleepers``   — two such loops in two processes at once; a stop of one that falls within
  one cycle of a stop of the other is *coincident* (both vCPUs were late together);
* ``busy``         — one spinning clock reader: gaps > 2 ms mean the running vCPU was taken away;
* ``2 busy``       — two spinners at once (both vCPUs busy).

Usage: ``python3 bench/bench_platform.py [--duration 60] [--cycle-us 2000]``; prints a
Markdown table (docs/benchmarks.md has the one measured on the project's machine).
"""
from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

SOURCE = Path(__file__).with_name("platform_floor.c")


def build(workdir: Path) -> Path:
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        sys.exit("bench_platform: no C compiler (apt-get install gcc)")
    exe = workdir / "platform_floor"
    subprocess.run([cc, "-O2", "-Wall", "-o", str(exe), str(SOURCE)], check=True)
    return exe


def start(exe: Path, *args: str) -> subprocess.Popen:
    return subprocess.Popen([str(exe), *args], stdout=subprocess.PIPE, text=True)


def parse(proc: subprocess.Popen) -> tuple[list[list[int]], list[int]]:
    out, _ = proc.communicate()
    if proc.returncode != 0:
        sys.exit(f"bench_platform: {proc.args} exited {proc.returncode}")
    events, summary = [], []
    for line in out.splitlines():
        head, *nums = line.split()
        if head == "summary":
            summary = [int(x) for x in nums]
        else:
            events.append([int(x) for x in nums])
    return events, summary


def loadavg() -> str:
    return f"{os.getloadavg()[0]:.2f}"


def sleep_row(name: str, run: tuple[list[list[int]], list[int]], note: str, before: str) -> str:
    events, (wakes, p50, p99, p999, mx, missed, stops, cpu) = run
    us = lambda ns: f"{ns / 1000:.0f}"  # noqa: E731
    longest = max((late for _t, late, _m in events), default=0)
    return (f"| {name} | {us(p50)} / {us(p99)} / {us(p999)} / {us(mx)} | {missed} | {stops} | "
            f"{longest / 1e6:.1f} | {cpu / 1000:.1f} | {before}→{loadavg()} | {wakes} wake-ups{note} |")


def coincident(a: list[list[int]], b: list[list[int]], window_ns: int) -> int:
    """Stops (≥ 3 missed deadlines) of ``a`` with a stop of ``b`` within ``window_ns``."""
    stops_b = [t for t, _late, m in b if m >= 3]
    return sum(1 for t, _late, m in a if m >= 3 and any(abs(t - u) <= window_ns for u in stops_b))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=int, default=60, help="seconds per variant (default 60)")
    p.add_argument("--cycle-us", type=int, default=2000, help="cycle in µs (default 2000)")
    a = p.parse_args(argv)
    d, cyc = str(a.duration), str(a.cycle_us)
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        exe = build(Path(tmp))
        print(f"# sleep ({a.duration} s) …", file=sys.stderr)
        before = loadavg()
        rows.append(sleep_row("C sleep loop, SCHED_OTHER", parse(start(exe, "sleep", d, cyc)), "", before))
        print("# sleep fifo …", file=sys.stderr)
        before = loadavg()
        note = "" if os.geteuid() == 0 else " (not root: SCHED_FIFO refused, ran as OTHER)"
        rows.append(sleep_row("C sleep loop, SCHED_FIFO 80", parse(start(exe, "sleep", d, cyc, "fifo")),
                              note, before))
        print("# 2 sleepers …", file=sys.stderr)
        before = loadavg()
        p1, p2 = start(exe, "sleep", d, cyc), start(exe, "sleep", d, cyc)
        r1, r2 = parse(p1), parse(p2)
        both = coincident(r1[0], r2[0], a.cycle_us * 1000)
        rows.append(sleep_row("C sleep loop 1 of 2 at once", r1,
                              f"; {both} of its {r1[1][6]} stops coincide with a stop of loop 2", before))
        rows.append(sleep_row("C sleep loop 2 of 2 at once", r2, "", before))
        print("# busy …", file=sys.stderr)
        busy = []
        before = loadavg()
        busy.append(("1 spinner", parse(start(exe, "busy", d, "2000"))[1], before))
        before = loadavg()
        b1, b2 = start(exe, "busy", d, "2000"), start(exe, "busy", d, "2000")
        busy.append(("2 spinners at once (spinner 1)", parse(b1)[1], before))
        busy.append(("2 spinners at once (spinner 2)", parse(b2)[1], before))
    print(f"\ncycle {a.cycle_us} µs, {a.duration} s per variant, {os.cpu_count()} CPU, "
          f"`{' '.join(os.uname()[2:3])}`\n")
    print("| variant | wake lateness p50/p99/p99.9/max µs (after skipping) | deadlines missed "
          "| stops (≥ 3 missed at once) | longest late wake-up ms | CPU per wake-up µs "
          "| load 1-min before→after | note |")
    print("|---|---|---|---|---|---|---|---|")
    print("\n".join(rows))
    print("\n| spinning clock reader | gaps > 2 ms | longest gap µs | load 1-min before→after |")
    print("|---|---|---|---|")
    for name, (gaps, mx), before in busy:
        print(f"| {name} | {gaps} | {mx / 1000:.0f} | {before}→{loadavg()} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
