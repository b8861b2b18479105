"""A viewer that leaves an event stream early costs at most one log line; GET /machine shows
what the process uses."""
from __future__ import annotations

import socket

from tests.api.support import OP, VIEWER, VW, is_state, small_request


def _finished_job(svc) -> str:
    plan = svc.http.post("/api/v1/plans", headers=OP, json=small_request(layers=3)).json()
    assert svc.http.post("/api/v1/drives/home", headers=OP, json={}).status_code == 200
    job = svc.http.post("/api/v1/jobs", headers=OP, json={"plan_id": plan["id"]}).json()
    done = svc.events(job["id"], is_state("completed", "faulted"))
    assert done[-1]["data"]["state"] == "completed", done[-1]
    return job["id"]


def test_clients_leaving_a_finished_jobs_stream_cost_at_most_a_line(start_service):
    svc = start_service()
    job_id = _finished_job(svc)
    before = svc.log.read_text()
    for _ in range(5):  # read the first bytes of the replay, then hang up (RST on close)
        with socket.create_connection(("127.0.0.1", svc.port)) as s:
            s.sendall(f"GET /api/v1/jobs/{job_id}/events HTTP/1.1\r\nHost: 127.0.0.1\r\n"
                      f"Authorization: Bearer {VIEWER}\r\n\r\n".encode())
            assert s.recv(64).startswith(b"HTTP/1.1 200")
            s.setsockopt(socket.SOL_SOCKET, socket.SO_LINGER, b"\x01\x00\x00\x00\x00\x00\x00\x00")
    assert svc.http.get("/healthz").status_code == 200  # the service is still serving
    # a full replay afterwards still works
    assert svc.events(job_id, lambda e: False)[-1]["data"]["state"] == "completed"
    added = svc.log.read_text()[len(before):].splitlines()
    noisy = [line for line in added if "socket.send() raised exception" in line]
    assert len(noisy) <= 5, f"{len(noisy)} lines: {noisy[:3]}"


def test_machine_shows_the_port_and_which_tokens_are_configured(start_service):
    svc = start_service()
    body = svc.http.get("/api/v1/machine", headers=VW).json()
    text = str(body)
    assert "test-operator-token" not in text and "test-viewer-token" not in text
    service = body.get("service") or body.get("effective", {}).get("service")
    assert service["port"] == svc.port, service
    assert service["operator_token"] == "configured" and service["viewer_token"] == "configured"


def test_the_preview_of_any_plan_is_under_a_second_and_a_megabyte(start_service):
    """A 1.9 M-cycle plan (feed 0.15 mm/s) and a 70-layer plan: the SVG stays small and fast
    (a 4 M-cycle plan was a 46 MB SVG that took 8.5 s)."""
    import time

    svc = start_service()
    long = small_request(layers=3)
    long["cleaning"]["feed_mm_s"] = 0.15
    many = small_request(layers=2)
    many["mold"]["height_mm"] = 2000
    many["cleaning"]["depths_mm"] = [40.0 + 28.0 * i for i in range(70)]
    for req in (long, many):
        r = svc.http.post("/api/v1/plans", headers=OP, json=req, timeout=300)
        assert r.status_code == 201, r.text
        url = f"/api/v1/plans/{r.json()['id']}/preview.svg"
        svc.http.get(url, headers=VW)  # the first view loads the plan (cache)
        t0 = time.monotonic()
        svg = svc.http.get(url, headers=VW)
        took = time.monotonic() - t0
        assert svg.status_code == 200 and svg.text.startswith("<svg")
        assert len(svg.content) < 1_000_000, len(svg.content)
        assert took < 1.0, took
