"""Where `trajpred train` may write: never over an existing model, never dirty into the shipped store."""

from __future__ import annotations

import subprocess

import pytest

from app.cli import main
from training.model_dir import ModelDirError, Revision, choose_out_dir, code_revision, next_version

CLEAN = Revision("a" * 40, ())
DIRTY = Revision("a" * 40, ("training/train.py",))


def test_next_version_counts_up_from_the_largest_integer(tmp_path):
    assert next_version(tmp_path) == tmp_path / "dual_lstm" / "1"
    for name in ("1", "3", "notes", "10x"):
        (tmp_path / "dual_lstm" / name).mkdir(parents=True)
    assert next_version(tmp_path) == tmp_path / "dual_lstm" / "4"


def test_default_is_the_next_free_version(tmp_path):
    (tmp_path / "dual_lstm" / "3").mkdir(parents=True)
    out = choose_out_dir(None, False, False, CLEAN, default_store=tmp_path, shipped_store=tmp_path / "x")
    assert out == tmp_path / "dual_lstm" / "4"


def test_an_existing_directory_needs_force(tmp_path):
    existing = tmp_path / "dual_lstm" / "3"
    existing.mkdir(parents=True)
    with pytest.raises(ModelDirError, match="exists; pass --force"):
        choose_out_dir(str(existing), False, False, CLEAN, shipped_store=tmp_path / "x")
    assert choose_out_dir(str(existing), True, False, CLEAN, shipped_store=tmp_path / "x") == existing


@pytest.mark.parametrize(
    ("inside_store", "revision", "allow_dirty", "refused"),
    [
        (True, DIRTY, False, True),
        (True, DIRTY, True, False),
        (True, CLEAN, False, False),
        (False, DIRTY, False, False),  # a scratch model elsewhere may come from work in progress
    ],
)
def test_a_dirty_tree_is_refused_only_for_the_shipped_store(tmp_path, inside_store, revision, allow_dirty, refused):
    store = tmp_path / "model_store"
    out = str((store if inside_store else tmp_path / "scratch") / "dual_lstm" / "9")
    if refused:
        with pytest.raises(ModelDirError, match=r"uncommitted changes \(training/train.py\)"):
            choose_out_dir(out, False, allow_dirty, revision, shipped_store=store)
    else:
        assert str(choose_out_dir(out, False, allow_dirty, revision, shipped_store=store)) == out


def test_code_revision_lists_uncommitted_files(tmp_path):
    def git(*args):
        subprocess.run(["git", *args], cwd=tmp_path, check=True, capture_output=True)

    git("init", "-q")
    (tmp_path / "a.py").write_text("x = 1\n")
    git("add", "a.py")
    git("-c", "user.name=t", "-c", "user.email=t@t", "commit", "-q", "-m", "one")
    clean = code_revision(tmp_path)
    assert len(clean.commit) == 40 and clean.uncommitted == () and clean.label == clean.commit
    (tmp_path / "a.py").write_text("x = 2\n")
    dirty = code_revision(tmp_path)
    assert dirty.uncommitted == ("a.py",) and dirty.label == clean.commit + "+dirty"
    assert code_revision(tmp_path / "nowhere").commit == "unknown"


def test_train_refuses_to_overwrite_before_reading_any_data(tmp_path, capsys):
    existing = tmp_path / "dual_lstm" / "1"
    existing.mkdir(parents=True)
    (existing / "manifest.json").write_text("{}")
    code = main(["train", "--data", str(tmp_path / "absent.txt"), "--out", str(existing)])
    assert code != 0
    assert "exists; pass --force" in capsys.readouterr().err
    assert (existing / "manifest.json").read_text() == "{}"


def test_a_lone_share_outside_zero_to_one_is_refused_before_reading_any_data(tmp_path, capsys):
    out = tmp_path / "m" / "1"
    code = main(["train", "--data", str(tmp_path / "absent.txt"), "--out", str(out), "--lone-share", "2"])
    assert code != 0 and "--lone-share must lie in [0, 1], got 2.0" in capsys.readouterr().err
    assert not out.exists()
