"""The Scene type and PredictionPipeline.predict_scene: the scene's surroundings over tracks and
context, for a model that uses them only."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.contract import HISTORY_STEPS
from app.core.surroundings import scene_surroundings
from app.predictor import Predictor
from app.scene import Scene

LANE_M = 3.6576
MARKINGS = np.array([LANE_M * k for k in range(8)])  # the untrained models' road


@pytest.fixture(scope="module")
def scene_predictor(untrained_scene_model) -> Predictor:
    return Predictor(untrained_scene_model[0])


def a_scene(markings=None) -> Scene:
    """Three tracks in lanes 1 and 2 and two context vehicles seen for 3 s and 0.1 s, around them."""
    k = np.arange(HISTORY_STEPS) * 0.1
    lanes, starts, speeds = np.array([1, 1, 2]), np.array([100.0, 118.0, 108.0]), np.array([15.0, 14.0, 17.0])
    x = (lanes[:, None] + 0.4) * LANE_M + 0.02 * k
    y = starts[:, None] + speeds[:, None] * k
    context_x = np.full((2, HISTORY_STEPS), np.nan)
    context_y = np.full((2, HISTORY_STEPS), np.nan)
    context_x[0, 20:], context_y[0, 20:] = 2.6 * LANE_M, 95.0 + 16.0 * k[20:]  # lane 2, behind
    context_x[1, -1:], context_y[1, -1:] = 0.5 * LANE_M, 112.0  # lane 0, just seen
    return Scene(("a", "b", "c"), x, y, markings, context_x, context_y)


def test_predict_scene_is_predict_with_the_surroundings_of_tracks_and_context(scene_predictor):
    scene = a_scene()
    every = scene_surroundings(
        np.concatenate([scene.x, scene.context_x]), np.concatenate([scene.y, scene.context_y]), MARKINGS
    )
    want = scene_predictor.predict(scene.x, scene.y, None, neighbours=every[:3])
    got = scene_predictor.predict_scene(scene)
    for name in ("probabilities", "mode_x", "mode_y", "sigma_x", "sigma_y"):
        np.testing.assert_array_equal(getattr(got, name), getattr(want, name), err_msg=name)
    # The context matters: without it, b and c lose a neighbour.
    lone = scene_predictor.predict_scene(Scene(scene.track_ids, scene.x, scene.y))
    assert not np.array_equal(lone.mode_y, got.mode_y)
    np.testing.assert_array_equal(scene_predictor.scene_neighbours(scene), every[:3])


def test_the_scene_road_is_the_one_its_surroundings_are_found_on(scene_predictor):
    wide = np.array([LANE_M * k for k in range(-1, 8)])  # a lane more on the left: other lane indices
    scene = a_scene(wide)
    every = scene_surroundings(
        np.concatenate([scene.x, scene.context_x]), np.concatenate([scene.y, scene.context_y]), wide
    )
    np.testing.assert_array_equal(scene_predictor.scene_neighbours(scene), every[:3])
    want = scene_predictor.predict(scene.x, scene.y, wide, every[:3])
    np.testing.assert_array_equal(scene_predictor.predict_scene(scene).mode_x, want.mode_x)


def test_an_eight_feature_model_computes_no_surroundings(predictor):
    scene = a_scene()
    assert not predictor.uses_surroundings and predictor.scene_neighbours(scene) is None
    got = predictor.predict_scene(scene)
    want = predictor.predict(scene.x, scene.y)
    np.testing.assert_array_equal(got.mode_y, want.mode_y)
    np.testing.assert_array_equal(got.probabilities, want.probabilities)


def test_a_scene_on_several_roads_has_no_surroundings_and_no_predict_scene(scene_predictor):
    scene = a_scene()
    several = Scene(scene.track_ids, scene.x, scene.y, track_markings=(None, MARKINGS[:4], None))
    with pytest.raises(ValueError, match="different roads"):
        scene_predictor.predict_scene(several)
    with pytest.raises(ValueError, match="different roads"):
        several.surroundings(MARKINGS)


@pytest.mark.parametrize(
    ("case", "make"),
    [
        ("ids and rows differ", lambda s: Scene(("a",), s.x, s.y)),
        ("x and y differ", lambda s: Scene(s.track_ids, s.x, s.y[:, 1:])),
        ("context not on the grid", lambda s: Scene(s.track_ids, s.x, s.y, None, s.context_x[:, 1:], s.context_y)),
        (
            "per-track roads with context",
            lambda s: Scene(s.track_ids, s.x, s.y, None, s.context_x, s.context_y, None, (None,) * 3),
        ),
    ],
)
def test_a_scene_refuses_arrays_that_do_not_fit(case, make):
    with pytest.raises(ValueError):
        make(a_scene())
