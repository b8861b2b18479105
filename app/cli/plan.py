"""``moldclean plan REQUEST.json [--machine M.toml] --out DIR [--format csv|npz] [--force]``.

Validates the request and the output path before any work, plans on the machine, and writes
the plan directory atomically (``app.storage.planfiles``). ``--out`` never destroys what this tool
did not write: a plan directory is replaced as a whole, a new or empty directory is filled, and a
file or any other non-empty directory is refused unless ``--force``.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from .exits import Exit, fail

#: the largest request file read (the API takes 64 KiB by default)
MAX_REQUEST_BYTES = 16 * 2**20


def add_parser(sub) -> None:
    p = sub.add_parser("plan", help="plan a cleaning job and write it to a directory")
    p.add_argument("request", metavar="REQUEST.json")
    p.add_argument("--machine", metavar="MACHINE.toml", default=None,
                   help="machine config (default: the embedded simulator config)")
    p.add_argument("--out", metavar="DIR", required=True,
                   help="plan directory to write (a plan directory there is replaced)")
    p.add_argument("--format", choices=("csv", "npz"), default="csv",
                   help="trajectory file format (npz for big jobs)")
    p.add_argument("--force", action="store_true",
                   help="also write over a file, or into a non-empty directory that is not a "
                        "plan directory (only the plan's own files are replaced there)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from ..config.settings import SettingsError, load_settings
    from ..config.validation import first_problem
    from ..planning.budget import check_budget, estimate_work
    from ..planning.errors import InfeasiblePlan, InvalidRequest
    from ..planning.plan import make_plan
    from ..schemas import PlanRequest
    from ..storage.planfiles import PlanFileError, check_out, read_bounded, save_plan

    try:
        settings = load_settings(args.machine)
    except SettingsError as exc:
        return fail(Exit.INVALID, str(exc))
    try:
        Path(args.request).stat()  # a missing or unreadable path: said as before
        body = json.loads(read_bounded(Path(args.request), MAX_REQUEST_BYTES))
    except OSError as exc:
        return fail(Exit.INVALID, f"{args.request}: cannot read request ({exc.strerror})")
    except PlanFileError as exc:  # a device, a pipe, or far larger than any request
        return fail(Exit.INVALID, f"{exc}: not a request file")
    except ValueError as exc:
        return fail(Exit.INVALID, f"{args.request}: not valid JSON ({exc})")
    try:
        request = PlanRequest.model_validate(body)
        check_out(args.out, args.force)
    except ValidationError as exc:
        return fail(Exit.INVALID, str(first_problem(exc)))
    except PlanFileError as exc:
        return fail(Exit.INVALID, str(exc))
    machine, job = settings.to_machine(), request.to_job()
    try:
        # the service's work limits ([service] keys) bound the CLI's work too, before it starts
        check_budget(job, estimate_work(job, machine), settings.work_limits())
        plan = make_plan(job, machine)
    except InvalidRequest as exc:
        return fail(Exit.INVALID, str(exc))
    except InfeasiblePlan as exc:
        return fail(Exit.INFEASIBLE, str(exc))
    try:
        out = save_plan(plan, args.out, fmt=args.format, force=args.force, request=body,
                        config_hash=settings.config_hash())
    except PlanFileError as exc:
        return fail(Exit.INVALID, str(exc))
    except OSError as exc:
        return fail(Exit.ERROR, f"--out {args.out}: cannot write the plan "
                                f"({exc.strerror or exc})")
    s = plan.summary
    print(f"planned {s['n_layers']} layers, {s['duration_s']:.2f} s, {s['n_cycles']} cycles "
          f"of {s['cycle_s'] * 1000:g} ms → {out}")
    return Exit.OK
