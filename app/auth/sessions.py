"""Browser sessions for the console: a server-side session id in an HttpOnly cookie plus a
CSRF token that every state-changing request with the cookie must echo in a header.

Why: the browser's ``EventSource`` cannot send ``Authorization``, and a token must never go
into a URL. So the console signs in once (``POST /api/v1/session`` with the token in the JSON
body), gets a cookie ``moldclean_session`` (HttpOnly: scripts cannot read it; SameSite=Strict:
other sites' pages never send it; Path=/) and a ``csrf_token`` in the response body, which it
sends as ``X-CSRF-Token`` on every POST/DELETE. Bearer tokens keep working unchanged for the API.

The store keeps only ``sha256(session id)`` — a leaked sessions file does not give a usable
cookie — with the role, the CSRF token, the expiry and the fingerprint of the token used to sign
in: a session lives only while that token is still configured, so changing a token signs out
every browser that used it. Sessions are written to ``<data_dir>/sessions.json`` (mode 0600) so
the console survives a service restart without signing in again.
"""
from __future__ import annotations

import hashlib
import hmac
import json
import logging
import os
import secrets
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from .tokens import Principal, Role, TokenStore, Unauthorized

log = logging.getLogger("moldclean.auth")

COOKIE = "moldclean_session"
CSRF_HEADER = "x-csrf-token"
SESSION_TTL_S = 12 * 3600.0  #: a shift; after that the console asks for the token again
MAX_SESSIONS = 256           #: the oldest are dropped beyond this
FILE = "sessions.json"


def _digest(text: str) -> str:
    return hashlib.sha256(text.encode()).hexdigest()


@dataclass(frozen=True)
class Session:
    role: int
    name: str
    csrf: str
    token_fp: str
    created_at: float
    expires_at: float

    @property
    def principal(self) -> Principal:
        return Principal(Role(self.role), self.name)


class CsrfRefused(Unauthorized):
    """A state-changing request with the session cookie but without the matching CSRF token."""

    status = 403
    code = "csrf_refused"


class SessionStore:
    """Sessions by hashed id; thread-safe; persisted on every sign-in and sign-out."""

    def __init__(self, tokens: TokenStore, path: Path | None = None,
                 ttl_s: float = SESSION_TTL_S) -> None:
        self._tokens = tokens
        self._path = path
        self._ttl = ttl_s
        self._lock = threading.Lock()
        self._by_hash: dict[str, Session] = {}
        self._load()

    def __repr__(self) -> str:
        return f"SessionStore({len(self._by_hash)} sessions)"

    def sign_in(self, token: str) -> tuple[str, Session]:
        """A new session for a valid token: (cookie value, session). Raises Unauthorized."""
        who = self._tokens.authenticate(f"Bearer {token}")
        sid = secrets.token_urlsafe(32)
        now = time.time()
        s = Session(int(who.role), who.name, secrets.token_urlsafe(24), _digest(token.strip()),
                    now, now + self._ttl)
        with self._lock:
            self._prune(now)
            self._by_hash[_digest(sid)] = s
            while len(self._by_hash) > MAX_SESSIONS:
                self._by_hash.pop(next(iter(self._by_hash)))
            self._save()
        return sid, s

    def lookup(self, sid: str | None) -> Session:
        """The live session of a cookie value, or Unauthorized."""
        if not sid:
            raise Unauthorized("no session: sign in")
        with self._lock:
            s = self._by_hash.get(_digest(sid))
        if s is None or s.expires_at <= time.time():
            raise Unauthorized("session expired or unknown: sign in again")
        if not self._tokens.has_fingerprint(s.token_fp, Role(s.role)):
            raise Unauthorized("the token of this session is no longer configured: sign in again")
        return s

    def check_csrf(self, s: Session, given: str | None) -> None:
        if not given or not hmac.compare_digest(given.encode(), s.csrf.encode()):
            raise CsrfRefused(f"missing or wrong {CSRF_HEADER} header for a session request")

    def sign_out(self, sid: str | None) -> None:
        if not sid:
            return
        with self._lock:
            if self._by_hash.pop(_digest(sid), None) is not None:
                self._save()

    # ---- persistence ----------------------------------------------------------------------
    def _prune(self, now: float) -> None:
        for h in [h for h, s in self._by_hash.items() if s.expires_at <= now]:
            del self._by_hash[h]

    def _load(self) -> None:
        if self._path is None or not self._path.exists():
            return
        try:
            raw = json.loads(self._path.read_text())
            loaded = {h: Session(**v) for h, v in raw.items()}
        except (OSError, ValueError, TypeError):
            return  # a damaged file only signs everybody out
        self._by_hash = loaded
        self._prune(time.time())

    def _save(self) -> None:
        """Write the sessions atomically: all bytes to a temporary file, synced, then renamed
        over the old one. A disk that cannot take them leaves the old file as it was (the new
        sessions work until the service restarts; logged)."""
        if self._path is None:
            return
        tmp = self._path.with_suffix(".tmp")
        data = json.dumps({h: asdict(s) for h, s in self._by_hash.items()}).encode()
        try:
            fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
            try:
                view = memoryview(data)
                while view:  # os.write may write part of it (a nearly full disk)
                    view = view[os.write(fd, view):]
                os.fsync(fd)
            finally:
                os.close(fd)
            os.replace(tmp, self._path)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            log.error("sessions not saved to %s (%s): they last until the service restarts",
                      self._path, exc.strerror or exc)
