"""What `--data` names, by the registry of readers: dispatch, directories, the manifest's description
of the data, and a new format added as one more entry."""

from __future__ import annotations

import json
import subprocess
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from training.data import readers, sources
from training.data.readers import HIGHD, NGSIM, READERS, REFERENCES, Lazy, Reader, reader_for
from training.data.roads import I80, TWIN_MOTORWAY
from training.data.tracks import Recording, Track
from training.datasets import describe_data

SIMULATED = (
    "simulated data: the SUMO twin of I-80 made by `trajpred synth` (a SUMO simulation written "
    "in the NGSIM format), not real NGSIM recordings"
)
USER = "user-supplied NGSIM-format files (origin not verified by trajpred)"
HIGHD_TEXT = (
    "real highD recordings (German motorways filmed from a drone; ika, RWTH Aachen University; "
    "licensed for non-commercial research only)"
)


@pytest.fixture
def tree(tmp_path) -> Path:
    """sim/ with a synth_manifest listing a.txt (not b.txt), bad/ with a broken one, hd/ with two
    highD recordings (names only: recognising them opens nothing)."""
    (tmp_path / "sim").mkdir()
    for name in ("a.txt", "b.txt"):
        (tmp_path / "sim" / name).write_text("x")
    (tmp_path / "sim" / "synth_manifest.json").write_text(json.dumps({"files": [{"file": "a.txt"}, "c.txt"]}))
    (tmp_path / "bad").mkdir()
    (tmp_path / "bad" / "a.txt").write_text("x")
    (tmp_path / "bad" / "synth_manifest.json").write_text("{not json")
    (tmp_path / "hd").mkdir()
    for nn in ("10", "02"):
        for kind in ("tracks", "tracksMeta", "recordingMeta"):
            (tmp_path / "hd" / f"{nn}_{kind}.csv").write_text("x")
    return tmp_path


# What describe_data wrote into manifests before the readers became a registry, for the same inputs.
@pytest.mark.parametrize(
    ("paths", "kind", "description", "files"),
    [
        (["sim/a.txt"], "simulated", SIMULATED, [("a.txt", "simulated")]),
        (["sim/b.txt"], "user_supplied", USER, [("b.txt", "user_supplied")]),
        (["bad/a.txt"], "user_supplied", USER, [("a.txt", "user_supplied")]),
        (["hd"], "highd", HIGHD_TEXT, [("02", "highd"), ("10", "highd")]),
        (["hd/02"], "highd", HIGHD_TEXT, [("02", "highd")]),
        (["hd/10_tracksMeta.csv"], "highd", HIGHD_TEXT, [("10_tracksMeta.csv", "highd")]),
        (
            ["sim/a.txt", "sim/b.txt", "hd"],
            "mixed",
            f"a mix of {HIGHD_TEXT}; {SIMULATED}; {USER}",
            [("a.txt", "simulated"), ("b.txt", "user_supplied"), ("02", "highd"), ("10", "highd")],
        ),
        (
            ["hd/02", "sim/a.txt"],
            "mixed",
            f"a mix of {HIGHD_TEXT}; {SIMULATED}",
            [("02", "highd"), ("a.txt", "simulated")],
        ),
    ],
    ids=["simulated", "user", "broken-synth-manifest", "highd-dir", "highd-prefix", "highd-file", "mix-3", "mix-2"],
)
def test_the_data_is_described_as_before(tree, paths, kind, description, files):
    described = describe_data([str(tree / p) for p in paths])
    assert described == {
        "kind": kind,
        "description": description,
        "files": [{"file": name, "kind": k} for name, k in files],
    }


@pytest.mark.parametrize(
    ("path", "reader"),
    [
        ("hd/02", HIGHD),
        ("hd/02_tracks.csv", HIGHD),
        ("hd/99_tracks.csv.gz", HIGHD),  # a file's name is enough, as the highD reader decides
        ("hd/99", NGSIM),  # a prefix whose files do not exist is no recording
        ("sim/a.txt", NGSIM),
        ("nowhere/trajectories-0400-0415.csv", NGSIM),
    ],
)
def test_each_path_goes_to_the_reader_that_claims_it_else_to_ngsim(tree, path, reader):
    assert reader_for(str(tree / path)) is reader


def test_a_directory_is_its_recordings_in_order_and_one_without_any_is_an_error(tree):
    assert sources.expand([str(tree / "sim" / "a.txt"), str(tree / "hd")]) == [
        str(tree / "sim" / "a.txt"),
        str(tree / "hd" / "02"),
        str(tree / "hd" / "10"),
    ]
    message = r"sim: a directory, but it holds no highD recording \(NN_tracks\.csv\[\.gz\]\)"
    with pytest.raises(ValueError, match=message):
        sources.expand([str(tree / "sim")])


def test_the_help_names_every_format():
    assert sources.DATA_HELP == (
        "NGSIM trajectory files, highD recordings (DIR/NN or one of its files) or directories of them"
    )


def test_a_forced_road_is_refused_for_a_format_with_its_own_markings(tree):
    with pytest.raises(ValueError, match="a highD recording carries its own lane markings; drop --road"):
        sources.read_recordings([str(tree / "hd" / "02")], road=I80)


def test_the_registry_is_whole():
    assert [r.claims for r in READERS].count(None) == 1  # one fallback
    kinds = [kind for r in READERS for kind in r.kinds]
    assert len(kinds) == len(set(kinds))
    assert all(r.reference in REFERENCES for r in READERS)
    for reader in READERS:
        for part in (reader.read, reader.claims, reader.kind_of, reader.lists):
            if isinstance(part, Lazy):
                assert callable(part.resolve()), part.target
    assert (NGSIM.reference, HIGHD.reference) == ("front", "centre")


def test_the_registry_imports_no_reader():
    # Every `trajpred` start imports the registry; the readers (and numpy's parsers) only when used.
    code = "import json, sys, training.data.sources; print(json.dumps(sorted(sys.modules)))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(json.loads(done.stdout))
    assert not loaded & {"training.data.ngsim", "training.data.highd"}, loaded


def _track(vid: int) -> Track:
    k = np.arange(60)
    return Track(vid, 0, np.full(60, 1.875), 20.0 * 0.1 * k, np.ones(60, dtype=np.int64))


def test_a_new_format_is_one_module_and_one_entry(tree, monkeypatch):
    # The module: a reader of .foo files, on a road of its own.
    module = types.ModuleType("tests_foo_reader")
    module.read_foo = lambda path: [Recording(path, TWIN_MOTORWAY, [_track(1)])]
    module.is_foo = lambda path: path.endswith(".foo")
    module.foo_files = lambda directory: sorted(str(p) for p in Path(directory).glob("*.foo"))
    monkeypatch.setitem(sys.modules, "tests_foo_reader", module)
    (tree / "foo").mkdir()
    (tree / "foo" / "r1.foo").write_text("x")
    # The entry.
    foo = Reader(
        name="Foo",
        help="Foo files",
        read=Lazy("tests_foo_reader:read_foo"),
        claims=Lazy("tests_foo_reader:is_foo"),
        kinds={"foo": "foo recordings"},
        reference="centre",
        lists=Lazy("tests_foo_reader:foo_files"),
        listed="Foo file (*.foo)",
        own_road=True,
    )
    monkeypatch.setattr(readers, "READERS", (*READERS, foo))

    (recording, reader), *rest = sources.read_with_readers([str(tree / "foo")])
    assert not rest and reader is foo and recording.source.endswith("r1.foo")
    assert describe_data([str(tree / "foo" / "r1.foo")])["kind"] == "foo"
    assert describe_data([str(tree / "foo"), str(tree / "sim" / "a.txt")])["description"] == (
        f"a mix of foo recordings; {SIMULATED}"
    )
    with pytest.raises(ValueError, match="holds no highD recording .* or Foo file"):
        sources.expand([str(tree / "sim")])


def test_a_lazy_function_is_looked_up_when_called(monkeypatch):
    # So a test that stands a reader module in (tests/training/test_labels_windows.py) is heard.
    lazy = Lazy("training.data.ngsim:read_ngsim")
    monkeypatch.setitem(sys.modules, "training.data.ngsim", types.SimpleNamespace(read_ngsim=lambda p, r: p))
    assert lazy("a.txt", None) == "a.txt"
    with pytest.raises(ValueError, match="module:function"):
        Lazy("no_colon")
