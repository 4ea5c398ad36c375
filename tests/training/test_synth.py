"""The SUMO twin: a short `trajpred synth` run, read back with the NGSIM reader.

Three runs of a few simulated minutes each (about 30-45 s together on 2 cores): two with the
same seed, to compare bytes, and one with position noise, to compare against the noise-free run.
Each holds 4 minutes of the highD-like motorway (about 6 s of simulation), whose lateral motion
is checked against what highD's drivers do (../shared/data/highd).
"""

from __future__ import annotations

import hashlib
import json

import numpy as np
import pytest

from app.cli import main
from app.core.contract import DT_S
from training.data.driving_stats import driving_stats
from training.data.labels import centred_moving_average
from training.data.ngsim import read_ngsim
from training.data.roads import I80, LANE_WIDTH_M, TWIN_MOTORWAY
from training.synth.cli import MANIFEST_NAME, file_name
from training.synth.simulate import lane_changes

SEED = "7"
SHORT = [
    *("--minutes-transitional", "2", "--minutes-congested", "2", "--minutes-motorway", "4"),
    *("--warmup-s", "120", "--seed", SEED),
]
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


@pytest.fixture(scope="module")
def motorway(runs):
    return read_ngsim(runs["a"] / file_name("free", "native", road="motorway"))


def _velocities(track, smooth_steps: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """(lateral, forward) speed (T,) m/s of a track: centred differences of its 0.5 s smoothed x, y."""
    xs, ys = (centred_moving_average(v, smooth_steps) for v in (track.x, track.y))
    return np.gradient(xs, DT_S), np.gradient(ys, DT_S)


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
def test_vehicle_ids_are_unique_across_files(recordings, motorway):
    ids = [{t.vehicle_id for t in r.tracks} for r in (*recordings.values(), motorway)]
    assert all(a.isdisjoint(b) for i, a in enumerate(ids) for b in ids[i + 1 :])


@pytest.mark.slow
def test_motorway_is_three_lanes_of_3_75_m(motorway):
    assert motorway.road is TWIN_MOTORWAY  # chosen by the reader from the file's name
    np.testing.assert_allclose(motorway.road.markings, (0.0, 3.75, 7.5, 11.25))
    x = np.concatenate([t.x for t in motorway.tracks])
    assert 0.0 < x.min() and x.max() < 11.25
    assert len(motorway.tracks) > 120  # a few minutes of traffic (268 in the default test run)


@pytest.mark.slow
def test_motorway_never_slides_sideways(motorway):
    # Real drivers above walking pace steer at a few degrees: in highD no step moves sideways
    # faster than 0.3 x its forward speed, and the heading while moving sideways (> 0.2 m/s)
    # stays below 6 deg at p99. The old twin (SUMO's default lateral speeds) had 20 % above 15 deg.
    vx, vy = (np.concatenate(v) for v in zip(*(_velocities(t) for t in motorway.tracks), strict=True))
    fast = vy > 5.0
    assert fast.mean() > 0.99
    assert not np.any(np.abs(vx[fast]) > 0.3 * vy[fast])
    moving = np.abs(vx) > 0.2
    assert moving.sum() > 1000
    heading = np.degrees(np.arctan2(np.abs(vx[moving]), vy[moving]))
    assert heading.max() < 15.0 and np.percentile(heading, 99) < 6.0, np.percentile(heading, [50, 99, 100])


@pytest.mark.slow
def test_motorway_trucks_keep_right_and_speeds_are_highd_like(motorway):
    lanes = {cls: np.concatenate([t.lane_id for t in motorway.tracks if t.v_class == cls]) for cls in (2, 3)}
    right = len(TWIN_MOTORWAY.markings) - 1  # Lane_ID of the rightmost lane
    # highD recording 36: trucks 80 % of the time in the right lane, cars 12 %.
    assert np.mean(lanes[3] == right) > 0.75
    assert np.mean(lanes[2] == right) < 0.3
    speed = {
        cls: [(t.y[-1] - t.y[0]) / ((len(t) - 1) * DT_S) for t in motorway.tracks if t.v_class == cls and len(t) > 50]
        for cls in (2, 3)
    }
    # highD at 120 km/h: cars 31.5 m/s, trucks 23.7 m/s (medians of each track's mean speed).
    assert 28.0 < np.median(speed[2]) < 35.0
    assert 22.0 < np.median(speed[3]) < 25.5


@pytest.mark.slow
def test_motorway_lane_changes_and_lane_keeping_are_highd_like(motorway):
    summary = driving_stats([motorway]).summary
    motion, offset = summary["lane_change_motion"], summary["keep_offset"]
    assert motion["measured"] >= 15, motion
    # highD (trajpred compare): the lateral motion of a change lasts 5.1 / 6.8 / 9.2 s (p10 / p50
    # / p90); the old twin's 2.3 / 3.8 / 5.2 s. A lane keeper is 0.24 / 0.61 m (p50 / p90) from
    # its lane's centre; the old twin's 0.00 / 0.97 m.
    assert 5.0 < motion["duration"]["p50_s"] < 8.5, motion
    assert 0.15 < offset["p50_m"] < 0.35 and 0.4 < offset["p90_m"] < 0.8, offset


@pytest.mark.slow
def test_motorway_drivers_hold_their_accelerations(motorway):
    # highD's a_y keeps a correlation of 0.69 with itself 1 s later (trajpred compare); Krauss's
    # dawdling drivers of the old motorway twin 0.28, which taught the model to ignore it.
    accel = driving_stats([motorway]).summary["longitudinal_accel"]
    assert accel["persistence_1s"] > 0.5, accel


@pytest.mark.slow
def test_i80_lateral_motion_is_steered_not_slid(recordings):
    # The I-80 merge cannot look like highD (its ramp vehicles stopped at the end of the auxiliary
    # lane slide sideways, a SUMO rule), but the lateral-speed bound tied to forward speed keeps most
    # lateral motion steered: the old twin had 22 % of it above 15 deg and 0.6 % crab steps.
    summary = driving_stats(list(recordings.values())).summary
    heading = summary["heading_moving_laterally"]
    assert heading["share_above_15deg"] < 0.12, heading
    assert summary["crab"]["share"] < 0.004, summary["crab"]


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
