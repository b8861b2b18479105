"""``moldclean`` command line: plan, run, drives-sim, drives scan|check, serve.

One module per command (``plan``, ``run``, ``drives``, ``serve``; ``drives-sim`` is the drive
layer's own simulator CLI, :mod:`drivers.sim.cli`), one exit-code table (:mod:`app.cli.exits`): 0 done,
2 invalid input, 3 infeasible, 4 drive or bus fault, 1 anything else. Errors are one line on
stderr; ``MOLDCLEAN_DEBUG=1`` adds the traceback of an internal error.
"""
from __future__ import annotations

import argparse
import os
import sys

from . import drives, plan, run, serve
from .exits import Exit, fail

__all__ = ["Exit", "build_parser", "main"]

DEBUG_ENV = "MOLDCLEAN_DEBUG"


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="moldclean", description="Mold-cleaning gantry: plan, run, simulate, serve.",
        epilog="exit codes: 0 done, 1 other error, 2 invalid input, 3 infeasible on this "
               "machine, 4 drive or bus fault")
    sub = p.add_subparsers(dest="command", required=True)
    plan.add_parser(sub)
    run.add_parser(sub)
    sub.add_parser("drives-sim", help="run simulated CiA 402 drives on a CAN bus "
                                      "(moldclean drives-sim --help)", add_help=False)
    drives.add_parser(sub)
    serve.add_parser(sub)
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "drives-sim":
        from drivers.sim.cli import main as sim_main

        return sim_main(argv[1:])
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse: --help → 0, a usage error → 2 (its own message)
        return int(exc.code or 0)
    try:
        return int(args.func(args))
    except BrokenPipeError:  # `moldclean plan … | head`: the reader left; nothing more to say
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())  # and no second error at exit's flush
        return Exit.OK
    except KeyboardInterrupt:
        return fail(Exit.ERROR, "interrupted")
    except Exception as exc:  # a defect of ours: one line, never reported as a drive fault
        if os.environ.get(DEBUG_ENV):
            raise
        return fail(Exit.ERROR, f"internal error: {type(exc).__name__}: {exc} "
                                f"(set {DEBUG_ENV}=1 for the traceback)")
