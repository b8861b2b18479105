"""One table per vocabulary, and the request reference (docs/request.md) says what the code
accepts."""
from __future__ import annotations

import re
import typing
from pathlib import Path

from app import schemas
from app.config import settings
from app.planning.layers import DIRECTIONS
from app.planning.machine import AXES
from app.planning.mold import SHAPES
from app.planning.spline import METHODS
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
