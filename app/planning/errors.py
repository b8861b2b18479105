"""Error tree of the planning core.

Every error names the request field (dotted path, e.g. ``cleaning.brush_diameter_mm``) and the
rule it broke, so the CLI and the REST layer can report it without re-parsing the message.
"""
from __future__ import annotations

from typing import Any


class PicklesByState:
    """Exception mixin: pickle by state (args and attributes), not by constructor arguments.

    Errors cross process boundaries (the planner worker, the motion process) pickled; a subclass
    with keyword-only arguments (VerificationFailed) would not unpickle by its constructor and
    would break the worker pool (→ 503). The job layer's tree uses it too."""

    args: tuple[Any, ...]     # the Exception it is mixed into holds them

    def __reduce__(self) -> tuple[Any, ...]:
        return _restore, (type(self), self.args, dict(self.__dict__))


def _restore(cls: type[Exception], args: tuple[Any, ...], state: dict[str, Any]) -> Exception:
    """Rebuild an error of ``cls`` from its ``args`` and attributes (see ``__reduce__``)."""
    err = cls.__new__(cls)
    Exception.__init__(err, *args)
    err.__dict__.update(state)
    return err


class PlanningError(PicklesByState, Exception):
    """Base of every planning failure."""

    def __init__(self, message: str, *, field: str | None = None) -> None:
        super().__init__(message)
        self.message = message
        self.field = field

    def __str__(self) -> str:  # one line, field first
        return f"{self.field}: {self.message}" if self.field else self.message


class InvalidRequest(PlanningError, ValueError):
    """Malformed input: raised before any work is done."""


class InfeasiblePlan(PlanningError):
    """A valid request that this machine cannot execute (brush cannot reach, mold outside the
    workspace, pulse rate too high, …)."""


class VerificationFailed(InfeasiblePlan):
    """The sampled stream broke a limit. Names layer, time, axis, value and limit."""

    def __init__(self, message: str, *, layer: int | None, t_s: float, axis: str,
                 value: float, limit: float, quantity: str, field: str | None = None) -> None:
        super().__init__(message, field=field)
        self.layer = layer
        self.t_s = t_s
        self.axis = axis
        self.value = value
        self.limit = limit
        self.quantity = quantity
