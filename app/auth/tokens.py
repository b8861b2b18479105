"""Bearer-token authentication with two roles.

``viewer`` may read (every GET); ``operator`` may also plan, run jobs, home, reset and
quick-stop. Tokens come from the environment (``MOLDCLEAN_OPERATOR_TOKEN``,
``MOLDCLEAN_VIEWER_TOKEN``) or from config; an empty value counts as unset. With no operator
token configured, the first start generates one, stores it in ``<data_dir>/operator.token``
(mode 0600) and logs *where* it is — never the token itself.

Comparison is constant-time (``hmac.compare_digest``) against every configured token.
"""
from __future__ import annotations

import hashlib
import hmac
import logging
import os
import secrets
from collections.abc import Mapping
from dataclasses import dataclass
from enum import IntEnum
from pathlib import Path

log = logging.getLogger("moldclean.auth")

OPERATOR_ENV = "MOLDCLEAN_OPERATOR_TOKEN"
VIEWER_ENV = "MOLDCLEAN_VIEWER_TOKEN"
TOKEN_FILE = "operator.token"


class Role(IntEnum):
    """Ordered: a higher role has every right of the lower ones."""

    VIEWER = 1
    OPERATOR = 2

    @property
    def label(self) -> str:
        return self.name.lower()


class AuthError(Exception):
    status = 401
    code = "unauthorized"

    def __init__(self, message: str) -> None:
        super().__init__(message)
        self.message = message


class Unauthorized(AuthError):
    """Missing, empty, malformed or unknown token."""


class InvalidToken(Unauthorized):
    """A token was given and is none of the configured ones (a guess counts as one)."""


class Forbidden(AuthError):
    status = 403
    code = "forbidden"


class TooManyFailures(AuthError):
    """Too many wrong tokens from one client address lately: refused without a check."""

    status = 429
    code = "too_many_failures"

    def __init__(self, message: str, retry_after_s: int) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class TokenConfigError(ValueError):
    """The configured tokens cannot be used (one line naming what to change)."""


@dataclass(frozen=True)
class Principal:
    """Who sent a request: the role and a non-secret name for the audit log."""

    role: Role
    name: str


class TokenStore:
    """The configured tokens. Never logs or reprs a token."""

    def __init__(self, operator: str | None, viewer: str | None = None) -> None:
        if not operator:
            raise TokenConfigError("an operator token is required")
        if viewer and hmac.compare_digest(viewer.encode(), operator.encode()):
            raise TokenConfigError(
                "the viewer token is the operator token: a viewer would sign in as operator; "
                f"set a different {VIEWER_ENV} (or [service] viewer_token), or none")
        self._tokens: list[tuple[bytes, Principal]] = [
            (operator.encode(), Principal(Role.OPERATOR, "operator"))]
        if viewer:
            self._tokens.append((viewer.encode(), Principal(Role.VIEWER, "viewer")))
        self.generated_file: Path | None = None

    def roles(self) -> set[str]:
        """Labels of the roles that have a token (``{"operator", "viewer"}``) — never the tokens."""
        return {p.role.label for _, p in self._tokens}

    def __repr__(self) -> str:
        return f"TokenStore({len(self._tokens)} tokens)"

    def authenticate(self, authorization: str | None) -> Principal:
        """Return the principal for an ``Authorization`` header value or raise Unauthorized."""
        if not authorization:
            raise Unauthorized("missing bearer token (Authorization: Bearer <token>)")
        scheme, _, token = authorization.partition(" ")
        token = token.strip()
        if scheme.lower() != "bearer" or not token:
            raise Unauthorized("malformed Authorization header: expected 'Bearer <token>'")
        given = token.encode()
        found: Principal | None = None
        for secret, principal in self._tokens:  # compare with all: no early exit on a match
            if hmac.compare_digest(given, secret) and found is None:
                found = principal
        if found is None:
            raise InvalidToken("invalid token")
        return found

    def has_fingerprint(self, fingerprint: str, role: Role, key: bytes) -> bool:
        """Whether a token whose keyed hash (:func:`keyed`, ``key``) is ``fingerprint`` is still
        configured for ``role`` (browser sessions live only as long as the token they signed
        in with)."""
        found = False
        for secret, principal in self._tokens:
            same = hmac.compare_digest(keyed(key, secret.decode()), fingerprint)
            found = found or (same and principal.role == role)
        return found

    @staticmethod
    def require(principal: Principal, role: Role) -> None:
        if principal.role < role:
            raise Forbidden(f"role {principal.role.label} may not do this; needs {role.label}")


def write_private(path: Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (mode 0600) atomically: every byte to a temporary sibling
    (``os.write`` may write part of it on a nearly full disk), synced, then renamed over
    ``path``. An OSError leaves ``path`` as it was and no temporary file behind."""
    tmp = path.with_suffix(".tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
        try:
            view = memoryview(data)
            while view:
                view = view[os.write(fd, view):]
            os.fsync(fd)
        finally:
            os.close(fd)
        os.chmod(tmp, 0o600)  # an older temporary file of another mode
        os.replace(tmp, path)
    except OSError:
        tmp.unlink(missing_ok=True)
        raise


def keyed(key: bytes, text: str) -> str:
    """HMAC-SHA256 of ``text`` under ``key``, hex: what the session store keeps of a secret."""
    return hmac.new(key, text.encode(), hashlib.sha256).hexdigest()


def _clean(value: object) -> str | None:
    if value is None:
        return None
    text = str(value).strip()
    return text or None


def load_tokens(data_dir: str | Path, env: Mapping[str, str] | None = None,
                config_operator: str | None = None,
                config_viewer: str | None = None) -> TokenStore:
    """Resolve the tokens: environment first, then config, then the generated token file."""
    env = os.environ if env is None else env
    operator = _clean(env.get(OPERATOR_ENV)) or _clean(config_operator)
    viewer = _clean(env.get(VIEWER_ENV)) or _clean(config_viewer)
    generated = None
    if operator is None:
        operator, generated = _generated_operator_token(Path(data_dir))
    store = TokenStore(operator, viewer)
    store.generated_file = generated
    return store


def _generated_operator_token(data_dir: Path) -> tuple[str, Path]:
    path = data_dir / TOKEN_FILE
    if path.exists():
        token = _clean(path.read_text())
        if token:
            if path.stat().st_mode & 0o077:
                os.chmod(path, 0o600)
            log.info("operator token: using %s", path)
            return token, path
    data_dir.mkdir(parents=True, exist_ok=True)
    token = secrets.token_urlsafe(32)
    write_private(path, (token + "\n").encode())
    log.warning("no operator token configured: generated one and stored it in %s (mode 0600)",
                path)
    return token, path
