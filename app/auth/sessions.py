"""Browser sessions for the console: a server-side session id in an HttpOnly cookie plus a
CSRF token that every state-changing request with the cookie must echo in a header.

Why: the browser's ``EventSource`` cannot send ``Authorization``, and a token must never go
into a URL. So the console signs in once (``POST /api/v1/session`` with the token in the JSON
body), gets a cookie ``moldclean_session`` (HttpOnly: scripts cannot read it; SameSite=Strict:
other sites' pages never send it; Path=/) and a ``csrf_token`` in the response body, which it
sends as ``X-CSRF-Token`` on every POST/DELETE. Bearer tokens keep working unchanged for the API.

The store keeps only a keyed hash (HMAC-SHA256 under ``<data_dir>/session.key``, 0600) of the
session id — a leaked sessions file does not give a usable cookie — with the role, the CSRF
token, the expiry and the keyed hash of the token used to sign in: a session lives only while
that token is still configured, so changing a token ends every session signed in with it, for
good (they are removed; changing the token back does not revive them). Sessions are written to
``<data_dir>/sessions.json`` (mode 0600) so the console survives a service restart.

Each role has its own number of sessions (:data:`ROLE_LIMITS`): many viewer sign-ins never sign
an operator's panel out. Beyond its role's number the least recently used session of that role
goes, but an operator session used in the last :data:`ACTIVE_S` never does: then the sign-in is
refused (429 ``too_many_sessions``).
"""
from __future__ import annotations

import hmac
import json
import logging
import secrets
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path

from .tokens import AuthError, Principal, Role, TokenStore, Unauthorized, keyed, write_private

log = logging.getLogger("moldclean.auth")

COOKIE = "moldclean_session"
CSRF_HEADER = "x-csrf-token"
SESSION_TTL_S = 12 * 3600.0  #: a shift; after that the console asks for the token again
#: sessions each role may have at once
ROLE_LIMITS = {Role.OPERATOR: 16, Role.VIEWER: 240}
#: an operator session used within this many seconds is never dropped for a new one [s]
ACTIVE_S = 120.0
FILE = "sessions.json"
KEY_FILE = "session.key"


class TooManySessions(AuthError):
    """Every operator session is in use: a new one would sign an active panel out."""

    status = 429
    code = "too_many_sessions"


def _key(path: Path | None) -> bytes:
    """The store's hash key: ``<dir>/session.key`` (made once, 0600), or a random one in
    memory for a store without a file."""
    if path is None:
        return secrets.token_bytes(32)
    key_file = path.with_name(KEY_FILE)
    try:
        key = key_file.read_bytes()
        if len(key) == 32:
            return key
    except FileNotFoundError:
        pass
    key = secrets.token_bytes(32)
    write_private(key_file, key)
    return key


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
        self._used: dict[str, float] = {}  # hash -> time.monotonic() of the last lookup
        self._key = _key(path)
        self._load()

    def _digest(self, text: str) -> str:
        return keyed(self._key, text)

    def __repr__(self) -> str:
        return f"SessionStore({len(self._by_hash)} sessions)"

    def sign_in(self, token: str) -> tuple[str, Session]:
        """A new session for a valid token: (cookie value, session). Raises Unauthorized."""
        who = self._tokens.authenticate(f"Bearer {token}")
        sid = secrets.token_urlsafe(32)
        now = time.time()
        s = Session(int(who.role), who.name, secrets.token_urlsafe(24),
                    self._digest(token.strip()), now, now + self._ttl)
        with self._lock:
            self._prune(now)
            self._make_room(who.role)
            h = self._digest(sid)
            self._by_hash[h] = s
            self._used[h] = time.monotonic()
            self._save()
        return sid, s

    def _make_room(self, role: Role) -> None:
        """Below ``role``'s number of sessions: its least recently used goes (lock held)."""
        mine = [h for h, s in self._by_hash.items() if s.role == int(role)]
        if len(mine) < ROLE_LIMITS[role]:
            return
        oldest = min(mine, key=lambda h: self._used.get(h, 0.0))
        if role == Role.OPERATOR and time.monotonic() - self._used.get(oldest, 0.0) < ACTIVE_S:
            raise TooManySessions(f"{len(mine)} operator sessions are in use; sign one out "
                                  "(or wait until one has been idle for "
                                  f"{ACTIVE_S:.0f} s)")
        del self._by_hash[oldest]
        self._used.pop(oldest, None)

    def lookup(self, sid: str | None) -> Session:
        """The live session of a cookie value, or Unauthorized."""
        if not sid:
            raise Unauthorized("no session: sign in")
        h = self._digest(sid)
        with self._lock:
            s = self._by_hash.get(h)
            if s is not None:
                self._used[h] = time.monotonic()
        if s is None or s.expires_at <= time.time():
            raise Unauthorized("session expired or unknown: sign in again")
        if not self._tokens.has_fingerprint(s.token_fp, Role(s.role), self._key):
            with self._lock:  # for good: the token changing back does not revive it
                if self._by_hash.pop(h, None) is not None:
                    self._save()
            raise Unauthorized("the token of this session is no longer configured: sign in again")
        return s

    def check_csrf(self, s: Session, given: str | None) -> None:
        if not given or not hmac.compare_digest(given.encode(), s.csrf.encode()):
            raise CsrfRefused(f"missing or wrong {CSRF_HEADER} header for a session request")

    def sign_out(self, sid: str | None) -> None:
        if not sid:
            return
        with self._lock:
            if self._by_hash.pop(self._digest(sid), None) is not None:
                self._save()

    # ---- persistence ----------------------------------------------------------------------
    def _prune(self, now: float) -> None:
        for h in [h for h, s in self._by_hash.items() if s.expires_at <= now]:
            del self._by_hash[h]
            self._used.pop(h, None)

    def _load(self) -> None:
        if self._path is None or not self._path.exists():
            return
        try:
            raw = json.loads(self._path.read_text())
            loaded = {h: Session(**v) for h, v in raw.items()}
        except (OSError, ValueError, TypeError):
            return  # a damaged file only signs everybody out
        # sessions of a token no longer configured end here, for good
        kept = {h: s for h, s in loaded.items()
                if self._tokens.has_fingerprint(s.token_fp, Role(s.role), self._key)}
        self._by_hash = kept
        self._prune(time.time())
        if len(kept) != len(loaded):
            self._save()

    def _save(self) -> None:
        """Write the sessions atomically: all bytes to a temporary file, synced, then renamed
        over the old one. A disk that cannot take them leaves the old file as it was (the new
        sessions work until the service restarts; logged)."""
        if self._path is None:
            return
        data = json.dumps({h: asdict(s) for h, s in self._by_hash.items()}).encode()
        try:
            write_private(self._path, data)
        except OSError as exc:
            log.error("sessions not saved to %s (%s): they last until the service restarts",
                      self._path, exc.strerror or exc)
