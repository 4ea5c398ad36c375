"""The contract and the manifest check the service relies on."""

import json
import shutil

import pytest

from app.core import contract
from app.core.manifest import ManifestError, load_manifest


def test_contract_matches_itself_and_names_each_difference():
    assert contract.contract_mismatches(contract.contract_dict()) == []
    changed = contract.contract_dict() | {"history_steps": 30}
    del changed["features"]
    problems = contract.contract_mismatches(changed)
    assert any("history_steps is 30" in p for p in problems)
    assert any("features is missing" in p for p in problems)


def test_feature_and_class_order_are_the_papers():
    assert contract.INTENTIONS == ("keep", "left", "right")
    assert contract.FEATURE_NAMES[:3] == ("x_rel", "x_rel_dot", "x_rel_ddot")
    assert contract.N_FEATURES == 8


def test_manifest_of_a_real_export_loads(untrained_model_dir):
    manifest = load_manifest(untrained_model_dir)
    assert manifest.contract == contract.contract_dict()
    assert manifest.parity.max_abs_diff["trajectory"] <= 1e-4
    assert manifest.spread is None and not manifest.has_spread


@pytest.mark.parametrize(
    ("mutate", "message"),
    [
        (lambda m: m["contract"].update(dt_s=0.04), "contract.dt_s"),
        (lambda m: m["contract"].update(intentions=["keep", "right", "left"]), "contract.intentions"),
        (lambda m: m.pop("road"), "road: Field required"),
        (lambda m: m["road"].update(markings=[0.0]), "road.markings"),
        (lambda m: m.update(spreads={}), "spreads: Extra inputs are not permitted"),
        (lambda m: m["files"].update(trajectory="missing.onnx"), "trajectory model file"),
    ],
)
def test_manifest_that_does_not_match_is_refused(untrained_model_dir, tmp_path, mutate, message):
    copy = tmp_path / "model"
    shutil.copytree(untrained_model_dir, copy)
    manifest = json.loads((copy / "manifest.json").read_text())
    mutate(manifest)
    (copy / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ManifestError, match=message):
        load_manifest(copy)


def test_unreadable_manifest_is_refused(tmp_path):
    with pytest.raises(ManifestError, match="no manifest"):
        load_manifest(tmp_path)
    (tmp_path / "manifest.json").write_text("{truncated")
    with pytest.raises(ManifestError, match="unreadable"):
        load_manifest(tmp_path)
