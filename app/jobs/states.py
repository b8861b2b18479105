"""PackML-style job states as a table of enums with the allowed transitions.

::

    queued → starting → running ⇄ holding → held → running
                        running → completing → completed
    holding | held → completing       (a hold that lands on the plan's last cycle)
    any active state → aborting → aborted
    any active state → faulted
    any active state → interrupted   (the service stopped or died while the job was active)
    interrupted | faulted → starting (resume from the next unfinished layer)
    interrupted | faulted → aborted   (discard without motion)

``ACTIVE`` states own the drives; at most one job is in an active state at a time.
"""
from __future__ import annotations

from enum import StrEnum

from .errors import InvalidTransition


class JobState(StrEnum):
    QUEUED = "queued"
    STARTING = "starting"
    RUNNING = "running"
    HOLDING = "holding"
    HELD = "held"
    COMPLETING = "completing"
    COMPLETED = "completed"
    ABORTING = "aborting"
    ABORTED = "aborted"
    FAULTED = "faulted"
    INTERRUPTED = "interrupted"


S = JobState
_STOPS = {S.ABORTING, S.FAULTED, S.INTERRUPTED}

TRANSITIONS: dict[JobState, frozenset[JobState]] = {
    S.QUEUED: frozenset({S.STARTING, S.ABORTED, S.FAULTED, S.INTERRUPTED}),
    S.STARTING: frozenset({S.RUNNING, *_STOPS}),
    S.RUNNING: frozenset({S.HOLDING, S.COMPLETING, *_STOPS}),
    S.HOLDING: frozenset({S.HELD, S.RUNNING, S.COMPLETING, *_STOPS}),  # resume cancels a hold
    S.HELD: frozenset({S.RUNNING, S.COMPLETING, *_STOPS}),
    S.COMPLETING: frozenset({S.COMPLETED, S.FAULTED, S.INTERRUPTED}),
    S.ABORTING: frozenset({S.ABORTED, S.FAULTED, S.INTERRUPTED}),
    S.COMPLETED: frozenset(),
    S.ABORTED: frozenset(),
    S.FAULTED: frozenset({S.STARTING, S.ABORTED}),
    S.INTERRUPTED: frozenset({S.STARTING, S.ABORTED}),
}

ACTIVE: frozenset[JobState] = frozenset(
    {S.QUEUED, S.STARTING, S.RUNNING, S.HOLDING, S.HELD, S.COMPLETING, S.ABORTING})
FINAL: frozenset[JobState] = frozenset({S.COMPLETED, S.ABORTED})
RESUMABLE: frozenset[JobState] = frozenset({S.INTERRUPTED, S.FAULTED})
# States after which the event stream of a job ends (until it is resumed).
SETTLED: frozenset[JobState] = frozenset({S.COMPLETED, S.ABORTED, S.FAULTED, S.INTERRUPTED})


def check_transition(src: JobState | str, dst: JobState | str, what: str = "") -> JobState:
    """Return ``dst`` as a JobState or raise InvalidTransition naming both states."""
    s, d = JobState(src), JobState(dst)
    if d not in TRANSITIONS[s]:
        allowed = ", ".join(sorted(TRANSITIONS[s])) or "none (final state)"
        raise InvalidTransition(
            f"{what or 'transition'} not allowed: job is {s.value}, cannot go to {d.value}"
            f" (allowed from {s.value}: {allowed})")
    return d


#: why a job ended faulted (its ``stats["cause"]``): a drive or bus stop, a move that does not fit
#: the machine, a plan that does not match it, or a defect of ours
CAUSE_DRIVE, CAUSE_INFEASIBLE, CAUSE_INVALID, CAUSE_INTERNAL, CAUSE_STORAGE = (
    "drive", "infeasible", "invalid", "internal", "storage")
