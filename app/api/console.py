"""``/`` and ``/console/*``: the operator console's files (``app.console``), nothing else.

Only the files shipped in the package are served (a fixed table built at start, so no path from
a request ever reaches the file system). ``index.html`` carries a strict Content-Security-Policy:
scripts, styles, images and connections from this origin only, no inline script.
"""
from __future__ import annotations

import hashlib
import mimetypes

from fastapi import APIRouter, Request, Response

from ..console import STATIC

router = APIRouter(tags=["console"], include_in_schema=False)

CSP = ("default-src 'self'; script-src 'self'; style-src 'self'; img-src 'self' data:; "
       "connect-src 'self'; frame-ancestors 'none'; base-uri 'none'; form-action 'self'")
_TYPES = {".js": "text/javascript; charset=utf-8", ".css": "text/css; charset=utf-8",
          ".html": "text/html; charset=utf-8", ".svg": "image/svg+xml",
          ".txt": "text/plain; charset=utf-8", ".png": "image/png", ".woff2": "font/woff2"}


def _table() -> dict[str, tuple[bytes, str, str]]:
    """relative path → (bytes, media type, ETag) of every shipped file."""
    out = {}
    for f in sorted(STATIC.rglob("*")):
        if f.is_file():
            data = f.read_bytes()
            media = _TYPES.get(f.suffix) or mimetypes.guess_type(f.name)[0] or \
                "application/octet-stream"
            out[f.relative_to(STATIC).as_posix()] = (
                data, media, '"' + hashlib.sha256(data).hexdigest()[:20] + '"')
    return out


FILES = _table()


def _serve(request: Request, rel: str, extra: dict | None = None) -> Response:
    found = FILES.get(rel)
    if found is None:
        return Response(b'{"error":"not_found","detail":"no such console file"}',
                        status_code=404, media_type="application/json")
    data, media, etag = found
    headers = {"ETag": etag, "Cache-Control": "no-cache", "X-Content-Type-Options": "nosniff",
               **(extra or {})}
    if request.headers.get("if-none-match") == etag:
        return Response(status_code=304, headers=headers)
    return Response(data, media_type=media, headers=headers)


@router.api_route("/", methods=["GET", "HEAD"])
def index(request: Request) -> Response:
    return _serve(request, "index.html", {"Content-Security-Policy": CSP,
                                          "X-Frame-Options": "DENY",
                                          "Referrer-Policy": "no-referrer"})


@router.api_route("/console/{rel:path}", methods=["GET", "HEAD"])
def asset(rel: str, request: Request) -> Response:
    return _serve(request, rel)
