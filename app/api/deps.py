"""Request dependencies: the service context, authentication by role, and the audit log."""
from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

from fastapi import Depends, Request
from fastapi.security import HTTPBearer

from ..auth.sessions import COOKIE, CSRF_HEADER, SessionStore
from ..auth.sessions import FILE as SESSIONS_FILE
from ..auth.tokens import InvalidToken, Principal, Role, TokenStore
from ..service.composition import Service
from .errors import http_for

T = TypeVar("T")
log = logging.getLogger("moldclean.auth")

# Declares the scheme in OpenAPI; the header itself is checked by TokenStore (401 details).
_bearer = HTTPBearer(auto_error=False, description="Bearer token (role viewer or operator)")


#: what the lifespan opened (``app.state.ctx``): the composition root's :class:`Service`
Context = Service


def get_ctx(request: Request) -> Context:
    return request.app.state.ctx


_sessions_lock = threading.Lock()


def sessions_of(request: Request) -> SessionStore:
    """The console's session store of this service, opened on first use
    (``<data_dir>/sessions.json``); a new one when the lifespan opened a new context."""
    ctx = request.app.state.ctx
    with _sessions_lock:
        held = getattr(request.app.state, "console_sessions", None)
        if held is None or held[0] is not ctx:
            held = (ctx, SessionStore(ctx.tokens, Path(ctx.data_dir) / SESSIONS_FILE))
            request.app.state.console_sessions = held
        return held[1]


SAFE_METHODS = frozenset({"GET", "HEAD", "OPTIONS"})


def checked_token(request: Request, check: Callable[[], T]) -> T:
    """``check()`` (a token's check) unless the client's address has given too many wrong
    tokens lately (429); a wrong one is counted, and reported — logged and audited — at most
    once a minute per address (``app.auth.throttle``)."""
    ctx = request.app.state.ctx
    address = request.client.host if request.client else "unknown"
    ctx.throttle.check(address)
    try:
        return check()
    except InvalidToken:
        n = ctx.throttle.failed(address)
        if n:
            log.warning("%d wrong token(s) from %s", n, address)
            ctx.storage.audit("unknown", "none", "auth.failed", address, {"failures": n},
                              "refused:unauthorized", f"{n} wrong token(s) since the last report")
        raise


def _principal(request: Request, role: Role) -> Principal:
    """A bearer token when the request has ``Authorization``; else the console's session
    cookie, and for a state-changing method also its CSRF header (``app.auth.sessions``)."""
    ctx = request.app.state.ctx
    tokens: TokenStore = ctx.tokens
    auth = request.headers.get("authorization")
    sid = request.cookies.get(COOKIE)
    if auth or not sid:
        who = checked_token(request, lambda: tokens.authenticate(auth))
    else:
        sessions = sessions_of(request)
        s = sessions.lookup(sid)
        if request.method not in SAFE_METHODS:
            sessions.check_csrf(s, request.headers.get(CSRF_HEADER))
        who = s.principal
    tokens.require(who, role)
    return who


def viewer(request: Request, _: Any = Depends(_bearer)) -> Principal:
    return _principal(request, Role.VIEWER)


def operator(request: Request, _: Any = Depends(_bearer)) -> Principal:
    return _principal(request, Role.OPERATOR)


def audited(ctx: Context, who: Principal, action: str, target: str, params: dict | None,
            fn: Callable[[], T]) -> T:
    """Run a motion command and record who asked, what, and the result (ok or error code)."""
    try:
        result = fn()
    except Exception as exc:  # recorded, then mapped to HTTP by the error handlers
        _, body = http_for(exc)
        ctx.storage.audit(who.name, who.role.label, action, target, params,
                          f"refused:{body['error']}", body["detail"])
        raise
    ctx.storage.audit(who.name, who.role.label, action, target, params, "ok")
    return result
