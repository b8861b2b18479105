"""``moldclean run PLAN_DIR [--machine MACHINE.toml]``: a plan directory to the drives.

Opens exactly what the service opens (:func:`app.service.composition.open_service`, storage in
memory) and runs the same :class:`~app.jobs.runner.JobRunner`: commission and enable the drives,
home the unreferenced axes, the limit-checked connecting move from the actual position, then every
planned cycle. A progress line on stderr. Ctrl-C = controlled stop along the path (a second
Ctrl-C is ignored while the drives decelerate); exit codes from :mod:`app.cli.exits`.
"""
from __future__ import annotations

import argparse
import contextlib
import signal
import sys
import threading
import time
from pathlib import Path

from ..jobs.states import CAUSE_DRIVE
from .exits import CAUSE_EXIT, Exit, fail


def add_parser(sub) -> None:
    p = sub.add_parser("run", help="stream a planned job to the drives")
    p.add_argument("plan_dir", metavar="PLAN_DIR")
    p.add_argument("--machine", metavar="MACHINE.toml", default=None,
                   help="machine config the plan was made for (default: the embedded default)")
    p.set_defaults(func=run)


class ProgressBar:
    """One status line on stderr, redrawn at most 5 times per second."""

    def __init__(self, stream=sys.stderr, width: int = 30) -> None:
        self.stream, self.width = stream, width
        self._last = 0.0
        self.tty = stream.isatty()

    def __call__(self, ev) -> None:
        if ev.type == "progress":
            now = time.monotonic()
            if now - self._last < 0.2:
                return
            self._last = now
            d = ev.data
            filled = int(self.width * min(max(d["percent"], 0.0), 100.0) / 100)
            line = (f"[{'#' * filled}{'.' * (self.width - filled)}] {d['percent']:6.2f} % "
                    f"layer {d['layer']} cycle {d['cycle']}/{d['n_cycles']} "
                    f"ETA {d['eta_s']:7.1f} s  {d['stream_state']}")
            self.stream.write(("\r" + line) if self.tty else line + "\n")
        elif ev.type in ("state", "layer_done", "fault"):
            if self.tty:
                self.stream.write("\n")
            text = {"state": lambda d: f"job {d['state']}: {d['reason']}",
                    "layer_done": lambda d: f"layer {d['layer']} done",
                    "fault": lambda d: f"fault: {d['message']}"}[ev.type](ev.data)
            self.stream.write(f"moldclean: {text}\n")
        self.stream.flush()


def run(args: argparse.Namespace) -> int:
    from drivers.errors import DriveError

    from ..config.settings import SettingsError, load_settings
    from ..jobs.errors import JobError
    from ..planning.errors import PlanningError
    from ..service.composition import open_service
    from ..storage.planfiles import PlanFileError

    try:
        settings = load_settings(args.machine)
    except SettingsError as exc:
        return fail(Exit.INVALID, str(exc))
    plan_dir = Path(args.plan_dir)
    with contextlib.ExitStack() as stack:
        svc = open_service(settings, stack, data_dir=None, plans_dir=plan_dir.parent,
                           planner=False, auto_home=True)
        try:
            plan_id = svc.library.add_dir(plan_dir)
        except PlanFileError as exc:
            return fail(Exit.INVALID, str(exc))
        stored = svc.storage.get_plan(plan_id)
        assert stored is not None  # add_dir has just registered it
        stored_hash = stored["machine_hash"]
        if stored_hash != svc.library.machine_hash:
            return fail(Exit.INVALID, f"{plan_dir} was planned for machine config "
                                      f"{stored_hash}, {args.machine or 'the embedded default'}"
                                      f" is {svc.library.machine_hash}: plan it again")
        svc.broker.add_callback(ProgressBar())
        try:
            svc.hardware.ensure_commissioned()
        except DriveError as exc:
            return fail(Exit.FAULT, f"drives not ready: {exc}")
        try:
            job_id = svc.runner.start(plan_id, None, "cli")["id"]
        except PlanningError as exc:
            return fail(Exit.INFEASIBLE, str(exc))
        except JobError as exc:
            return fail(Exit.FAULT if exc.code == "not_ready" else Exit.INVALID, str(exc))
        return _follow(svc, job_id)


def _follow(svc, job_id: str) -> int:
    """Wait for the job to end (Ctrl-C: controlled stop) and map its end to the exit code."""
    from ..jobs.states import JobState

    stopping = threading.Event()

    def on_sigint(signum, frame):
        if stopping.is_set():
            return
        stopping.set()
        print("\nmoldclean: stopping along the path (controlled stop)…", file=sys.stderr)
        try:
            svc.runner.abort(job_id, "cli", "Ctrl-C")
        except Exception as exc:  # e.g. already finishing
            print(f"moldclean: {exc}", file=sys.stderr)

    in_main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, on_sigint) if in_main else None
    try:
        svc.runner.wait_idle()
    finally:
        if in_main:
            signal.signal(signal.SIGINT, old)
    row = svc.storage.get_job(job_id)
    state = JobState(row["state"])
    if state == JobState.COMPLETED:
        print(f"moldclean: completed {row['last_completed_layer'] + 1} layers", file=sys.stderr)
        return Exit.OK
    if state == JobState.ABORTED:
        return fail(Exit.ERROR, f"stopped: {row['reason']}")
    cause = (row.get("stats") or {}).get("cause", CAUSE_DRIVE)
    return fail(CAUSE_EXIT.get(cause, Exit.ERROR), f"{state.value}: {row['reason']}")
