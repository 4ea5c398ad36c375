"""The SUMO twin: a short `trajpred synth` run, read back with the NGSIM reader.

Three runs of a few simulated minutes each (about 30-45 s together on 2 cores): two with the
same seed, to compare bytes, and one with position noise, to compare against the noise-free run.
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from app.cli import main
from app.core.contract import DT_S
from training.data.ngsim import read_ngsim
from training.data.roads import I80, LANE_WIDTH_M
from training.synth.cli import MANIFEST_NAME, file_name
from training.synth.simulate import lane_changes

SEED = "7"
SHORT = ["--minutes-transitional", "2", "--minutes-congested", "2", "--warmup-s", "120", "--seed", SEED]
NOISE_M = 0.25
CENTRE_BAND_M = 0.3  # a vehicle within this of a lane centre is "in" that lane, not changing


@pytest.mark.parametrize(
    ("lane_id", "expected"),
    [
        ([3] * 30, (0, 0)),  # keeps its lane
        ([3] * 15 + [2] * 15, (1, 0)),  # one change left (towards Lane_ID 1)
        ([3] * 15 + [4] * 15, (0, 1)),  # one change right
        ([3] * 15 + [2] * 3 + [3] * 15, (0, 0)),  # a 0.3 s flicker over the line is no change
        ([3] * 15 + [2] * 5 + [1] * 15, (2, 0)),  # through lane 2 in 0.5 s: two changes
        ([2] * 15 + [3] * 15 + [2] * 15, (1, 1)),  # there and back, each lane held for 1.5 s
        ([4] * 5 + [3] * 20, (0, 0)),  # a short run at the track's start is not a held lane
        ([], (0, 0)),
    ],
)
def test_lane_change_count_debounced(lane_id, expected):
    assert lane_changes(np.asarray(lane_id, dtype=np.int64), debounce_steps=10) == expected


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Output directories of the runs 'a' and 'b' (same seed) and 'noisy' (transitional only)."""
    pytest.importorskip("libsumo")
    out = {}
    for name, extra in (
        ("a", []),
        ("b", []),
        # Transitional only: it keeps its seeds without the other regime, so the same vehicles.
        ("noisy", ["--noise-m", str(NOISE_M), "--minutes-congested", "0"]),
    ):
        directory = tmp_path_factory.mktemp(f"synth_{name}")
        assert main(["synth", "--out-dir", str(directory), *SHORT, *extra]) == 0
        out[name] = directory
    return out


@pytest.fixture(scope="module")
def recordings(runs):
    return {regime: read_ngsim(runs["a"] / file_name(regime, "native")) for regime in ("transitional", "congested")}


def _transit_durations_s(track, markings: np.ndarray) -> list[float]:
    """Per one-lane change of a track: seconds from leaving the old lane's centre band to
    reaching the new one's (3.06 m of lateral travel). Changes not seen from end to end are skipped."""
    centres = 0.5 * (markings[:-1] + markings[1:])
    lid = track.lane_id
    starts = np.flatnonzero(np.r_[True, lid[1:] != lid[:-1]])
    lengths = np.diff(np.r_[starts, lid.size])
    held = [(s, n, int(lid[s])) for s, n in zip(starts, lengths, strict=True) if n >= 10]
    durations = []
    for (s0, n0, l0), (s1, _, l1) in zip(held, held[1:], strict=False):
        if abs(l1 - l0) != 1:
            continue
        near_old = np.flatnonzero(np.abs(track.x[: s0 + n0] - centres[l0 - 1]) <= CENTRE_BAND_M)
        near_new = np.flatnonzero(np.abs(track.x[s1:] - centres[l1 - 1]) <= CENTRE_BAND_M)
        if near_old.size and near_new.size:
            durations.append((s1 + near_new[0] - near_old[-1]) * DT_S)
    return durations


@pytest.mark.slow
def test_manifest_describes_the_files(runs, recordings):
    manifest = json.loads((runs["a"] / MANIFEST_NAME).read_text())
    assert manifest["seed"] == int(SEED)
    assert manifest["sumo_version"].startswith("SUMO ")
    by_file = {f["file"]: f for f in manifest["files"]}
    for regime, recording in recordings.items():
        entry = by_file[file_name(regime, "native")]
        assert entry["vehicles"] == len({t.vehicle_id for t in recording.tracks}) > 50, entry
        assert entry["lane_changes_left"] + entry["lane_changes_right"] > 0, entry
        assert entry["simulation_wall_s"] > 0
    assert manifest["wall_time_s"] > 0


@pytest.mark.slow
def test_vehicle_ids_are_unique_across_files(recordings):
    ids = [{t.vehicle_id for t in r.tracks} for r in recordings.values()]
    assert ids[0].isdisjoint(ids[1])


@pytest.mark.slow
def test_lane_changes_in_both_directions(recordings):
    left = right = 0
    for recording in recordings.values():
        for track in recording.tracks:
            n_left, n_right = lane_changes(track.lane_id)
            left, right = left + n_left, right + n_right
    assert left >= 10 and right >= 5, (left, right)


@pytest.mark.slow
def test_lateral_motion_is_smooth(recordings):
    markings = I80.markings_array()
    steps = np.concatenate([np.abs(np.diff(t.x)) for r in recordings.values() for t in r.tracks])
    # Never a lane in one step; SL2015 has rare snaps of about one sublane (0.9 m), nothing more.
    assert steps.max() < LANE_WIDTH_M / 3, steps.max()
    assert np.percentile(steps, 99.9) < 0.25
    durations = [d for r in recordings.values() for t in r.tracks for d in _transit_durations_s(t, markings)]
    assert len(durations) >= 10
    assert min(durations) > 1.5, sorted(durations)[:5]
    assert np.median(durations) > 2.5


@pytest.mark.slow
def test_same_seed_same_bytes(runs):
    for regime in ("transitional", "congested"):
        name = file_name(regime, "native")
        digest = [hashlib.sha256((runs[r] / name).read_bytes()).hexdigest() for r in ("a", "b")]
        assert digest[0] == digest[1], regime


@pytest.mark.slow
def test_noise_is_applied_when_asked(runs):
    name = file_name("transitional", "native")
    clean, noisy = read_ngsim(runs["a"] / name), read_ngsim(runs["noisy"] / name)
    assert [(t.vehicle_id, t.first_frame, len(t)) for t in clean.tracks] == [
        (t.vehicle_id, t.first_frame, len(t)) for t in noisy.tracks
    ]
    dx = np.concatenate([n.x - c.x for c, n in zip(clean.tracks, noisy.tracks, strict=True)])
    dy = np.concatenate([n.y - c.y for c, n in zip(clean.tracks, noisy.tracks, strict=True)])
    for d in (dx, dy):
        assert abs(d.mean()) < 0.02 and abs(d.std() - NOISE_M) < 0.02, (d.mean(), d.std())
    # Lane_ID is the lane of the true position: noise models the measurement, not the driver.
    assert all(np.array_equal(c.lane_id, n.lane_id) for c, n in zip(clean.tracks, noisy.tracks, strict=True))
