"""``/session``: the console's sign-in (token in the body → HttpOnly cookie + CSRF token).

The design and its reasons are in ``app.auth.sessions`` and docs/service.md (Security).
"""
from __future__ import annotations

from fastapi import APIRouter, Depends, Request, Response
from pydantic import BaseModel, ConfigDict, Field

from ..auth.sessions import COOKIE, SESSION_TTL_S, Session
from ..auth.tokens import Principal
from .deps import checked_token, sessions_of, viewer
from .errors import error_responses
from .responses import SessionInfo

router = APIRouter(tags=["session"])
NO_SESSION = "wrong token or no session"


class SignIn(BaseModel):
    model_config = ConfigDict(extra="forbid")

    token: str = Field(min_length=1, max_length=512, description="the viewer or operator token")


def _body(s: Session) -> dict:
    p = s.principal
    return {"role": p.role.label, "name": p.name, "csrf_token": s.csrf,
            "expires_at": s.expires_at}


@router.post("/session", response_model=SessionInfo, response_model_exclude_unset=True,
             responses=error_responses(400, 401, 413, 422, s401=NO_SESSION),
             summary="sign in: sets the session cookie")
def sign_in(body: SignIn, request: Request, response: Response) -> dict:
    """Answers the role and the CSRF token to send as ``X-CSRF-Token`` with every POST and
    DELETE that uses the cookie. The token itself is never stored, logged or echoed."""
    sid, s = checked_token(request, lambda: sessions_of(request).sign_in(body.token))
    response.set_cookie(COOKIE, sid, max_age=int(SESSION_TTL_S), path="/", httponly=True,
                        samesite="strict", secure=request.url.scheme == "https")
    return _body(s)


@router.get("/session", response_model=SessionInfo, response_model_exclude_unset=True,
            responses=error_responses(401, 403, s401=NO_SESSION),
            summary="the current session (role, CSRF token)")
def current(request: Request, _: Principal = Depends(viewer)) -> dict:
    """Lets a reloaded page pick up its session: 401 when there is none."""
    return _body(sessions_of(request).lookup(request.cookies.get(COOKIE)))


@router.delete("/session", status_code=204,
               responses=error_responses(401, 403, s401=NO_SESSION,
                                         s403="missing or wrong X-CSRF-Token"),
               summary="sign out")
def sign_out(request: Request, _: Principal = Depends(viewer)) -> Response:
    sessions_of(request).sign_out(request.cookies.get(COOKIE))
    response = Response(status_code=204)
    response.delete_cookie(COOKIE, path="/", httponly=True, samesite="strict")
    return response
