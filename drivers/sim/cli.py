"""``moldclean drives-sim``: run simulated drives until SIGTERM/SIGINT, then write the trace.

    moldclean drives-sim --interface socketcan --channel vcan0 --nodes 1,2,3,4 --trace trace.csv

``--control`` answers the remote fault-injection/observation protocol of
:mod:`drivers.sim.control` (29-bit IDs), so a test in another process can drive the faults.
"""
from __future__ import annotations

import argparse
import signal
import sys
import time

from ..cycle.rt import thread_fifo
from .control import DEFAULT_CONTROL_BASE, validate_base
from .drives import SIM_THREAD, SimulatedDrives

EXIT_USAGE = 2  # bad arguments (as argparse): one line naming the option
EXIT_BUS = 4    # the bus cannot be opened (no SocketCAN, unknown interface or channel): the
                # CLI's "drive or bus fault" code (app/cli/exits.py; drivers/ never imports app)


class UsageError(SystemExit):
    """A bad option value; the message names the option. ``main`` prints it as one line and
    exits 2 (a SystemExit, so a caller of the parse helpers that does not catch it still
    stops with the message)."""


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
    p.add_argument("--positions", default=None, metavar="NODE:COUNTS,...",
                   help="initial position actual per node, e.g. 1:1000,2:-2000")
    p.add_argument("--sync-loss-periods", type=float, default=3.0,
                   help="fault (EMCY 0x8100) after this many 0x1006 periods without SYNC; 0 = off")
    p.add_argument("--rpdo-loss-syncs", type=int, default=3,
                   help="fault (EMCY 0x8250) after this many SYNCs without RPDO1; 0 = off")
    p.add_argument("--control", nargs="?", type=lambda t: validate_base(int(t, 0)),
                   const=DEFAULT_CONTROL_BASE, default=None, metavar="BASE",
                   help="answer remote control frames on 29-bit IDs BASE|cmd<<8|node "
                        f"(default BASE 0x{DEFAULT_CONTROL_BASE:08X}; see drivers.sim.control)")
    p.add_argument("--sched-fifo", type=int, default=None, metavar="PRIORITY",
                   help="run the simulator's thread SCHED_FIFO at this priority (1..99; needs "
                        "CAP_SYS_NICE): real drives have CPUs of their own, a simulator sharing "
                        "a busy CPU must not fall behind the bus")
    return p


def parse_positions(text: str | None, nodes: tuple[int, ...]) -> dict[int, int]:
    if not text:
        return {}
    out: dict[int, int] = {}
    for item in text.split(","):
        node, sep, counts = item.partition(":")
        try:
            n, c = int(node), int(counts)
        except ValueError:
            raise UsageError(f"--positions: {item!r} is not NODE:COUNTS") from None
        if not sep or n not in nodes:
            raise UsageError(f"--positions: {item!r} must name one of the nodes {list(nodes)}")
        out[n] = c
    return out


def parse_nodes(text: str) -> tuple[int, ...]:
    try:
        nodes = tuple(int(x) for x in text.split(",") if x.strip())
    except ValueError:
        raise UsageError(f"--nodes: {text!r} is not a comma-separated list of integers") from None
    if not nodes or any(not 1 <= n <= 127 for n in nodes) or len(set(nodes)) != len(nodes):
        raise UsageError(f"--nodes: {text!r} must be distinct node ids within 1..127")
    return nodes


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        nodes = parse_nodes(args.nodes)
        positions = parse_positions(args.positions, nodes)
        if args.sched_fifo is not None and not 1 <= args.sched_fifo <= 99:
            raise UsageError(f"--sched-fifo: {args.sched_fifo} is not a priority within 1..99")
    except UsageError as exc:
        print(f"moldclean drives-sim: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    return _run(args, nodes, positions)


def _is_bus_error(exc: BaseException) -> bool:
    """python-can's errors opening a bus: CanError, OSError (no such device, no SocketCAN),
    ValueError/NotImplementedError/ImportError (unknown interface or missing backend)."""
    import can

    return isinstance(exc, (can.CanError, OSError, ValueError, NotImplementedError, ImportError))


def _run(args, nodes, positions) -> int:
    # The handler runs in the main thread between two bytecodes, possibly while that thread
    # holds a lock (an Event's, inside its wait): it must take none. It appends to a list and
    # the loop below looks every 0.2 s.
    stopping: list[int] = []
    previous = {s: signal.signal(s, lambda signum, _frame: stopping.append(signum))
                for s in (signal.SIGTERM, signal.SIGINT)}
    try:
        try:  # opening the bus: one line naming it, not a traceback
            sim = SimulatedDrives((args.interface, args.channel), nodes, positions=positions,
                                  heartbeat_ms=args.heartbeat_ms, step_limit=args.step_limit,
                                  sync_loss_periods=args.sync_loss_periods or None,
                                  rpdo_loss_syncs=args.rpdo_loss_syncs or None,
                                  control_base=args.control)
            sim.__enter__()
        except Exception as exc:  # python-can raises many kinds
            if not _is_bus_error(exc):
                raise
            why = " ".join(str(exc).split()) or type(exc).__name__
            print(f"moldclean drives-sim: error: cannot open the bus {args.interface}:"
                  f"{args.channel}: {why}", file=sys.stderr)
            return EXIT_BUS
        with sim:  # entered above; leaving closes it
            control = "" if args.control is None else f", control 0x{args.control:08X}"
            sched = ""
            if args.sched_fifo is not None:
                sched = f", scheduling {thread_fifo(SIM_THREAD, args.sched_fifo)}"
            print(f"drives-sim: nodes {list(nodes)} on {args.interface}:{args.channel}"
                  f"{control}{sched}", file=sys.stderr, flush=True)
            while not stopping:
                time.sleep(0.2)
                if sim.error is not None:
                    print(f"drives-sim: {sim.error!r}", file=sys.stderr)
                    return 1
        if args.trace:
            n = sim.write_trace(args.trace)
            print(f"drives-sim: {n} SYNC rows written to {args.trace} (tx retries "
                  f"{sim.tx_retries}, tx dropped {sim.tx_dropped})", file=sys.stderr, flush=True)
        return 0
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


if __name__ == "__main__":
    raise SystemExit(main())
