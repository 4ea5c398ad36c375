"""Schema fuzzing: schemathesis generates requests from the service's own OpenAPI, every operation,
valid and invalid, and checks each answer: never a 5xx, and status, content type, headers and body
as the schema documents them.

In-process (ASGI, the real untrained model behind it), so no port and no server process. The suite
runs 100 examples per operation; TRAJPRED_FUZZ_EXAMPLES sets more.
"""

from __future__ import annotations

import os
from collections import Counter

import pytest
import schemathesis
from hypothesis import HealthCheck, settings
from schemathesis.specs.openapi.checks import positive_data_acceptance

from app.service import create_app
from app.settings import Settings

# Per operation. Generating 50-float histories dominates (up to 0.5 s a case with both cores
# busy), so the suite's run stays near 30 s. The long run is opt-in rather than `slow`-marked,
# because CI runs the slow tests too: TRAJPRED_FUZZ_EXAMPLES=1500 pytest tests/service/test_fuzz_schema.py -s
EXAMPLES = int(os.environ.get("TRAJPRED_FUZZ_EXAMPLES", "100"))

CASES: Counter[tuple[str, int]] = Counter()
"""(operation, status) -> cases sent; printed at the end of the module (pytest -s) for the record."""

# Schema-valid is not the same as acceptable: a history off the road or lane markings not
# increasing match the JSON schema and are still refused with a 422 that names the field. The
# check that expects every schema-valid body to be accepted is therefore left out; every other
# check, and "no 5xx" above all, runs.
EXCLUDED = [positive_data_acceptance]

FUZZ_SETTINGS = dict(
    deadline=None,  # 2 shared cores: one slow call is not a failure
    derandomize=True,  # the same cases on every run, so CI failures reproduce
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.filter_too_much, HealthCheck.data_too_large],
)


@pytest.fixture(scope="module")
def fuzzed_app(predictor):
    """One app for every case: its lifespan (model workers) is started once by schemathesis."""
    yield create_app(Settings(), predictor)
    print(f"\nschemathesis cases: {sum(CASES.values())}, by (operation, status): {dict(sorted(CASES.items()))}")


@pytest.fixture
def api_schema(fuzzed_app):
    return schemathesis.openapi.from_asgi("/openapi.json", fuzzed_app)


schema = schemathesis.pytest.from_fixture("api_schema")


@schema.parametrize()
@settings(max_examples=EXAMPLES, **FUZZ_SETTINGS)
def test_every_operation_answers_as_documented(case):
    response = case.call_and_validate(excluded_checks=EXCLUDED)
    CASES[(f"{case.method} {case.path}", response.status_code)] += 1
    assert response.status_code < 500, response.text
