"""The service's sentences for people: one table of reason codes → English templates.

Every reason the service gives for a job's state, an alarm or the drives' readiness is a
:class:`Reason`: a code from :data:`REASONS` and the values of its ``{placeholders}``. The API
sends the English text (``reason``) beside the code and its values (``reason_code``,
``reason_args``), so the console can say it in the operator's language (its table is
``labels.js``, keys ``reason.<code>``, checked against this one by the tests) and an HMI can
key on the code instead of parsing a sentence. Values are numbers, names and technical details
(a drive's decoded fault, an exception's message) that stay as they are in every language.
"""
from __future__ import annotations

import string
from dataclasses import dataclass, field
from typing import Any

from .planning.plan import WARNINGS

#: code → English template; the placeholders are the keys of ``Reason.args``
REASONS: dict[str, str] = {
    # a job's state changes
    "job.queued": "by {who}",
    "job.started": "started by {who}",
    "job.resumed": "resumed by {who}",
    "job.resumed_from": "resumed by {who} from layer {layer}",
    "job.hold": "hold by {who}",
    "job.override_hold": "feed override 0 % by {who}",
    "job.override_resumed": "feed override {percent} % by {who}",
    "job.held": "at standstill on the path",
    "job.cleaning": "cleaning from layer {layer}: approach {approach_s} s, {total_s} s in all",
    "job.completing": "last cycle acknowledged",
    "job.completed": "all layers done",
    "job.stopping": "{action} by {who}",
    "job.stopped": "{action} by {who}: stopped along the path",
    "job.stopped_by_stream": "{detail}: stopped along the path",
    "job.stopped_idle": "{action} by {who} (no motion)",
    "job.stopped_before_motion": "stopped before motion",
    "job.restarted": "the service (re)started while the job was {state}",
    "job.shutdown": "service shut down during the job ({detail})",
    "job.shutdown_fault": "service shut down: {detail}",
    # why a job faulted (also the alarm's message)
    "fault.drive": "drive fault: {fault}",
    "fault.drive_detail": "drive fault: {fault} ({detail})",
    "fault.stream": "{detail}",
    "fault.internal": "internal error: {detail}",
    "fault.storage": "stopped along the path: the data directory {dir} cannot be written ({cause})",
    # the data directory
    "storage.ok": "writable",
    "storage.unwritable": "the data directory {dir} cannot be written ({cause}); {waiting} record(s)"
                          " wait to be written: free space there",
    # the drives' readiness
    "drives.ready": "ready",
    "drives.not_open": "drive system not open",
    "drives.failed": "{detail}; POST /api/v1/drives/reset restarts it",
    "drives.not_commissioned": "drives not commissioned: POST /api/v1/drives/reset",
    "drives.commission_failed": "{detail}",
    "drives.axis_fault": "axis {axis} (node {node}) in fault: {fault}; POST /api/v1/drives/reset",
    "drives.unreferenced": "axes {axes} not referenced: POST /api/v1/drives/home first",
    # what a plan warns about (the planner's own table)
    **WARNINGS,
}

#: the words a reason's ``action`` value can be (the console translates them too)
ACTIONS = ("abort", "quick-stop")


def placeholders(template: str) -> set[str]:
    return {name for _, name, _, _ in string.Formatter().parse(template) if name}


@dataclass(frozen=True)
class Reason:
    """code : a key of :data:`REASONS`; args : its placeholders' values (str or number)."""

    code: str
    args: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.code not in REASONS:
            raise KeyError(f"unknown reason code {self.code!r}")
        missing = placeholders(REASONS[self.code]) - set(self.args)
        if missing:
            raise KeyError(f"reason {self.code!r} needs {sorted(missing)}")

    @property
    def text(self) -> str:
        return REASONS[self.code].format(**self.args)

    def __str__(self) -> str:
        return self.text


def reason(code: str, **args: Any) -> Reason:
    return Reason(code, args)


def said(why: Reason, key: str = "reason") -> dict[str, Any]:
    """The three fields an answer or event carries for a reason: ``{key}`` (English),
    ``{key}_code`` and ``{key}_args``."""
    return {key: why.text, f"{key}_code": why.code, f"{key}_args": dict(why.args)}
