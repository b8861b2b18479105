"""Error tree of the job layer (mapped to HTTP in app/api/errors.py, to exit codes in the CLI)."""
from __future__ import annotations

from ..planning.errors import PicklesByState


class JobError(PicklesByState, Exception):
    """Base of every job-layer refusal or failure. ``code`` is the stable API error code."""

    code = "job_error"

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field


def quoted_id(value: str, limit: int = 40) -> str:
    """``value`` quoted for an error message, cut to ``limit`` characters (a 10 KB id in a path
    must not come back in the body)."""
    text = str(value)
    if len(text) <= limit:
        return repr(text)
    return f"{text[:limit]!r}… ({len(text)} characters)"


class NotFound(JobError, LookupError):
    code = "not_found"


class Busy(JobError):
    """Another job owns the drives."""

    code = "busy"


class NotReady(JobError):
    """Drives not commissioned, not referenced, or in fault."""

    code = "not_ready"


class InvalidTransition(JobError):
    """The command does not apply to the job's current state."""

    code = "invalid_state"


class PlanMismatch(JobError):
    """The plan was made for another machine configuration, or a bad start layer."""

    code = "plan_mismatch"


class MotionFailed(JobError):
    """The drives faulted or refused during a job; ``detail`` carries the decoded fault."""

    code = "drive_fault"

    def __init__(self, message: str, *, detail: dict | None = None) -> None:
        super().__init__(message)
        self.detail = detail or {}
