"""Schema-based fuzz (schemathesis) over the OpenAPI spec of the running service: no 500, and
every answer conforms to what the spec says of it (status code, media type, body schema).

The service runs as a child process (real lifespan, simulated drives) and is called over HTTP
with the operator token, so every operation is reached past authentication. Examples are
bounded to keep the run well under a minute.
"""
from __future__ import annotations

import json
import os

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

from .support import OP, Service, service_settings

MAX_EXAMPLES = 25
CONFORMANCE = [status_code_conformance, content_type_conformance, response_schema_conformance]


@pytest.fixture(scope="module")
def fuzz_service(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("fuzz")
    cfg = tmp / "settings.json"
    cfg.write_text(json.dumps(service_settings().model_dump(mode="json")))
    svc = Service(cfg, tmp / "data")
    yield svc
    svc.stop()


@pytest.fixture(scope="module")
def api_schema(fuzz_service):
    loaded = schemathesis.openapi.from_url(f"{fuzz_service.url}/openapi.json")
    loaded.config.phases.update(phases=["examples", "fuzzing"])  # bounded: no coverage sweep
    return loaded


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
# reproducible in CI (the same examples every run); random elsewhere, to keep exploring
@settings(max_examples=MAX_EXAMPLES, deadline=None, derandomize=bool(os.environ.get("CI")),
          suppress_health_check=list(HealthCheck))
def test_no_server_error_and_answers_match_the_spec(case):
    if case.path.endswith("/events"):
        return  # an endless stream by design (covered by the SSE tests)
    case.headers = {**(case.headers or {}), **OP}
    response = case.call(timeout=30)
    assert response.status_code < 500, (case.method, case.path, response.text[:500])
    if response.status_code >= 400:
        body = response.json()
        assert isinstance(body.get("error"), str) and isinstance(body.get("detail"), str)
    case.validate_response(response, checks=CONFORMANCE)
