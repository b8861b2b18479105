"""``moldclean run PLAN_DIR --machine MACHINE.toml``: the same JobRunner as the service, in the
foreground, with a progress bar on stderr.

Commissions and enables the drives, homes unreferenced axes, makes the limit-checked connecting
move from the actual position, streams every planned cycle. Ctrl-C = controlled stop along the
path (a second Ctrl-C is ignored while the drives decelerate). Exit codes as ``app.cli``:
0 completed, 2 bad input, 3 refused/aborted, 4 drive or bus fault (reason on stderr).
"""
from __future__ import annotations

import signal
import sys
import threading
import time
from pathlib import Path

EXIT_OK, EXIT_ERROR, EXIT_INVALID, EXIT_REFUSED, EXIT_FAULT = 0, 1, 2, 3, 4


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


def run_plan_dir(plan_dir: str, machine_path: str | None) -> int:
    from drivers.errors import DriveError

    from ..hardware import Hardware
    from ..planfiles import PlanFileError
    from ..settings import SettingsError, load_settings
    from ..storage import Storage
    from .events import EventBroker
    from .library import PlanLibrary
    from .runner import JobRunner
    from .states import JobState

    def fail(code: int, message: str) -> int:
        print(f"moldclean: error: {message}", file=sys.stderr)
        return code

    try:
        settings = load_settings(machine_path)
    except SettingsError as exc:
        return fail(EXIT_INVALID, str(exc))
    machine = settings.to_machine()
    storage = Storage(None)
    broker = EventBroker()
    broker.add_callback(ProgressBar())
    library = PlanLibrary(storage, Path(plan_dir).parent, machine, settings.config_hash())
    try:
        plan_id = library.add_dir(plan_dir)
    except PlanFileError as exc:
        return fail(EXIT_INVALID, str(exc))
    stored_hash = storage.get_plan(plan_id)["machine_hash"]
    if stored_hash and stored_hash != settings.config_hash():
        return fail(EXIT_INVALID, f"{plan_dir} was planned for machine config {stored_hash}, "
                                  f"{machine_path or 'the embedded default'} is "
                                  f"{settings.config_hash()}: plan it again")
    if not stored_hash:  # plan written without a hash: trust the operator's pairing
        library.machine_hash = ""
    hardware = Hardware(settings)
    runner = None
    stop = threading.Event()
    try:
        try:
            hardware.open()
            hardware.ensure_commissioned()
        except DriveError as exc:
            return fail(EXIT_FAULT, f"drives not ready: {exc}")
        runner = JobRunner(storage, broker, hardware, machine, library, auto_home=True)
        try:
            job = runner.start(plan_id, None, "cli")
        except Exception as exc:
            return fail(EXIT_REFUSED, str(exc))
        job_id = job["id"]

        def on_sigint(signum, frame):
            if not stop.is_set():
                stop.set()
                print("\nmoldclean: stopping along the path (controlled stop)…", file=sys.stderr)
                try:
                    runner.abort(job_id, "cli", "Ctrl-C")
                except Exception as exc:  # e.g. already finishing
                    print(f"moldclean: {exc}", file=sys.stderr)

        old = signal.signal(signal.SIGINT, on_sigint)
        try:
            while runner.active_job() is not None:
                time.sleep(0.1)
        finally:
            signal.signal(signal.SIGINT, old)
        row = storage.get_job(job_id)
        state = JobState(row["state"])
        if state == JobState.COMPLETED:
            print(f"moldclean: completed {row['last_completed_layer'] + 1} layers", file=sys.stderr)
            return EXIT_OK
        if state == JobState.ABORTED:
            return fail(EXIT_REFUSED, f"stopped: {row['reason']}")
        return fail(EXIT_FAULT, f"{state.value}: {row['reason']}")
    finally:
        if runner is not None:
            runner.close()
        hardware.close()
        storage.close()
