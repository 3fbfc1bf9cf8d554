"""Schemathesis over the review router's OpenAPI: no generated request gets a 5xx or breaks the schema.

Every operation is fuzzed with valid and invalid inputs (schemathesis' positive and negative modes),
both with random trial ids and with the ids of real trials, so that requests get past the 404 and
reach the frames, the telemetry gate and the annotation store. Schemathesis' fixture-based loader
(``schemathesis.pytest.from_fixture``) fails under pytest 9.2 (it reads ``request.node._nodeid``),
so the operations' hypothesis strategies are driven directly.
"""

from __future__ import annotations

import pytest
import schemathesis
from fastapi.testclient import TestClient
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from schemathesis import GenerationMode
from schemathesis.checks import not_a_server_error
from schemathesis.specs.openapi.checks import (
    content_type_conformance,
    negative_data_rejection,
    response_schema_conformance,
    status_code_conformance,
)
from test_review_data import make_review_dirs, review_app

CHECKS = [
    not_a_server_error,
    status_code_conformance,
    content_type_conformance,
    response_schema_conformance,
    negative_data_rejection,
]
OPERATIONS = [
    ("GET", "/api/review/config"),
    ("GET", "/api/review/runs"),
    ("GET", "/api/review/trials"),
    ("GET", "/api/review/trials/{trial_id}"),
    ("GET", "/api/review/trials/{trial_id}/frames/{view}"),
    ("GET", "/api/review/trials/{trial_id}/telemetry"),
    ("POST", "/api/review/trials/{trial_id}/viewer"),
    ("GET", "/api/review/trials/{trial_id}/annotations"),
    ("POST", "/api/review/trials/{trial_id}/annotations"),
    ("GET", "/api/review/export"),
    ("GET", "/api/review/results"),
]


@pytest.fixture(scope="module", params=[True, False], ids=["blinded", "unblinded"])
def api(request, tmp_path_factory):
    results, recordings = make_review_dirs(tmp_path_factory.mktemp("fuzz"))
    app = review_app(results, recordings, blinded=request.param)
    ids = [t["id"] for t in TestClient(app).get("/api/review/trials").json()][:2]
    return schemathesis.openapi.from_asgi("/openapi.json", app), ids


def test_the_operations_are_all_covered(api):
    schema, _ = api
    found = {(op.ok().method.upper(), op.ok().path) for op in schema.get_all_operations()}
    assert found == set(OPERATIONS)


@pytest.mark.parametrize(
    "examples", [pytest.param(8, id="quick"), pytest.param(80, id="thorough", marks=pytest.mark.slow)]
)
@pytest.mark.parametrize(("method", "path"), OPERATIONS)
def test_no_server_errors(api, method, path, examples):
    schema, ids = api
    op = schema[path][method]
    pinned = [{"trial_id": t} for t in ids] if "{trial_id}" in path else []
    strategies = [
        op.as_strategy(mode, path_parameters=pins)
        for mode in (GenerationMode.POSITIVE, GenerationMode.NEGATIVE)
        for pins in [None, *pinned]
    ]

    @given(case=st.one_of(strategies))
    @settings(max_examples=examples, deadline=None, suppress_health_check=list(HealthCheck), database=None)
    def fuzz(case):
        case.call_and_validate(checks=CHECKS)

    fuzz()
