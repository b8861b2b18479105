"""The console's session: sign-in sets an HttpOnly SameSite=Strict cookie holding a server-side
session id; a state-changing request with the cookie needs the session's CSRF token; the server
still enforces the role; bearer tokens work unchanged; the token is never stored or echoed."""
from __future__ import annotations

import hashlib
import os
import subprocess
import sys
import tomllib
from fnmatch import fnmatch
from pathlib import Path

import pytest

from app.auth.sessions import COOKIE, ROLE_LIMITS, SessionStore, TooManySessions
from app.auth.tokens import Role, TokenStore, Unauthorized

from .support import OP, OPERATOR, VIEWER

ROOT = Path(__file__).resolve().parents[2]


def _sign_in(client, token: str):
    r = client.post("/api/v1/session", json={"token": token})
    assert r.status_code == 200, r.text
    return r


def test_sign_in_sets_a_strict_http_only_cookie_and_never_echoes_the_token(client):
    r = _sign_in(client, OPERATOR)
    body = r.json()
    assert body["role"] == "operator" and len(body["csrf_token"]) >= 20
    cookie = r.headers["set-cookie"]
    assert cookie.startswith(f"{COOKIE}=") and "HttpOnly" in cookie
    assert "SameSite=strict" in cookie or "samesite=strict" in cookie.lower()
    assert "Path=/" in cookie
    assert OPERATOR not in r.text and OPERATOR not in cookie
    sid = cookie.split(";")[0].split("=", 1)[1]
    stored = (Path(client.app.state.ctx.data_dir) / "sessions.json").read_text()
    assert OPERATOR not in stored and sid not in stored  # only hashes of the id
    assert Path(client.app.state.ctx.data_dir, "sessions.json").stat().st_mode & 0o077 == 0


def test_wrong_or_missing_token_is_401(client):
    assert client.post("/api/v1/session", json={"token": "nope"}).status_code == 401
    assert client.post("/api/v1/session", json={}).status_code == 422
    assert client.get("/api/v1/session").status_code == 401
    assert "set-cookie" not in client.post("/api/v1/session", json={"token": "x"}).headers


def test_the_cookie_reads_and_a_write_needs_the_csrf_token(client):
    csrf = _sign_in(client, OPERATOR).json()["csrf_token"]
    assert client.get("/api/v1/drives").status_code == 200
    assert client.get("/api/v1/session").json()["csrf_token"] == csrf
    r = client.post("/api/v1/drives/home", json={})
    assert (r.status_code, r.json()["error"]) == (403, "csrf_refused")
    r = client.post("/api/v1/drives/home", json={}, headers={"X-CSRF-Token": "x" * len(csrf)})
    assert (r.status_code, r.json()["error"]) == (403, "csrf_refused")
    r = client.post("/api/v1/drives/home", json={}, headers={"X-CSRF-Token": csrf})
    assert r.status_code == 200, r.text
    audit = client.get("/api/v1/audit").json()["items"]
    assert audit[0]["action"] == "drives.home" and audit[0]["who"] == "operator"


def test_a_viewer_session_with_its_csrf_token_is_still_only_a_viewer(client):
    csrf = _sign_in(client, VIEWER).json()["csrf_token"]
    for path, body in (("/api/v1/drives/home", {}), ("/api/v1/quick-stop", None),
                       ("/api/v1/jobs", {"plan_id": "p-x"})):
        r = client.post(path, json=body, headers={"X-CSRF-Token": csrf})
        assert (r.status_code, r.json()["error"]) == (403, "forbidden"), path


def test_bearer_tokens_work_unchanged_and_win_over_a_cookie(client):
    _sign_in(client, VIEWER)
    r = client.post("/api/v1/drives/home", json={}, headers=OP)  # no CSRF needed with a bearer
    assert r.status_code == 200, r.text
    r = client.get("/api/v1/drives", headers={"Authorization": "Bearer wrong"})
    assert r.status_code == 401  # a bad bearer is not rescued by the cookie


def test_sign_out_ends_the_session(client):
    csrf = _sign_in(client, OPERATOR).json()["csrf_token"]
    assert client.delete("/api/v1/session").status_code == 403  # needs the CSRF token too
    assert client.delete("/api/v1/session", headers={"X-CSRF-Token": csrf}).status_code == 204
    client.cookies.clear()
    assert client.get("/api/v1/drives").status_code == 401


def test_a_session_survives_a_restart_but_not_a_changed_token(tmp_path):
    tokens = TokenStore(OPERATOR, VIEWER)
    store = SessionStore(tokens, tmp_path / "sessions.json")
    sid, s = store.sign_in(OPERATOR)
    again = SessionStore(TokenStore(OPERATOR, VIEWER), tmp_path / "sessions.json")
    assert again.lookup(sid).csrf == s.csrf
    rotated = SessionStore(TokenStore("a-new-operator-token", VIEWER), tmp_path / "sessions.json")
    try:
        rotated.lookup(sid)
    except Exception as exc:  # the type is checked below
        assert type(exc).__name__ == "Unauthorized"
    else:
        raise AssertionError("a session outlived its token")
    expired = SessionStore(tokens, None, ttl_s=-1.0)
    sid2, _ = expired.sign_in(VIEWER)
    try:
        expired.lookup(sid2)
    except Exception as exc:  # the type is checked below
        assert "expired" in str(exc)
    else:
        raise AssertionError("an expired session was accepted")


def test_the_console_page_is_served_with_a_strict_csp_and_only_shipped_files(client):
    r = client.get("/")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/html")
    csp = r.headers["content-security-policy"]
    assert "default-src 'self'" in csp and "script-src 'self'" in csp and "unsafe" not in csp
    assert "http://" not in r.text.replace("http://www.w3.org", "") and "https://" not in r.text
    js = client.get("/console/js/main.js")
    assert js.status_code == 200 and js.headers["content-type"].startswith("text/javascript")
    assert client.get("/console/js/main.js", headers={"If-None-Match": js.headers["etag"]}
                      ).status_code == 304
    for bad in ("/console/../main.py", "/console/%2e%2e/__init__.py", "/console/nothing.js"):
        assert client.get(bad).status_code == 404, bad
    assert client.get("/api/v1/nothing").json()["error"] == "not_found"  # the API is unchanged


def test_every_console_file_is_package_data_and_the_page_is_small():
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    globs = cfg["tool"]["setuptools"]["package-data"]["app.console"]
    static = ROOT / "app" / "console" / "static"
    files = [f.relative_to(static.parent).as_posix() for f in static.rglob("*") if f.is_file()]
    missing = [f for f in files if not any(fnmatch(f, g) for g in globs)]
    assert files and missing == []
    assert sum((static.parent / f).stat().st_size for f in files) < 300_000


def test_the_shipped_font_has_every_chinese_label_character():
    import pytest

    ttlib = pytest.importorskip("fontTools.ttLib")
    from app.console import STATIC, chinese_characters

    wanted = chinese_characters()
    cmap = ttlib.TTFont(STATIC / "fonts" / "NotoSansSC-console.woff2").getBestCmap()
    assert sorted(c for c in wanted if ord(c) not in cmap) == []


def test_a_flood_of_viewer_sign_ins_never_signs_the_operator_out(tmp_path):
    store = SessionStore(TokenStore(OPERATOR, VIEWER), tmp_path / "sessions.json")
    sid, _ = store.sign_in(OPERATOR)
    for _ in range(ROLE_LIMITS[Role.VIEWER] + 20):
        store.sign_in(VIEWER)
    assert store.lookup(sid).role == int(Role.OPERATOR)


def test_active_operator_sessions_are_never_dropped_for_a_new_one(tmp_path):
    store = SessionStore(TokenStore(OPERATOR, VIEWER), tmp_path / "sessions.json")
    sids = [store.sign_in(OPERATOR)[0] for _ in range(ROLE_LIMITS[Role.OPERATOR])]
    with pytest.raises(TooManySessions):
        store.sign_in(OPERATOR)
    for sid in sids:
        store.lookup(sid)


def test_a_changed_token_ends_its_sessions_for_good(tmp_path):
    path = tmp_path / "sessions.json"
    sid, _ = SessionStore(TokenStore(OPERATOR, VIEWER), path).sign_in(OPERATOR)
    SessionStore(TokenStore("a-new-operator-token", VIEWER), path)  # started with another token
    back = SessionStore(TokenStore(OPERATOR, VIEWER), path)  # and the old one again
    with pytest.raises(Unauthorized):
        back.lookup(sid)


def test_the_sessions_file_keeps_keyed_hashes_only(tmp_path):
    path = tmp_path / "sessions.json"
    sid, _ = SessionStore(TokenStore(OPERATOR, VIEWER), path).sign_in(OPERATOR)
    text = path.read_text()
    for secret in (sid, OPERATOR):
        assert secret not in text and hashlib.sha256(secret.encode()).hexdigest() not in text
    key = path.with_name("session.key")
    assert len(key.read_bytes()) == 32 and key.stat().st_mode & 0o777 == 0o600


def test_equal_operator_and_viewer_tokens_are_refused_at_start(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("MOLDCLEAN_")}
    env.update(MOLDCLEAN_OPERATOR_TOKEN="the-same-token-0123456789",
               MOLDCLEAN_VIEWER_TOKEN="the-same-token-0123456789")
    done = subprocess.run([sys.executable, "-m", "app.cli", "serve", "--data-dir",
                           str(tmp_path / "data"), "--port", "0"], env=env, capture_output=True,
                          text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert done.stderr.strip().count("\n") == 0
    assert "viewer token is the operator token" in done.stderr
