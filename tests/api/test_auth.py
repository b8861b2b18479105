"""The auth matrix: every endpoint × no token / empty / wrong / viewer / operator."""
from __future__ import annotations

import os
import stat

import pytest

from app.auth.throttle import MAX_FAILURES, FailureThrottle
from app.auth.tokens import TOKEN_FILE, load_tokens

from .support import OP, OPERATOR, VW, service_settings

PUBLIC = {"/healthz", "/openapi.json", "/docs", "/docs/oauth2-redirect", "/redoc",
          "/api/v1/session"}  # the console's sign-in takes the token in its body: test_session


def routes(app):
    """Every (method, path) of the OpenAPI spec, path parameters filled with unknown ids."""
    out = []
    for path, ops in app.openapi()["paths"].items():
        if path in PUBLIC:
            continue
        for m in ops:
            out.append((m.upper(), path.replace("{plan_id}", "p-none").replace("{job_id}",
                                                                              "j-none")))
    return out


def call(client, method, path, headers):
    body = {} if method == "POST" else None
    if path.endswith("/plans") and method == "POST":
        body = {"bogus": 1}  # invalid: must still be 401/403 first, never parsed for a refusal
    return client.request(method, path, headers=headers, json=body)


def test_every_endpoint_needs_a_token(client):
    client.app.state.ctx.throttle = FailureThrottle(max_failures=10**9)  # many wrong tokens here
    rs = routes(client.app)
    assert len(rs) >= 17
    bad_headers = [{}, {"Authorization": ""}, {"Authorization": "Bearer "},
                   {"Authorization": "Bearer wrong"}, {"Authorization": "Basic abc"},
                   {"Authorization": OP["Authorization"] + "x"}]
    for method, path in rs:
        for h in bad_headers:
            r = call(client, method, path, h)
            assert r.status_code == 401, (method, path, h, r.text)
            assert r.json()["error"] == "unauthorized"
            assert r.headers["www-authenticate"] == "Bearer"


def test_viewer_reads_but_never_commands(client):
    for method, path in routes(client.app):
        r = call(client, method, path, VW)
        if method == "GET":
            assert r.status_code not in (401, 403), (path, r.text)
        else:
            assert r.status_code == 403, (method, path, r.text)
            assert r.json()["error"] == "forbidden"
    # never a motion: nothing was audited as done and no drive got enabled
    assert all(a["result"] != "ok" for a in client.app.state.ctx.storage.list_audit())
    drives = client.get("/api/v1/drives", headers=VW).json()["drives"]
    assert all(d["state"] != "operation_enabled" for d in drives)


def test_operator_passes_auth_everywhere(client):
    for method, path in routes(client.app):
        r = call(client, method, path, OP)
        assert r.status_code not in (401, 403), (method, path, r.text)
        assert r.status_code < 500, (method, path, r.text)


def test_healthz_is_public_and_metrics_need_a_viewer(client):
    assert client.get("/healthz").status_code == 200
    assert client.get("/metrics").status_code == 401
    r = client.get("/metrics", headers=VW)
    assert r.status_code == 200
    assert "moldclean_bus_load_ratio" in r.text and 'moldclean_jobs{state="running"} 0' in r.text
    # a real Prometheus histogram of the cycle lateness: monotone buckets ending in +Inf = count
    lines = [ln for ln in r.text.splitlines() if ln.startswith("moldclean_cycle_lateness_seconds")]
    buckets = [int(float(ln.rsplit(" ", 1)[1])) for ln in lines if "_bucket{" in ln]
    count = int(float(next(ln for ln in lines if ln.startswith(
        "moldclean_cycle_lateness_seconds_count")).rsplit(" ", 1)[1]))
    assert buckets == sorted(buckets) and buckets[-1] == count > 0
    assert 'le="+Inf"' in lines[len(buckets) - 1]


def test_generated_operator_token_is_0600_and_never_logged(tmp_path, caplog, monkeypatch):
    monkeypatch.delenv("MOLDCLEAN_OPERATOR_TOKEN", raising=False)
    monkeypatch.setenv("MOLDCLEAN_VIEWER_TOKEN", "")
    caplog.set_level("DEBUG")
    store = load_tokens(tmp_path, env={})
    path = tmp_path / TOKEN_FILE
    assert store.generated_file == path
    assert stat.S_IMODE(os.stat(path).st_mode) == 0o600
    token = path.read_text().strip()
    assert len(token) >= 32
    assert str(path) in caplog.text and token not in caplog.text and token not in repr(store)
    assert store.authenticate(f"Bearer {token}").role.label == "operator"
    again = load_tokens(tmp_path, env={})  # second start: same token, not a new one
    assert again.authenticate(f"Bearer {token}").role.label == "operator"


def test_environment_tokens_win_over_config(make_service, monkeypatch):
    monkeypatch.setenv("MOLDCLEAN_OPERATOR_TOKEN", "from-env-operator")
    monkeypatch.setenv("MOLDCLEAN_VIEWER_TOKEN", "from-env-viewer")
    c = make_service(service_settings())
    assert c.get("/api/v1/machine", headers=OP).status_code == 401
    assert c.get("/api/v1/machine",
                 headers={"Authorization": "Bearer from-env-viewer"}).status_code == 200
    r = c.post("/api/v1/quick-stop", headers={"Authorization": "Bearer from-env-viewer"})
    assert r.status_code == 403
    r = c.post("/api/v1/quick-stop", headers={"Authorization": "Bearer from-env-operator"})
    assert r.status_code == 202
    cfg = c.get("/api/v1/machine", headers={"Authorization": "Bearer from-env-viewer"}).json()
    assert cfg["config"]["service"]["operator_token"] == "***"


@pytest.mark.parametrize("header", ["Bearer", "bearer  ", "Token abc"])
def test_malformed_headers_are_401(client, header):
    r = client.get("/api/v1/plans", headers={"Authorization": header})
    assert r.status_code == 401


def test_guessing_tokens_is_throttled_logged_and_audited(client, caplog):
    for _ in range(MAX_FAILURES):
        r = client.get("/api/v1/drives", headers={"Authorization": "Bearer guess"})
        assert r.status_code == 401
    # refused now, also with the right token, and without checking it
    r = client.get("/api/v1/drives", headers=OP)
    assert r.status_code == 429 and r.json()["error"] == "too_many_failures", r.text
    assert 1 <= int(r.headers["retry-after"]) <= 60
    r = client.post("/api/v1/session", json={"token": OPERATOR})
    assert r.status_code == 429
    # reported once for the address, not once per guess
    rows = [a for a in client.app.state.ctx.storage.list_audit() if a["action"] == "auth.failed"]
    assert len(rows) == 1 and rows[0]["target"] == "testclient"
    assert sum("wrong token" in m for m in caplog.messages) == 1
    client.app.state.ctx.throttle = FailureThrottle()
    assert client.get("/api/v1/drives", headers=OP).status_code == 200


def test_a_missing_token_is_no_guess(client):
    for _ in range(3 * MAX_FAILURES):
        assert client.get("/api/v1/drives").status_code == 401
    assert client.get("/api/v1/drives", headers=OP).status_code == 200
