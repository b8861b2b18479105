"""ASGI middleware: the checks of a request body before the app parses it.

* Above the size limit (64 KiB by default): 413. The body is read up front and replayed to the
  app, so a chunked upload without Content-Length is cut off at the limit, and the app never
  sees it.
* A body that does not arrive within ``timeout_s`` (``[service] header_timeout_s``): 408, the
  connection closed (a slow client holds no worker and no file for long).
* A JSON object with one key twice (``{"r0_mm": 500, "r0_mm": 450}``): 422 naming the key's
  dotted path. JSON allows it and the parser keeps the last value silently; a machine must not
  run on the value the HMI did not mean.
"""
from __future__ import annotations

import asyncio
import json
from typing import Any


class BodySizeLimit:
    def __init__(self, app, max_bytes: int, timeout_s: float = 10.0) -> None:
        self.app = app
        self.max_bytes = max_bytes
        self.timeout_s = timeout_s

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        for name, value in scope.get("headers", ()):
            if name == b"content-length":
                try:
                    declared = int(value)
                except ValueError:
                    return await _refuse(send, 400, "bad_request", "invalid Content-Length")
                if declared > self.max_bytes:
                    return await _refuse(send, 413, "payload_too_large", self._detail(declared))
        buffered = []
        seen = 0
        deadline = asyncio.get_running_loop().time() + self.timeout_s
        while True:
            try:
                message = await asyncio.wait_for(
                    receive(), max(0.0, deadline - asyncio.get_running_loop().time()))
            except TimeoutError:
                return await _refuse(send, 408, "request_timeout",
                                     f"the request body did not arrive within {self.timeout_s:g} s")
            buffered.append(message)
            if message["type"] != "http.request":
                break
            seen += len(message.get("body", b""))
            if seen > self.max_bytes:
                return await _refuse(send, 413, "payload_too_large", self._detail(seen))
            if not message.get("more_body", False):
                break
        if _is_json(scope):
            dup = duplicate_key(b"".join(m.get("body", b"") for m in buffered
                                         if m["type"] == "http.request"))
            if dup is not None:
                return await _refuse(send, 422, "validation_error",
                                     f"{dup}: the key appears more than once",
                                     field=dup, problems=[{"field": dup, "rule": "duplicate key"}])

        async def replay():
            if buffered:
                return buffered.pop(0)
            return await receive()

        await self.app(scope, replay, send)

    def _detail(self, n: int) -> str:
        return f"request body of {n} bytes or more exceeds the limit of {self.max_bytes} bytes"


class _Object(dict):
    """A parsed JSON object that remembers the keys it met twice."""

    twice: list[str]


def _object(pairs: list[tuple[str, Any]]) -> _Object:
    out = _Object()
    out.twice = []
    for key, value in pairs:
        if key in out:
            out.twice.append(key)
        out[key] = value
    return out


def duplicate_key(body: bytes) -> str | None:
    """The dotted path (``mold.r0_mm``, ``layers.2.z``) of the first key an object of the JSON
    ``body`` has twice, or None (also for a body that is not JSON: the app answers that)."""
    try:
        doc = json.loads(body, object_pairs_hook=_object)
    except (ValueError, RecursionError):
        return None
    stack: list[tuple[Any, str]] = [(doc, "")]
    while stack:
        node, path = stack.pop()
        if isinstance(node, _Object):
            if node.twice:
                return f"{path}.{node.twice[0]}" if path else node.twice[0]
            stack.extend((v, f"{path}.{k}" if path else k) for k, v in reversed(node.items()))
        elif isinstance(node, list):
            stack.extend((v, f"{path}.{i}" if path else str(i))
                         for i, v in reversed(list(enumerate(node))))
    return None


def _is_json(scope: dict[str, Any]) -> bool:
    """Whether the app reads the body as JSON: declared so, or not declared at all (FastAPI
    parses an undeclared body as JSON)."""
    for name, value in scope.get("headers", ()):
        if name == b"content-type":
            kind = value.split(b";")[0].strip().lower()
            return kind in (b"application/json", b"") or kind.endswith(b"+json")
    return True


async def _refuse(send, status: int, code: str, detail: str, **extra: Any) -> None:
    body = json.dumps({"error": code, "detail": detail, **extra}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})
