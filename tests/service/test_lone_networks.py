"""A model with lone networks (Manifest.lone_networks, `trajpred compose`): a track whose surroundings
are unknown is predicted by the lone networks, every track of an observed scene by the scene
networks, a batch of both by each in its rows; and what cannot go together is refused naming why."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from app.core.manifest import ManifestError, load_manifest
from app.core.surroundings import scene_surroundings, unknown_surroundings
from app.predictor import Predictor
from app.scene import Scene
from training.compose import LONE_DIR, compose
from training.model_dir import Revision

LANE_M = 3.6576
MARKINGS = np.array([LANE_M * k for k in range(8)])  # the untrained models' road
FIELDS = ("probabilities", "mode_x", "mode_y", "sigma_x", "sigma_y")
REVISION = Revision("0" * 40, ())


@pytest.fixture(scope="module")
def composed_dir(tmp_path_factory, untrained_short_model, untrained_short_own_model):
    out = tmp_path_factory.mktemp("store") / "dual_lstm" / "7"
    return compose(untrained_short_model[0], untrained_short_own_model[0], out, REVISION, "trajpred compose ...")


@pytest.fixture(scope="module")
def composed(composed_dir) -> Predictor:
    return Predictor(composed_dir)


@pytest.fixture(scope="module")
def scene_only(untrained_short_model) -> Predictor:
    return Predictor(untrained_short_model[0])


@pytest.fixture(scope="module")
def lone_only(untrained_short_own_model) -> Predictor:
    return Predictor(untrained_short_own_model[0])


def tracks(n: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """(n, 50) x, y m of n >= 2 vehicles in lanes 1-3 near each other, the second with a 2 s history."""
    k = np.arange(50) * 0.1
    lanes = 1 + np.arange(n) % 3
    x = (lanes[:, None] + 0.4) * LANE_M + 0.03 * np.arange(n)[:, None] * k
    y = 100.0 + 9.0 * np.arange(n)[:, None] + (14.0 + np.arange(n)[:, None]) * k
    x[1, :30] = y[1, :30] = np.nan
    return x, y


def assert_same(got, want, rows=slice(None)) -> None:
    for name in FIELDS:
        np.testing.assert_array_equal(getattr(got, name)[rows], getattr(want, name), err_msg=name)


def test_the_composed_directory_is_the_scene_model_with_the_lone_model_inside(composed_dir, untrained_short_model):
    manifest = load_manifest(composed_dir)
    assert (manifest.name, manifest.version, manifest.lone_networks) == ("dual_lstm", "7", LONE_DIR)
    assert manifest.contract == load_manifest(untrained_short_model[0]).contract
    assert manifest.training.model_dump()["composed"]["command"] == "trajpred compose ..."
    assert manifest.metrics == {}  # until evaluated
    assert "lone networks (lone/" in manifest.trained_on.description
    assert not load_manifest(composed_dir / LONE_DIR).lone_networks


def test_a_lone_track_gets_the_lone_networks_answer_and_a_scene_the_scene_networks(composed, scene_only, lone_only):
    x, y = tracks()
    # No neighbours given, or the lone rows of unknown_surroundings: the lone networks, exactly.
    assert_same(composed.predict(x, y), lone_only.predict(x, y))
    assert_same(composed.predict(x, y, MARKINGS, unknown_surroundings(x, MARKINGS)), lone_only.predict(x, y))
    # An observed scene: the scene networks, exactly, and not what the lone networks say.
    neighbours = scene_surroundings(x, y, MARKINGS)
    in_scene = composed.predict(x, y, MARKINGS, neighbours)
    assert_same(in_scene, scene_only.predict(x, y, MARKINGS, neighbours))
    assert not np.array_equal(in_scene.mode_y, lone_only.predict(x, y).mode_y)


def test_a_batch_of_lone_tracks_and_scene_tracks_is_answered_by_each_in_its_rows(composed, scene_only, lone_only):
    # As the batcher joins a single-track request's row to a scene's rows in one call.
    x, y = tracks()
    neighbours = scene_surroundings(x, y, MARKINGS)
    lone_rows = np.array([1, 3])  # track 1 has a 2 s history
    neighbours[lone_rows] = unknown_surroundings(x[lone_rows], MARKINGS)
    scene_rows = np.array([0, 2])
    got = composed.predict(x, y, MARKINGS, neighbours)
    assert_same(got, lone_only.predict(x[lone_rows], y[lone_rows]), lone_rows)
    assert_same(got, scene_only.predict(x[scene_rows], y[scene_rows], MARKINGS, neighbours[scene_rows]), scene_rows)


def test_the_service_answers_a_single_track_request_with_the_lone_networks(
    make_client, make_history, composed, lone_only, scene_only
):
    client = make_client(served=composed)
    track = make_history(lane=2)
    r = client.post("/v1/predict", json={"tracks": [{"track_id": "a", **track}]})
    assert r.status_code == 200, r.text
    answer = r.json()["predictions"][0]
    want = lone_only.predict(np.array([track["x"]]), np.array([track["y"]]))
    best = int(want.best[0])
    np.testing.assert_allclose(answer["trajectory"]["y"], want.mode_y[0, best], atol=1e-3)
    # With a vehicle beside it, the same track is a scene's and the scene networks answer.
    beside = {"track_id": "b", "x": [v + LANE_M for v in track["x"]], "y": [v + 5.0 for v in track["y"]]}
    r = client.post("/v1/predict", json={"tracks": [{"track_id": "a", **track}], "context": [beside]})
    assert r.status_code == 200, r.text
    scene = Scene(
        ("a",), np.array([track["x"]]), np.array([track["y"]]), None, np.array([beside["x"]]), np.array([beside["y"]])
    )
    want = scene_only.predict_scene(scene)
    best = int(want.best[0])
    np.testing.assert_allclose(r.json()["predictions"][0]["trajectory"]["y"], want.mode_y[0, best], atol=1e-3)


def test_a_vehicle_alone_in_a_sensor_frame_is_a_scene_s_not_lone(composed, scene_only, lone_only):
    # A stream frame is all the sensor sees: a vehicle alone in it is alone on the road, observed.
    x, y = (v[:1] for v in tracks())
    frame = Scene(("a",), x, y, sensor_frame=True)
    assert_same(composed.predict_scene(frame), scene_only.predict_scene(frame))
    assert not np.array_equal(composed.predict_scene(frame).mode_y, lone_only.predict(x, y).mode_y)


def test_what_cannot_be_lone_networks_is_refused_naming_why(
    tmp_path, untrained_short_model, untrained_short_own_model, untrained_model, composed_dir
):
    with pytest.raises(ValueError, match="the model does not see the surroundings"):
        compose(untrained_short_own_model[0], untrained_short_own_model[0], tmp_path / "a" / "1", REVISION, "")
    with pytest.raises(ValueError, match="the lone networks see the surroundings"):
        compose(untrained_short_model[0], untrained_short_model[0], tmp_path / "b" / "1", REVISION, "")
    # untrained_model: 50-step histories, no spreads.
    with pytest.raises(ValueError, match="need 50 history steps, the model 10.*one has spreads and the other not"):
        compose(untrained_short_model[0], untrained_model[0], tmp_path / "c" / "1", REVISION, "")
    # Lone networks of their own; spreads of another distribution (a Student-t lone model).
    with pytest.raises(ValueError, match="the lone networks see the surroundings.*lone networks of their own"):
        compose(untrained_short_model[0], composed_dir, tmp_path / "d" / "1", REVISION, "")
    student_t = tmp_path / "student_t"
    shutil.copytree(untrained_short_own_model[0], student_t)
    manifest = json.loads((student_t / "manifest.json").read_text())
    manifest["spread"]["calibration"] = {"distribution": "student_t", "dof_x": [4.0] * 50, "dof_y": [4.0] * 50}
    (student_t / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ValueError, match="their spreads are different distributions"):
        compose(untrained_short_model[0], student_t, tmp_path / "e" / "1", REVISION, "")
    assert not any((tmp_path / name).exists() for name in "abcde")  # nothing half-written


def test_a_manifest_naming_lone_networks_outside_or_missing_is_refused(tmp_path, composed_dir):
    model = tmp_path / "m"
    shutil.copytree(composed_dir, model)
    manifest = json.loads((model / "manifest.json").read_text())
    for bad in ("../lone", "."):
        (model / "manifest.json").write_text(json.dumps({**manifest, "lone_networks": bad}))
        with pytest.raises(ManifestError, match="lone_networks: must name a directory inside the model directory"):
            load_manifest(model)
    (model / "manifest.json").write_text(json.dumps(manifest))
    shutil.rmtree(model / LONE_DIR)
    with pytest.raises(ManifestError, match="lone_networks 'lone' is not a model directory inside it"):
        Predictor(model)
