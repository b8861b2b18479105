"""The one composition root: what ``moldclean serve`` and ``moldclean run`` both run.

:func:`open_service` wires storage, events, the plan library, the hardware (the motion process
with the bus and, for the embedded default, the simulated drives) and the one job runner, and
registers every close on the caller's :class:`contextlib.ExitStack`, so whatever opened is
closed in reverse order, also when a later step fails. The service's lifespan and the CLI's
``run`` call it; neither wires anything of its own, so the CLI runs exactly the job code that
the service runs.
"""
from __future__ import annotations

import contextlib
import logging
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..auth.throttle import FailureThrottle

if TYPE_CHECKING:  # pragma: no cover
    from ..auth.tokens import TokenStore
    from ..config.settings import MachineSettings
    from ..hardware.motion import Hardware
    from ..jobs.events import EventBroker
    from ..jobs.library import PlanLibrary
    from ..jobs.runner import JobRunner
    from ..storage.database import Storage

log = logging.getLogger("moldclean")


@dataclass
class Service:
    """Everything the composition root opened; one per service process or CLI run.

    data_dir : the service's data directory (None for ``moldclean run``: storage in memory)
    tokens : the bearer tokens (None for ``moldclean run``, which has no HTTP side)
    planner : the planner worker pool (``app.service.planner_pool.PlannerPool``; None without
    ``planner``)
    """

    settings: MachineSettings
    machine: Any
    data_dir: Path | None
    storage: Storage
    tokens: TokenStore | None
    broker: EventBroker
    hardware: Hardware
    library: PlanLibrary
    runner: JobRunner
    started_at: float
    planner: Any = None
    #: wrong tokens by client address (app.auth.throttle): guessing is slow and reported
    throttle: FailureThrottle = field(default_factory=FailureThrottle)


def open_service(settings: MachineSettings, stack: contextlib.ExitStack, *,
                 data_dir: Path | None, plans_dir: Path | None = None,
                 planner: bool = True, auto_home: bool = False,
                 fresh_start: bool = False, tokens: TokenStore | None = None) -> Service:
    """Open the service's parts on ``stack`` and return them.

    ``data_dir`` given (the service): SQLite storage, the tokens and the plan directories
    under it; jobs left active by a previous process are marked interrupted. ``data_dir`` None
    (``moldclean run``): storage in memory, no tokens, plans registered from ``plans_dir``.
    ``planner``: plan in a worker process (the service) rather than not at all (``run``).
    ``auto_home``: the runner homes unreferenced axes before a job (``run``; the service
    homes only on request). Commissioning failures do not raise here: the hardware reports
    them as not ready (``Hardware.readiness``) until a reset. ``fresh_start``: a lost database
    beside existing plans is moved aside instead of refused (``app.storage.datadir``); the work
    limits, plan cache and retention come from ``[service]``. ``tokens``: already resolved by
    the caller (``serve`` checks them before the server starts); None resolves them here.
    """
    from ..hardware.motion import Hardware
    from ..jobs.events import EventBroker
    from ..jobs.library import PlanLibrary
    from ..jobs.runner import JobRunner
    from ..storage.database import Storage

    if data_dir is not None:
        from ..auth.tokens import load_tokens

        storage = Storage.in_dir(data_dir, fresh_start)  # makes the directory, 0700
        stack.callback(storage.close)
        if tokens is None:
            tokens = load_tokens(data_dir, config_operator=settings.service.operator_token,
                                 config_viewer=settings.service.viewer_token)
        if tokens.generated_file is not None:
            print(f"moldclean: operator token is in {tokens.generated_file} (mode 0600)",
                  file=sys.stderr)
        plans_dir = data_dir / "plans"
    else:
        storage = Storage(None)
        stack.callback(storage.close)
    broker = EventBroker()
    stack.callback(broker.close)
    machine = settings.to_machine()
    hardware = Hardware(settings)
    stack.callback(hardware.close)
    hardware.open()
    pool = None
    if planner:
        from .planner_pool import PlannerPool

        pool = PlannerPool(settings.service.planner_timeout_s,
                           settings.service.planner_memory_mb * 2**20)
        stack.callback(pool.close)
    svc = settings.service
    library = PlanLibrary(storage, plans_dir or Path.cwd(), machine, settings.config_hash(),
                          planner=pool, limits=settings.work_limits(),
                          cache_bytes=svc.plan_cache_mb * 2**20,
                          retention_s=svc.plan_retention_days * 86_400 if data_dir else 0.0,
                          budget_bytes=svc.max_plans_mb * 2**20 if data_dir else 0,
                          min_free_bytes=svc.min_free_mb * 2**20 if data_dir else 0)
    runner = JobRunner(storage, broker, hardware, machine, library, auto_home=auto_home,
                       jog_v=settings.jog_speeds())
    stack.callback(runner.close)
    if data_dir is not None:
        for job_id in runner.recover():
            log.warning("job %s was active when the service stopped: marked interrupted",
                        job_id)
        for plan_id in library.prune():
            log.info("plan %s is older than service.plan_retention_days: deleted", plan_id)
        for left in library.remove_partial():
            log.warning("removed %s: a plan being written when the service stopped", left)
    return Service(settings=settings, machine=machine, data_dir=data_dir, storage=storage,
                   tokens=tokens, broker=broker, hardware=hardware, library=library,
                   runner=runner, started_at=time.time(), planner=pool)
