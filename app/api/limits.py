"""ASGI middleware: refuse request bodies above a size limit (413) before they are parsed."""
from __future__ import annotations

import json


class BodySizeLimit:
    """Checks Content-Length up front and counts chunked bodies as they arrive."""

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
                    return await self._refuse(send, "invalid Content-Length header", 400,
                                              "bad_request")
                if declared > self.max_bytes:
                    return await self._refuse(send, self._detail(declared))
        seen = 0
        refused = False

        async def limited_receive():
            nonlocal seen, refused
            message = await receive()
            if message["type"] == "http.request":
                seen += len(message.get("body", b""))
                if seen > self.max_bytes:
                    refused = True
                    raise _TooLarge()
            return message

        try:
            await self.app(scope, limited_receive, send)
        except _TooLarge:
            await self._refuse(send, self._detail(seen))

    def _detail(self, n: int) -> str:
        return f"request body of {n} bytes exceeds the limit of {self.max_bytes} bytes"

    @staticmethod
    async def _refuse(send, detail: str, status: int = 413, code: str = "payload_too_large"):
        body = json.dumps({"error": code, "detail": detail}).encode()
        await send({"type": "http.response.start", "status": status,
                    "headers": [(b"content-type", b"application/json"),
                                (b"content-length", str(len(body)).encode())]})
        await send({"type": "http.response.body", "body": body})


class _TooLarge(Exception):
    pass
