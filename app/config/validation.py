"""Turning pydantic validation errors into ``(field, rule)`` pairs for people.

Used by the settings loader, the CLI and the REST error handler, so a bad value is reported the
same way everywhere: the dotted field path (``axes.x.v_max``, ``cleaning.brush_diameter_mm``)
and the rule it broke.
"""
from __future__ import annotations

import re
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from pydantic import ValidationError

#: values of discriminator fields (e.g. mold shapes); pydantic puts the chosen tag into the error
#: location ("mold.plum_blossom.r0_mm"), which is not a field name people can find: drop it.
DISCRIMINATOR_TAGS: set[str] = set()
_RELATIVE_FIELD = re.compile(r"^([a-z_][a-z0-9_]*(?:\.[a-z_][a-z0-9_]*)*): (.+)$", re.S)


@dataclass(frozen=True)
class FieldProblem:
    field: str
    rule: str

    def __str__(self) -> str:
        return f"{self.field}: {self.rule}" if self.field else self.rule


def dotted(loc: Iterable[Any]) -> str:
    """``('axes', 'x', 'v_max')`` → ``'axes.x.v_max'``; list indices as ``[i]``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out


def _rule(err: Mapping[str, Any]) -> str:
    msg = str(err.get("msg", "invalid value"))
    # pydantic prefixes messages of custom validators with "Value error, "; drop it
    for prefix in ("Value error, ", "Assertion failed, "):
        if msg.startswith(prefix):
            msg = msg[len(prefix):]
    if err.get("type") == "extra_forbidden":
        msg = "unknown field (not part of the contract)"
    elif err.get("type") == "missing":
        msg = "required field is missing"
    if "input" in err and err.get("type") not in ("missing", "extra_forbidden", "model_type",
                                                   "dict_type"):
        value = err["input"]
        if isinstance(value, (int, float, str, bool)) or value is None:
            shown = repr(value)
            if len(shown) > 60:  # a 10 KB string or a 300-digit number is not echoed
                shown = f"{shown[:40]}… ({len(shown)} characters)"
            msg += f" (got {shown})"
    return msg


def problems(exc: ValidationError | list[dict[str, Any]], prefix: str = "",
             ) -> list[FieldProblem]:
    """All problems of a pydantic error (or its ``errors()`` list), with dotted field paths.

    A model validator may start its message with a field name relative to its model
    (``"amplitude_mm: must be < r0_mm"``); that name is moved into the field path.
    """
    errors = exc.errors() if isinstance(exc, ValidationError) else exc
    out = []
    for err in errors:
        loc = [p for p in err.get("loc", ()) if p != "body"]
        loc = [p for p in loc if not (isinstance(p, str) and p in DISCRIMINATOR_TAGS)]
        rule = _rule(err)
        if err.get("type") == "union_tag_invalid":
            loc.append(str(err.get("ctx", {}).get("discriminator", "")).strip("'") or "type")
            ctx = err.get("ctx", {})
            rule = f"unknown value {ctx.get('tag')!r}; expected one of {ctx.get('expected_tags')}"
        elif err.get("type") == "union_tag_not_found":
            loc.append(str(err.get("ctx", {}).get("discriminator", "")).strip("'") or "type")
            rule = "required field is missing"
        m = _RELATIVE_FIELD.match(rule)
        if m:
            loc.extend(m.group(1).split("."))
            rule = m.group(2)
        field = dotted(loc)
        if prefix:
            field = f"{prefix}.{field}" if field else prefix
        out.append(FieldProblem(field, rule))
    return out


def first_problem(exc: ValidationError, prefix: str = "") -> FieldProblem:
    found = problems(exc, prefix)
    return found[0] if found else FieldProblem(prefix, "invalid")
