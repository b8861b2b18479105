"""ASGI middleware: refuse request bodies above a size limit (413) before they are parsed.

The body (≤ the limit, 64 KiB by default) is read up front and replayed to the app, so a
chunked upload without Content-Length is cut off at the limit, and the app never sees it.
"""
from __future__ import annotations

import json


class BodySizeLimit:
    def __init__(self, app, max_bytes: int) -> None:
        self.app = app
        self.max_bytes = max_bytes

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
        while True:
            message = await receive()
            buffered.append(message)
            if message["type"] != "http.request":
                break
            seen += len(message.get("body", b""))
            if seen > self.max_bytes:
                return await _refuse(send, 413, "payload_too_large", self._detail(seen))
            if not message.get("more_body", False):
                break

        async def replay():
            if buffered:
                return buffered.pop(0)
            return await receive()

        await self.app(scope, replay, send)

    def _detail(self, n: int) -> str:
        return f"request body of {n} bytes or more exceeds the limit of {self.max_bytes} bytes"


async def _refuse(send, status: int, code: str, detail: str) -> None:
    body = json.dumps({"error": code, "detail": detail}).encode()
    await send({"type": "http.response.start", "status": status,
                "headers": [(b"content-type", b"application/json"),
                            (b"content-length", str(len(body)).encode()),
                            (b"connection", b"close")]})
    await send({"type": "http.response.body", "body": body})
