"""What every answer says about itself: never cached, never sniffed, the preview inert on its
own; which host names the service answers; no page of the API loaded from the internet."""
from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

from app.main import create_app

from .support import OP, OPERATOR, VW, service_settings, small_request


def test_api_answers_are_not_stored_and_not_sniffed(client):
    plan = client.post("/api/v1/plans", headers=OP, json=small_request()).json()
    for method, path, kw in (("GET", "/api/v1/drives", {"headers": VW}),
                             ("GET", "/healthz", {}),
                             ("POST", "/api/v1/session", {"json": {"token": OPERATOR}}),
                             ("GET", f"/api/v1/plans/{plan['id']}", {"headers": VW}),
                             ("GET", "/api/v1/nothing", {"headers": VW})):
        r = client.request(method, path, **kw)
        assert r.headers["cache-control"] == "no-store", (path, r.headers)
        assert r.headers["x-content-type-options"] == "nosniff", path
    svg = client.get(f"/api/v1/plans/{plan['id']}/preview.svg", headers=VW)
    assert svg.status_code == 200
    assert svg.headers["content-security-policy"].startswith("default-src 'none'")
    console = client.get("/")
    assert "no-store" not in console.headers.get("cache-control", "")  # the console's files cache


def test_no_interactive_api_page_by_default_the_document_stays(client):
    assert client.get("/docs").status_code == 404
    assert client.get("/openapi.json").status_code == 200


@pytest.mark.parametrize("bind,allowed,host,status", [
    ("127.0.0.1", None, "127.0.0.1:8000", 200),
    ("127.0.0.1", None, "localhost:8000", 200),
    ("127.0.0.1", None, "[::1]:8000", 200),
    ("127.0.0.1", None, "attacker.example", 400),   # a DNS name pointed at the loopback
    ("0.0.0.0", None, "cell-7.plant.example", 200),  # listening for the network: any name
    ("0.0.0.0", ["moldclean.plant.example"], "cell-7.plant.example", 400),
    ("0.0.0.0", ["moldclean.plant.example"], "moldclean.plant.example:8000", 200),
])
def test_host_names_answered(tmp_path, bind, allowed, host, status):
    settings = service_settings(allowed_hosts=allowed)
    app = create_app(settings, tmp_path / "data", bind_host=bind)
    with TestClient(app) as c:
        r = c.get("/healthz", headers={"Host": host})
        assert r.status_code == status, (host, r.text)
        if status == 400:
            assert r.json()["error"] == "bad_request" and "allowed_hosts" in r.json()["detail"]
