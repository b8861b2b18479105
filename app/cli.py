"""``moldclean`` command line: plan, run, drives-sim, serve.

Exit codes: 0 success; 2 invalid input (a bad field, named with its rule); 3 a valid request this
machine cannot execute (brush cannot reach, limits, workspace, verification); 4 a drive or bus
fault while running; 1 anything else. Errors are one line on stderr.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

EXIT_OK, EXIT_ERROR, EXIT_INVALID, EXIT_INFEASIBLE, EXIT_FAULT = 0, 1, 2, 3, 4


def _fail(code: int, message: str) -> int:
    print(f"moldclean: error: {message}", file=sys.stderr)
    return code


def cmd_plan(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from .planning.errors import InfeasiblePlan, InvalidRequest
    from .schemas import PlanRequest
    from .settings import SettingsError, load_settings
    from .validation import first_problem

    try:
        settings = load_settings(args.machine)
    except SettingsError as exc:
        return _fail(EXIT_INVALID, str(exc))
    try:
        body = json.loads(Path(args.request).read_text())
    except OSError as exc:
        return _fail(EXIT_INVALID, f"{args.request}: cannot read request ({exc.strerror})")
    except ValueError as exc:
        return _fail(EXIT_INVALID, f"{args.request}: not valid JSON ({exc})")
    try:
        request = PlanRequest.model_validate(body)
    except ValidationError as exc:
        return _fail(EXIT_INVALID, str(first_problem(exc)))
    from .planning.plan import make_plan
    from .planfiles import save_plan

    try:
        plan = make_plan(request.to_job(), settings.to_machine())
    except InvalidRequest as exc:
        return _fail(EXIT_INVALID, str(exc))
    except InfeasiblePlan as exc:
        return _fail(EXIT_INFEASIBLE, str(exc))
    out = save_plan(plan, args.out, fmt=args.format, request=body,
                    config_hash=settings.config_hash())
    s = plan.summary
    print(f"planned {s['n_layers']} layers, {s['duration_s']:.2f} s, {s['n_cycles']} cycles "
          f"of {s['cycle_s'] * 1000:g} ms → {out}")
    return EXIT_OK


def cmd_run(args: argparse.Namespace) -> int:
    from .jobs.runner import run_plan_dir

    return run_plan_dir(args.plan_dir, args.machine)


def cmd_serve(args: argparse.Namespace) -> int:
    from .main import serve

    return serve(machine=args.machine, data_dir=args.data_dir, host=args.host, port=args.port)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="moldclean", description=__doc__.splitlines()[0])
    sub = p.add_subparsers(dest="command", required=True)

    pl = sub.add_parser("plan", help="plan a cleaning job and write it to a directory")
    pl.add_argument("request", metavar="REQUEST.json")
    pl.add_argument("--machine", metavar="MACHINE.toml", default=None,
                    help="machine config (default: the embedded simulator config)")
    pl.add_argument("--out", metavar="DIR", required=True)
    pl.add_argument("--format", choices=("csv", "npz"), default="csv",
                    help="trajectory file format (npz for big jobs)")
    pl.set_defaults(func=cmd_plan)

    rn = sub.add_parser("run", help="stream a planned job to the drives")
    rn.add_argument("plan_dir", metavar="PLAN_DIR")
    rn.add_argument("--machine", metavar="MACHINE.toml", default=None)
    rn.set_defaults(func=cmd_run)

    sub.add_parser("drives-sim", help="run four simulated CiA 402 drives on a CAN bus",
                   add_help=False)

    sv = sub.add_parser("serve", help="run the REST service (one process owns the bus)")
    sv.add_argument("--machine", metavar="FILE", default=None)
    sv.add_argument("--data-dir", metavar="DIR", default=None)
    sv.add_argument("--host", default=None)
    sv.add_argument("--port", type=int, default=None)
    sv.set_defaults(func=cmd_serve)
    __import__("app.cli_drives").cli_drives.add_drives_commands(sub)  # drives scan | check
    return p


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] == "drives-sim":
        from drivers.sim.cli import main as sim_main

        return sim_main(argv[1:])
    args = build_parser().parse_args(argv)
    try:
        return args.func(args)
    except KeyboardInterrupt:
        return _fail(EXIT_ERROR, "interrupted")


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
