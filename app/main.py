"""The FastAPI application factory and ``moldclean serve``.

``create_app(settings, data_dir)`` builds the app; nothing is opened at import time or in the
factory. The lifespan owns everything with a life cycle — storage, the tokens, the bus with the
drives (and the embedded simulated drives), the job runner thread — opened by the one
composition root :func:`app.service.composition.open_service` and closed on shutdown. Exactly one
uvicorn worker: only one process may own the CAN bus.
"""
from __future__ import annotations

import contextlib
import logging
import os
import sys
from collections.abc import AsyncIterator
from pathlib import Path

from fastapi import FastAPI
from fastapi.middleware.gzip import GZipMiddleware

from . import __version__

log = logging.getLogger("moldclean")

DATA_DIR_ENV = "MOLDCLEAN_DATA_DIR"
API_PREFIX = "/api/v1"


def allowed_hosts(configured: list[str] | None, bind_host: str | None) -> frozenset[str] | None:
    """The Host names the service answers: the configured ones; unset, this machine's own when
    it listens on the loopback only; None (any) otherwise, or when not listening (tests)."""
    from .api.headers import LOOPBACK

    if configured:
        return frozenset(h.strip().lower().strip("[]") for h in configured)
    if bind_host is not None and bind_host.strip("[]") in LOOPBACK:
        return LOOPBACK
    return None


def resolve_data_dir(data_dir: str | os.PathLike | None, settings=None) -> Path:
    """``--data-dir`` > ``MOLDCLEAN_DATA_DIR`` > ``[service] data_dir`` > ~/.local/share/moldclean."""
    chosen = data_dir or os.environ.get(DATA_DIR_ENV) or (
        settings.service.data_dir if settings is not None else None)
    if not chosen:
        base = os.environ.get("XDG_DATA_HOME") or Path.home() / ".local" / "share"
        chosen = Path(base) / "moldclean"
    return Path(chosen).expanduser().resolve()


def create_app(settings=None, data_dir: str | os.PathLike | None = None,
               fresh_start: bool = False, bind_host: str | None = None,
               tokens=None) -> FastAPI:
    """The service. ``settings`` is a validated MachineSettings (None → embedded default).
    ``fresh_start``: a missing/empty/corrupt database beside existing plans is moved aside
    (``<data>/aside-<time>/``) instead of refusing to start
    (``app.storage.datadir.check_data_dir``). ``bind_host``: the address it listens on
    (``serve``); a loopback one limits the Host names answered to this machine's own unless
    ``[service] allowed_hosts`` names them. ``tokens``: the TokenStore ``serve`` already
    resolved (None: the lifespan resolves them from the environment, the config and the data
    directory)."""
    from .api import (
        alarms,
        console,
        coverage,
        drives,
        health,
        jobs,
        jog,
        machine,
        placement,
        plans,
        production,
        recipes,
        session,
        views,
    )
    from .api.errors import install_error_handlers
    from .api.headers import AnswerHeaders
    from .api.limits import BodySizeLimit
    from .config.settings import load_settings
    from .service.composition import open_service

    if settings is None:
        settings = load_settings(None)
    root = resolve_data_dir(data_dir, settings)

    @contextlib.asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        with contextlib.ExitStack() as stack:
            app.state.ctx = open_service(settings, stack, data_dir=root,
                                         fresh_start=fresh_start, tokens=tokens)
            try:
                yield
            finally:
                app.state.ctx.broker.close()

    docs = settings.service.api_docs
    app = FastAPI(
        title="moldclean", version=__version__, lifespan=lifespan,
        docs_url="/docs" if docs else None, redoc_url=None,
        description="Mold-cleaning gantry: plans, jobs, drives. Every error is JSON "
                    "`{error, detail, field?}` with a stable code. Bearer tokens: viewer "
                    "(GET) and operator (everything).")
    install_error_handlers(app)
    app.add_middleware(BodySizeLimit, max_bytes=settings.service.max_body_bytes,
                       timeout_s=settings.service.header_timeout_s)
    # JSON, SVG, the console's assets: compressed for a client that accepts it; the event
    # stream is never buffered (Starlette excludes text/event-stream)
    app.add_middleware(GZipMiddleware, minimum_size=1024, compresslevel=6)
    app.add_middleware(AnswerHeaders, hosts=allowed_hosts(settings.service.allowed_hosts,
                                                          bind_host))
    app.include_router(health.router)
    for r in (plans.router, coverage.router, recipes.router, jobs.router, drives.router,
              machine.router, production.router, placement.router, jog.router, session.router,
              views.router, alarms.router):
        app.include_router(r, prefix=API_PREFIX)
    app.include_router(console.router)  # the operator console at / (app/console/static)
    return app


def serve(machine: str | None = None, data_dir: str | None = None,
          host: str | None = "127.0.0.1", port: int | None = 8000,
          fresh_start: bool = False) -> int:
    """Run the service with uvicorn, exactly one worker. Returns the exit code: 0 after a
    graceful shutdown (also on SIGTERM / SIGINT), 1 if the service did not start, 2 for an
    invalid machine config or an unusable data directory (one line naming the path)."""
    from .auth.tokens import TokenConfigError, load_tokens
    from .config.settings import SettingsError, load_settings
    from .storage.database import Storage, StorageError

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        settings = load_settings(machine)
    except SettingsError as exc:
        print(f"moldclean: error: invalid machine config: {exc}", file=sys.stderr)
        return 2
    try:  # before uvicorn: a refusal is one line, not a lifespan traceback
        where = resolve_data_dir(data_dir, settings)
        Storage.in_dir(where, fresh_start).close()
        tokens = load_tokens(where, config_operator=settings.service.operator_token,
                             config_viewer=settings.service.viewer_token)
    except (StorageError, TokenConfigError) as exc:
        print(f"moldclean: error: {exc}", file=sys.stderr)
        return 2
    bind = host or settings.service.host
    app = create_app(settings, where, bind_host=bind, tokens=tokens)  # resolved once, here
    started = run_server(app, bind, port or settings.service.port, settings=settings)
    return 0 if started else 1


def run_server(app: FastAPI, host: str, port: int, log_level: str = "info",
               settings=None) -> bool:
    """Serve ``app`` with one uvicorn worker until SIGTERM or SIGINT, then shut down gracefully
    (the lifespan stops a running job along the path as ``interrupted`` and closes everything).
    Returns whether the server had started.

    uvicorn (>= 0.29) handles both signals itself and, after its graceful shutdown, restores the
    previous handlers and raises the signal again, "to trigger the expected behaviour": with the
    default handlers that is death by SIGTERM (exit −15) or a KeyboardInterrupt. Here the
    previous handlers are ours: a signal *before* uvicorn listens asks the server to exit, the
    re-raised one after the shutdown is a no-op, so a requested stop is a clean exit 0.
    """
    import signal
    import threading

    import uvicorn

    class Server(uvicorn.Server):
        async def shutdown(self, sockets=None) -> None:
            # uvicorn waits for every open response before the lifespan shutdown, and an event
            # stream ends only when its job settles: end the streams first, so the lifespan
            # can stop a running job now (along the path, `interrupted`), not after it.
            ctx = getattr(app.state, "ctx", None)
            if ctx is not None:
                ctx.broker.close()
            await super().shutdown(sockets)

    from .config.settings import load_settings
    from .service.http_guard import guarded_protocol, raise_file_limit

    svc = (settings or load_settings(None)).service
    raise_file_limit()
    app.state.listen = {"host": host, "port": port}  # GET /machine shows what is used
    config = uvicorn.Config(app, host=host, port=port, workers=1, log_level=log_level,
                            access_log=False, lifespan="on", timeout_keep_alive=5,
                            http=guarded_protocol(svc.header_timeout_s, svc.max_connections))
    server = Server(config)

    def on_signal(sig: int, _frame) -> None:
        if server.should_exit and sig == signal.SIGINT:
            server.force_exit = True  # a second Ctrl-C, as uvicorn does
        server.should_exit = True

    if threading.current_thread() is not threading.main_thread():
        server.run()  # uvicorn installs no handlers off the main thread either
        return server.started
    handled = (signal.SIGINT, signal.SIGTERM)
    previous = {sig: signal.signal(sig, on_signal) for sig in handled}
    try:
        server.run()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    return server.started
