"""Slow and many clients cannot take the service's connections or fill its log: a request head
or body that does not arrive in time closes the connection, a connection beyond the limit is
closed at once, and each kind of refusal is one log line per interval."""
from __future__ import annotations

import socket
import time

from polling import until

from tests.api.support import OP


def _half_sent(port: int, n: int) -> list[socket.socket]:
    out = []
    for _ in range(n):
        s = socket.create_connection(("127.0.0.1", port), timeout=10)
        s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\n")  # the head never ends
        out.append(s)
    return out


def _closed(s: socket.socket) -> bool:
    s.settimeout(0.0)
    try:
        return s.recv(1024) == b""
    except BlockingIOError:
        return False
    except OSError:
        return True


def test_half_sent_requests_are_closed_and_the_service_answers_meanwhile(start_service):
    svc = start_service(header_timeout_s=1.0, max_connections=64)
    socks = _half_sent(svc.port, 150)  # more than the limit
    try:
        t0 = time.monotonic()
        r = svc.http.get("/healthz")  # between them: answered (a fresh connection may wait
        assert r.status_code == 200   # for the slow ones to be closed, never longer)
        assert time.monotonic() - t0 < 5.0
        until(lambda: all(_closed(s) for s in socks), 10, "every half-sent request closed")
        body = socket.create_connection(("127.0.0.1", svc.port), timeout=10)
        body.sendall(b"POST /api/v1/jobs HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: "
                     b"application/json\r\nContent-Length: 100\r\nAuthorization: "
                     + OP["Authorization"].encode() + b"\r\n\r\n{\"plan")  # the body never ends
        body.settimeout(10)
        answer = body.recv(4096)
        assert answer.startswith(b"HTTP/1.1 408"), answer[:200]
        body.close()
    finally:
        for s in socks:
            s.close()
    assert svc.http.get("/healthz").status_code == 200
    log = svc.log.read_text()
    assert "Traceback" not in log
    assert log.count("request head not received in time") <= 2
    assert log.count("too many connections") <= 2
