"""Schema fuzzing of POST /v1/predict on a model with surroundings: the scene path (context tracks,
one road, the surroundings of whatever positions the schema allows) never answers with a 5xx.

As tests/service/test_fuzz_schema.py, on the untrained scene model and its one scene-specific
operation; TRAJPRED_FUZZ_EXAMPLES sets more examples here too (default 50: the other suite covers
the rest of the API).
"""

from __future__ import annotations

import os

import pytest
import schemathesis
from hypothesis import settings

from app.predictor import Predictor
from app.service import create_app
from app.settings import Settings
from tests.service.test_fuzz_schema import EXCLUDED, FUZZ_SETTINGS

EXAMPLES = int(os.environ.get("TRAJPRED_FUZZ_EXAMPLES", "50"))


@pytest.fixture(scope="module")
def scene_app(untrained_scene_model):
    return create_app(Settings(), Predictor(untrained_scene_model[0]))


@pytest.fixture
def scene_schema(scene_app):
    return schemathesis.openapi.from_asgi("/openapi.json", scene_app)


schema = schemathesis.pytest.from_fixture("scene_schema").include(path="/v1/predict", method="POST")


@schema.parametrize()
@settings(max_examples=EXAMPLES, **FUZZ_SETTINGS)
def test_a_model_with_surroundings_answers_every_request_as_documented(case):
    response = case.call_and_validate(excluded_checks=EXCLUDED)
    assert response.status_code < 500, response.text
