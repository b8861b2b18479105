"""One table per vocabulary, and the request reference (docs/request.md) says what the code
accepts."""
from __future__ import annotations

import re
import typing
from pathlib import Path

import pytest

from app import schemas
from app.config import settings
from app.planning.layers import DIRECTIONS
from app.planning.machine import AXES
from app.planning.mold import SHAPES
from app.planning.spline import METHODS
from app.reasons import ACTIONS, REASONS, placeholders, reason
from drivers.config import BITRATES

REQUEST_DOC = (Path(__file__).resolve().parent.parent / "docs" / "request.md").read_text()


def documented_rule(field: str) -> str:
    m = re.search(rf"^\| `{re.escape(field)}` \| (.*) \|$", REQUEST_DOC, re.M)
    assert m, f"docs/request.md has no row for {field}"
    return m.group(1)


def test_the_request_schema_uses_the_core_tables():
    shapes = {typing.get_args(m.model_fields["shape"].annotation)[0]
              for m in typing.get_args(typing.get_args(schemas.Mold)[0])}
    assert shapes == set(SHAPES)
    assert typing.get_args(schemas.Cleaning.model_fields["interpolation"].annotation) == METHODS
    assert typing.get_args(schemas.Cleaning.model_fields["direction"].annotation) == DIRECTIONS
    assert settings.AXIS_NAMES is AXES and settings.CAN_BITRATES is BITRATES


def test_the_request_reference_names_exactly_the_accepted_values():
    shape_rule = re.findall(r"`([a-z_]+)`", documented_rule("mold.shape"))
    assert set(shape_rule) == set(SHAPES)
    method_rule = re.findall(r"`([a-z_0-9]+)`", documented_rule("cleaning.interpolation"))
    assert set(method_rule) == set(METHODS)
    direction_rule = re.findall(r"`([a-z]+)`", documented_rule("cleaning.direction"))
    assert set(direction_rule) == set(DIRECTIONS)


LABELS_JS = (Path(__file__).resolve().parent.parent / "app" / "console" / "static" / "js"
             / "labels.js").read_text()


def console_labels(lang: str) -> dict[str, str]:
    """The console's labels of one language (labels.js: ``en: {…}`` then ``zh: {…}``)."""
    en, zh = LABELS_JS.split("\n  zh: {", 1)
    part = en if lang == "en" else zh
    return dict(re.findall(r'"([\w.\-]+)": "((?:[^"\\]|\\.)*)"', part))


@pytest.mark.parametrize("lang", ["en", "zh"])
def test_the_console_says_every_reason_the_service_gives(lang):
    """Each code of the reason table has a console label in both languages, naming no value
    the code does not carry; each ``action`` a reason names has its word."""
    labels = console_labels(lang)
    missing = [c for c in REASONS if f"reason.{c}" not in labels]
    assert missing == []
    unknown = {c: placeholders(labels[f"reason.{c}"]) - placeholders(t)
               for c, t in REASONS.items()}
    assert {c: p for c, p in unknown.items() if p} == {}
    assert [a for a in ACTIONS if f"act.{a}" not in labels] == []
    extra = [k for k in labels if k.startswith("reason.") and k[7:] not in REASONS]
    assert extra == []


def test_every_reason_code_is_given_somewhere():
    """No dead entries: each code of the table is used by the service's code."""
    root = Path(__file__).resolve().parent.parent / "app"
    source = "\n".join(p.read_text() for p in root.rglob("*.py") if p.name != "reasons.py")
    unused = [c for c in REASONS if f'"{c}"' not in source]
    assert unused == []
    with pytest.raises(KeyError, match="needs"):
        reason("job.hold")
    with pytest.raises(KeyError, match="unknown"):
        reason("job.nothing")
    assert reason("job.hold", who="operator").text == "hold by operator"


def test_the_service_reference_lists_every_reason():
    doc = (Path(__file__).resolve().parent.parent / "docs" / "service.md").read_text()
    listed = dict(re.findall(r"^\| `([a-z_]+\.[a-z_]+)` \| (.*) \|$", doc, re.M))
    assert listed == REASONS
