"""The ONE place that maps the error trees to HTTP.

Every error body is ``{"error": <stable code>, "detail": <one line>, "field": <dotted path>?}``
(plus ``problems`` for validation, ``verification`` — layer, t_s, axis, quantity, value, limit —
for a failed verification, and ``fault`` for drive faults).

==========================================  ======  ==========================
error                                        status  code
==========================================  ======  ==========================
request body / query / path validation       422     ``validation_error``
planning InvalidRequest                      422     ``invalid_request``
planning InfeasiblePlan / VerificationFailed 422     ``infeasible_plan`` / ``verification_failed``
missing / wrong token                        401     ``unauthorized``
too many wrong tokens from one address       429     ``too_many_failures`` (``Retry-After``)
every operator session in use                429     ``too_many_sessions``
wrong role                                   403     ``forbidden``
session cookie without its CSRF header       403     ``csrf_refused``
unknown id / route                           404     ``not_found``
another job active                           409     ``busy``
drives not ready / not referenced / fault    409     ``not_ready``
command not valid in the job's state         409     ``invalid_state``
plan for another machine, bad start layer    409     ``plan_mismatch``
drive / bus fault (decoded EMCY)             503     ``drive_fault`` / ``bus_error`` / ``drive_timeout``
planner worker process died (restarted)      503     ``planner_unavailable`` (``Retry-After``)
body larger than the limit                   413     ``payload_too_large``
data directory cannot be written (full disk) 507     ``insufficient_storage``
anything else                                500     ``internal_error``
==========================================  ======  ==========================
"""
from __future__ import annotations

import logging
from concurrent.futures import BrokenExecutor
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException

from drivers.errors import BusError, DriveError, DriveFault, DriveTimeout, StreamRefused

from ..auth.tokens import AuthError, TooManyFailures
from ..config.validation import problems
from ..hardware.motion import fault_json
from ..jobs.errors import Busy, JobError, MotionFailed, NotFound
from ..planning.errors import InfeasiblePlan, InvalidRequest, PlanningError, VerificationFailed
from ..storage.writes import StorageFull
from .responses import ErrorBody

log = logging.getLogger("moldclean.api")

_HTTP_CODES = {400: "bad_request", 404: "not_found", 405: "method_not_allowed",
               406: "not_acceptable", 413: "payload_too_large", 415: "unsupported_media_type"}

#: what each error status means, for the OpenAPI document (the table above in one line each)
STATUS_MEANING = {
    400: "the request body is not JSON, or its Content-Length is invalid",
    401: "missing or wrong token (or no session)",
    403: "role not allowed, or a session cookie without its CSRF header",
    404: "no such plan or job",
    409: "busy, not ready, not allowed in the job's state, or a plan for another machine",
    413: "request body larger than the limit",
    422: "invalid request (field and rule), infeasible plan or failed verification",
    429: "too many wrong tokens from this address lately (Retry-After), or every operator "
         "session in use",
    500: "internal error",
    503: "drive or bus fault (decoded EMCY), or the planner worker restarted (Retry-After)",
    507: "the data directory cannot be written (full disk, I/O error): nothing new is made",
}

ERROR_BODY_REF = f"#/components/schemas/{ErrorBody.__name__}"


def error_responses(*statuses: int, not_json: bool = False,
                    **meanings: str) -> dict[int | str, dict[str, Any]]:
    """``responses=`` of a route: the error body for each status it can answer (and 500); a
    keyword ``s409="…"`` says what that status means on this route. ``not_json``: the route
    answers CSV, SVG, text or events, so the JSON error body is named by reference (FastAPI
    would file a ``model`` under the route's own media type)."""
    body = ({"content": {"application/json": {"schema": {"$ref": ERROR_BODY_REF}}}}
            if not_json else {"model": ErrorBody})
    if 401 in statuses:  # where a token is checked, a guesser's address may be refused
        statuses = (*statuses, 429)
    return {status: {**body, "description": meanings.get(f"s{status}", STATUS_MEANING[status])}
            for status in sorted({*statuses, 500})}


def error_body(code: str, detail: str, field: str | None = None, **extra: Any) -> dict:
    body: dict[str, Any] = {"error": code, "detail": detail}
    if field:
        body["field"] = field
    body.update(extra)
    return body


def http_for(exc: BaseException) -> tuple[int, dict]:
    """Status and body for any exception of our trees (usable outside a request too)."""
    if isinstance(exc, AuthError):
        return exc.status, error_body(exc.code, exc.message)
    if isinstance(exc, PlanningError):
        if isinstance(exc, VerificationFailed):  # with where and what broke the limit
            return 422, error_body("verification_failed", exc.message, exc.field, verification={
                "layer": exc.layer, "t_s": exc.t_s, "axis": exc.axis, "quantity": exc.quantity,
                "value": exc.value, "limit": exc.limit})
        elif isinstance(exc, InfeasiblePlan):
            code = "infeasible_plan"
        elif isinstance(exc, InvalidRequest):
            code = "invalid_request"
        else:
            code = "planning_error"
        return 422, error_body(code, exc.message, exc.field)
    if isinstance(exc, MotionFailed):
        return 503, error_body(exc.code, exc.message, fault=exc.detail or None)
    if isinstance(exc, JobError):
        status = 404 if isinstance(exc, NotFound) else 409
        return status, error_body(exc.code, exc.message, exc.field)
    if isinstance(exc, StreamRefused):
        return 409, error_body("stream_refused", str(exc), exc.axis)
    if isinstance(exc, DriveFault):
        return 503, error_body("drive_fault", str(exc), fault=fault_json(exc.fault))
    if isinstance(exc, DriveTimeout):
        return 503, error_body("drive_timeout", str(exc), observed=exc.observed,
                               node_id=exc.node_id)
    if isinstance(exc, BusError):
        return 503, error_body("bus_error", str(exc))
    if isinstance(exc, DriveError):
        return 503, error_body("drive_error", str(exc))
    if isinstance(exc, StorageFull):
        return 507, error_body("insufficient_storage", str(exc))
    if isinstance(exc, BrokenExecutor):  # the planner's worker process died; a new one starts
        return 503, error_body("planner_unavailable", str(exc))
    return 500, error_body("internal_error", "internal error; see the service log")


_SOURCES = ("body", "query", "path", "header", "cookie")


def _validation_response(exc: RequestValidationError) -> JSONResponse:
    errors = []
    for err in exc.errors():
        loc = list(err.get("loc", ()))
        if loc and loc[0] in _SOURCES:  # "query.limit" → "limit": the name the client sent
            loc = loc[1:]
        errors.append({**err, "loc": tuple(loc)})
    found = problems(errors)
    first = found[0] if found else None
    body = error_body("validation_error", str(first) if first else "invalid request",
                      first.field if first else None,
                      problems=[{"field": p.field, "rule": p.rule} for p in found])
    return JSONResponse(body, status_code=422)


def install_error_handlers(app: FastAPI) -> None:
    # Starlette types every handler as taking Exception; each is registered for one class
    async def on_validation(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, RequestValidationError)
        return _validation_response(exc)

    async def on_http(_: Request, exc: Exception) -> JSONResponse:
        assert isinstance(exc, StarletteHTTPException)
        code = _HTTP_CODES.get(exc.status_code, f"http_{exc.status_code}")
        detail = exc.detail if isinstance(exc.detail, str) else str(exc.detail)
        return JSONResponse(error_body(code, detail), status_code=exc.status_code,
                            headers=getattr(exc, "headers", None))

    async def on_ours(_: Request, exc: Exception) -> JSONResponse:
        status, body = http_for(exc)
        headers = ({"WWW-Authenticate": "Bearer"} if status == 401 else
                   {"Retry-After": str(exc.retry_after_s)} if isinstance(exc, TooManyFailures) else
                   {"Retry-After": "1"} if body["error"] == "planner_unavailable" else None)
        if status >= 500:
            log.warning("%s: %s", body["error"], body["detail"])
        return JSONResponse(body, status_code=status, headers=headers)

    async def on_any(_: Request, exc: Exception) -> JSONResponse:
        log.exception("unhandled error")
        return JSONResponse(error_body("internal_error", "internal error; see the service log"),
                            status_code=500)

    app.add_exception_handler(RequestValidationError, on_validation)
    app.add_exception_handler(StarletteHTTPException, on_http)
    for tree in (AuthError, PlanningError, JobError, DriveError, StorageFull, BrokenExecutor):
        app.add_exception_handler(tree, on_ours)
    app.add_exception_handler(Exception, on_any)


__all__ = ["Busy", "STATUS_MEANING", "error_body", "error_responses", "http_for",
           "install_error_handlers"]
