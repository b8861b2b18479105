"""Request dependencies: the service context, authentication by role, and the audit log."""
from __future__ import annotations

from typing import Any, Callable, TypeVar

from fastapi import Depends, Request
from fastapi.security import HTTPBearer

from ..auth import Principal, Role, TokenStore
from ..service import Service
from .errors import http_for

T = TypeVar("T")

# Declares the scheme in OpenAPI; the header itself is checked by TokenStore (401 details).
_bearer = HTTPBearer(auto_error=False, description="Bearer token (role viewer or operator)")


#: what the lifespan opened (``app.state.ctx``): the composition root's :class:`Service`
Context = Service


def get_ctx(request: Request) -> Context:
    return request.app.state.ctx


def _principal(request: Request, role: Role) -> Principal:
    tokens: TokenStore = request.app.state.ctx.tokens
    who = tokens.authenticate(request.headers.get("authorization"))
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
