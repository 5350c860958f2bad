"""Property-based fuzz of the OpenAPI schema (schemathesis): no 5xx, responses match the schema.

Bounded: a few dozen examples per operation, derandomised (tests/conftest.py), well under a
minute on 2 cores. Runs through the real ASGI app.
"""

import warnings

import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's httpx/httpx2 notice at import
    from footlab.server.app import create_app

app = create_app()
# GET /api/reproduce takes no input and computes the whole report once (~10 s): it has its
# own tests in tests/test_reproduce.py.
schema = schemathesis.openapi.from_asgi("/openapi.json", app).exclude(path="/api/reproduce")


@schema.parametrize()
@settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
def test_openapi_fuzz(case):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        response = case.call()
    assert response.status_code < 500, (
        f"{case.method} {case.path}: {response.status_code} {response.text[:300]}"
    )
    # Not "positive data acceptance": the schema cannot say that Q must be 4 x 4 and PSD, so
    # schema-valid bodies are often (rightly) a 422; those must be documented and well-formed.
    case.validate_response(
        response,
        checks=[
            not_a_server_error,
            status_code_conformance,
            content_type_conformance,
            response_schema_conformance,
        ],
    )
    assert app.state.unexpected_errors == 0
