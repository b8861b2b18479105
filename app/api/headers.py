"""ASGI middleware: the headers every answer needs, and which host names the service answers.

* ``X-Content-Type-Options: nosniff`` on every answer: a browser never guesses a type.
* ``Cache-Control: no-store`` on the API's answers (``/api/…``, ``/healthz``, ``/metrics``) that
  set none: a plan, a job's state or a session's CSRF token is never kept by a browser or a
  proxy, and never shown stale.
* The preview (``…/preview.svg``) is an image that may be opened on its own: it gets a policy
  that lets nothing in it run or load (``default-src 'none'``; its inline style only).
* With ``hosts`` (a set of host names), a request whose ``Host`` is none of them is refused (400,
  JSON) before the app sees it: a page on another site that a DNS name was pointed at this
  machine (DNS rebinding) cannot reach the console's API through the operator's browser.
"""
from __future__ import annotations

import json
from typing import Any

NO_STORE_PREFIXES = ("/api/", "/healthz", "/metrics")
SVG_POLICY = b"default-src 'none'; style-src 'unsafe-inline'"
#: the names of this machine as seen from itself
LOOPBACK = frozenset({"127.0.0.1", "localhost", "::1"})


def host_name(value: bytes) -> str:
    """``Host`` without its port: ``example:8000`` → ``example``, ``[::1]:8000`` → ``::1``."""
    text = value.decode("latin-1").strip().lower()
    if text.startswith("["):
        return text[1:].split("]", 1)[0]
    return text.rsplit(":", 1)[0] if text.count(":") == 1 else text


class AnswerHeaders:
    def __init__(self, app: Any, hosts: frozenset[str] | None = None) -> None:
        self.app = app
        self.hosts = hosts

    async def __call__(self, scope: dict[str, Any], receive: Any, send: Any) -> None:
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        if self.hosts is not None:
            host = next((v for k, v in scope.get("headers", ()) if k == b"host"), b"")
            name = host_name(host)
            if name not in self.hosts:
                return await _refuse_host(send, name)
        path: str = scope.get("path", "")
        no_store = path.startswith(NO_STORE_PREFIXES)
        svg = path.endswith("/preview.svg")

        async def with_headers(message: dict[str, Any]) -> None:
            if message["type"] == "http.response.start":
                headers = list(message.get("headers", ()))
                names = {k.lower() for k, _ in headers}
                headers.append((b"x-content-type-options", b"nosniff"))
                if no_store and b"cache-control" not in names:
                    headers.append((b"cache-control", b"no-store"))
                if svg and b"content-security-policy" not in names:
                    headers.append((b"content-security-policy", SVG_POLICY))
                message = {**message, "headers": headers}
            await send(message)

        await self.app(scope, receive, with_headers)


async def _refuse_host(send: Any, name: str) -> None:
    body = json.dumps({"error": "bad_request",
                       "detail": f"host {name!r} is not a name of this service; "
                                 "add it to [service] allowed_hosts"}).encode()
    await send({"type": "http.response.start", "status": 400,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"cache-control", b"no-store"),
                            (b"x-content-type-options", b"nosniff")]})
    await send({"type": "http.response.body", "body": body})
