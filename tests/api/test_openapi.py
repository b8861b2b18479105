"""Every route of the service documents its answer: a response model for JSON, a media type
for CSV, SVG, text and the event stream; and ``/openapi.json`` shows a schema for each."""
from __future__ import annotations

import pytest
from fastapi.routing import APIRoute
from fastapi.testclient import TestClient

from app.main import create_app

NO_BODY = {204, 304}


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    return create_app(None, tmp_path_factory.mktemp("openapi"))


def _api_routes(routes) -> list[APIRoute]:
    """The documented routes, also those of included routers (which this FastAPI keeps as
    one entry per router, with the router's own routes in ``original_router``)."""
    out = []
    for r in routes:
        inner = getattr(r, "original_router", None)
        if inner is not None:
            out += _api_routes(inner.routes)
        elif isinstance(r, APIRoute) and r.include_in_schema:
            out.append(r)
    return out


def test_every_route_has_a_response_model_or_a_non_json_media_type(app):
    routes = _api_routes(app.routes)
    assert len(routes) >= 26
    undocumented = []
    for r in routes:
        if r.status_code in NO_BODY:
            continue
        media = getattr(r.response_class, "media_type", None)
        if r.response_model is None and media in (None, "application/json"):
            undocumented.append(f"{sorted(r.methods)} {r.path}")
        elif r.response_model in (dict, list):
            undocumented.append(f"{sorted(r.methods)} {r.path} (a bare {r.response_model})")
    assert undocumented == []


def _resolve(spec: dict, schema: dict) -> dict:
    while "$ref" in schema:
        name = schema["$ref"].rsplit("/", 1)[-1]
        assert schema["$ref"] == f"#/components/schemas/{name}"
        schema = spec["components"]["schemas"][name]
    return schema


def test_openapi_shows_a_schema_for_every_answer(app):
    spec = TestClient(app).get("/openapi.json").json()
    missing = []
    for path, ops in spec["paths"].items():
        for method, op in ops.items():
            for status, answer in op["responses"].items():
                if int(status) in NO_BODY:
                    continue
                content = answer.get("content") or {}
                if not content:
                    missing.append(f"{method} {path} {status}: no content")
                for media, entry in content.items():
                    schema = entry.get("schema") or {}
                    if not schema:
                        missing.append(f"{method} {path} {status} {media}: no schema")
                    elif media == "application/json":
                        resolved = _resolve(spec, schema)
                        if resolved.get("type") != "object" or not resolved.get("properties"):
                            missing.append(f"{method} {path} {status}: {resolved}")
                        if int(status) >= 400 and resolved.get("title") != "ErrorBody":
                            missing.append(f"{method} {path} {status}: not the error body")
    assert missing == []


def test_no_framework_validation_error_shape(app):
    """422 answers are ours (``{error, detail, problems}``), not FastAPI's default."""
    spec = TestClient(app).get("/openapi.json").json()
    assert "HTTPValidationError" not in spec["components"]["schemas"]
