"""Property-based fuzz of the OpenAPI schema (schemathesis): no 5xx, responses match the schema.

Bounded: a few dozen examples per operation, derandomised (tests/conftest.py), well under a
minute on 2 cores. Runs through the real ASGI app.
"""

import fcntl
import os
import warnings

import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    response_schema_conformance,
    status_code_conformance,
)

with warnings.catch_warnings():
    warnings.simplefilter("ignore")  # starlette's httpx/httpx2 notice at import
    from footlab.server.app import create_app

from footlab.server.reproduction import LOCK

app = create_app()
schema = schemathesis.openapi.from_asgi("/openapi.json", app)


@pytest.fixture(scope="module", autouse=True)
def report_being_made(tmp_path_factory):
    """GET /api/reproduce reads $FOOTLAB_REPORT_DIR: here a temporary one whose lock this
    test holds, as the child making the report would. So the route answers 202 (the report
    is being made) and starts nothing; with no lock it would start ``footlab reproduce``,
    a child that computes for a minute and outlives the test."""
    out = tmp_path_factory.mktemp("report")
    fd = os.open(out / LOCK, os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX)
    with pytest.MonkeyPatch.context() as m:
        m.setenv("FOOTLAB_REPORT_DIR", str(out))
        yield out
    os.close(fd)
    assert sorted(p.name for p in out.iterdir()) == [LOCK], "the fuzz started a report"


# One test per operation, named after it. Not schemathesis' ``schema.parametrize()``: its
# items share one node id, and pytest-xdist, which schedules by node id, ran one of them.
OPERATIONS = {op.label: op for op in (r.ok() for r in schema.get_all_operations())}


@pytest.mark.parametrize("label", sorted(OPERATIONS))
def test_openapi_fuzz(label):
    @given(case=OPERATIONS[label].as_strategy())
    @settings(max_examples=25, deadline=None, suppress_health_check=list(HealthCheck))
    def fuzz(case):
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

    fuzz()


def test_every_operation_is_fuzzed():
    paths = {
        r.path for r in app.routes if getattr(r, "include_in_schema", False) and r.path.startswith("/api")
    }
    assert paths <= {op.path for op in OPERATIONS.values()}, paths
    assert len(OPERATIONS) >= 8, sorted(OPERATIONS)
