"""Settings from the environment, the model store lookup, and `trajpred serve` options mirroring both."""

from __future__ import annotations

import argparse

import pytest
from pydantic import ValidationError

from app import cli_serve
from app.settings import REPO_MODEL_STORE, ModelStoreError, Settings


def test_settings_come_from_trajpred_environment_variables(monkeypatch):
    monkeypatch.setenv("TRAJPRED_WORKERS", "3")
    monkeypatch.setenv("TRAJPRED_MAX_WAIT_MS", "2.5")
    monkeypatch.setenv("TRAJPRED_MODEL_DIR", "/models/x/1")
    s = Settings()
    assert (s.workers, s.max_wait_ms, str(s.model_dir)) == (3, 2.5, "/models/x/1")
    assert Settings(workers=1).workers == 1  # explicit values win over the environment


def test_defaults_suit_the_two_core_target():
    s = Settings()
    assert (s.workers, s.intra_op_threads, s.inter_op_threads) == (2, 1, 1)
    assert s.max_tracks_per_request == 1024
    assert s.model_store == REPO_MODEL_STORE and s.model_store.name == "model_store"


@pytest.mark.parametrize(
    "bad",
    [
        {"workers": 0},
        {"processes": 0},
        {"max_wait_ms": -1},
        {"port": 70000},
        {"queue_limit_tracks": 10},
        {"log_level": "loud"},
        {"x": 1},
    ],
)
def test_bad_settings_are_refused(bad):
    with pytest.raises(ValidationError):
        Settings(**bad)


def make_store(root, layout: dict[str, list[str]], hidden: tuple[str, ...] = ()):
    for name, versions in layout.items():
        for version in versions:
            (root / name / version).mkdir(parents=True)
            (root / name / version / "manifest.json").write_text("{}")
    for path in hidden:
        (root / path).mkdir(parents=True)
        (root / path / "manifest.json").write_text("{}")
    return root


@pytest.mark.parametrize(
    ("layout", "hidden", "options", "expected"),
    [
        ({"dual": ["1", "2", "10"]}, (), {}, "dual/10"),
        ({"dual": ["2024-05-09", "2024-05-10"]}, (), {}, "dual/2024-05-10"),
        ({"dual": ["1"]}, ("dual/.2.tmp123",), {}, "dual/1"),  # half-written export staging
        ({"dual": ["1", "2"]}, (), {"model_version": "1"}, "dual/1"),
        ({"a": ["1"], "b": ["7"]}, (), {"model_name": "b"}, "b/7"),
    ],
)
def test_the_newest_version_in_the_store_is_served(tmp_path, layout, hidden, options, expected):
    store = make_store(tmp_path, layout, hidden)
    assert Settings(model_store=store, **options).resolve_model_dir() == store / expected


@pytest.mark.parametrize(
    ("layout", "message"),
    [({}, "holds no model"), ({"a": ["1"], "b": ["1"]}, "TRAJPRED_MODEL_NAME"), ({"a": []}, "no model version")],
)
def test_an_ambiguous_or_empty_store_is_explained(tmp_path, layout, message):
    store = make_store(tmp_path, layout)
    for name in layout:
        (store / name).mkdir(exist_ok=True)
    with pytest.raises(ModelStoreError, match=message):
        Settings(model_store=store).resolve_model_dir()


def test_serve_options_mirror_the_settings():
    assert [name for name, _, _ in cli_serve.OPTIONS] == list(Settings.model_fields)
    parser = argparse.ArgumentParser()
    cli_serve.configure(parser)
    args = parser.parse_args(["--workers", "1", "--max-wait-ms", "0.5", "--model-dir", "/m", "--processes", "3"])
    given = {k: v for k, v in vars(args).items() if v is not None}
    assert given == {"workers": 1, "max_wait_ms": 0.5, "model_dir": "/m", "processes": 3}
    assert Settings(**given).workers == 1
