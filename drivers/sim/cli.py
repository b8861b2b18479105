"""``moldclean drives-sim``: run simulated drives until SIGTERM/SIGINT, then write the trace.

    moldclean drives-sim --interface socketcan --channel vcan0 --nodes 1,2,3,4 --trace trace.csv
"""
from __future__ import annotations

import argparse
import signal
import sys
import threading

from .drives import SimulatedDrives


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="moldclean drives-sim",
                                description="Simulated CiA 402 drives on a CAN bus")
    p.add_argument("--interface", required=True, help="python-can interface, e.g. socketcan")
    p.add_argument("--channel", required=True, help="channel, e.g. vcan0")
    p.add_argument("--nodes", default="1,2,3,4", help="comma-separated node ids (1..127)")
    p.add_argument("--trace", default=None, help="CSV file written at exit: sync,t_s,target_<n>...")
    p.add_argument("--heartbeat-ms", type=int, default=50, help="power-on 0x1017")
    p.add_argument("--step-limit", type=int, default=None,
                   help="fault (EMCY 0xFF01) on a target step above this many counts per SYNC")
    return p


def parse_nodes(text: str) -> tuple[int, ...]:
    try:
        nodes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise SystemExit(f"--nodes: {text!r} is not a comma-separated list of integers") from None
    if not nodes or any(not 1 <= n <= 127 for n in nodes) or len(set(nodes)) != len(nodes):
        raise SystemExit(f"--nodes: {text!r} must be distinct node ids within 1..127")
    return nodes


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    nodes = parse_nodes(args.nodes)
    stop = threading.Event()
    previous = {s: signal.signal(s, lambda *_: stop.set()) for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        sim = SimulatedDrives((args.interface, args.channel), nodes,
                              heartbeat_ms=args.heartbeat_ms, step_limit=args.step_limit)
        with sim:
            print(f"drives-sim: nodes {list(nodes)} on {args.interface}:{args.channel}",
                  file=sys.stderr, flush=True)
            while not stop.wait(0.2):
                if sim.error is not None:
                    print(f"drives-sim: {sim.error!r}", file=sys.stderr)
                    return 1
        if args.trace:
            n = sim.write_trace(args.trace)
            print(f"drives-sim: {n} SYNC rows written to {args.trace}", file=sys.stderr)
        return 0
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


if __name__ == "__main__":
    raise SystemExit(main())
