"""The intention yardstick (training/yardstick.py, scripts/intention_yardstick.py): summary steps,
causal derivatives, prior shifts and label leads by hand, and the script end to end on hand-made
recordings."""

from __future__ import annotations

import importlib.util
import json
import sys
import types
from pathlib import Path

import numpy as np
import pytest

from app.core.contract import DT_S, FEATURE_NAMES, KEEP, LEFT, N_FEATURES, RIGHT, SURROUNDING_FEATURES
from training import yardstick
from training.data.labels import find_all_lane_changes
from training.data.ngsim import write_ngsim
from training.data.roads import I80
from training.data.tracks import Recording, Track
from training.data.windows import WindowConfig, build_event_windows

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "intention_yardstick.py"
LANE_W = I80.markings[1] - I80.markings[0]  # m


def load_script():
    """scripts/intention_yardstick.py as a module (scripts/ is not a package)."""
    if "intention_yardstick" in sys.modules:
        return sys.modules["intention_yardstick"]
    spec = importlib.util.spec_from_file_location("intention_yardstick", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # before running it: its dataclasses look their module up
    spec.loader.exec_module(module)
    return module


# ----------------------------------------------------------------------------------------------
# Summary features


def test_summary_steps_are_now_and_0_4_1_and_2_s_before():
    assert yardstick.summary_steps(50).tolist() == [49, 45, 39, 29]
    with pytest.raises(ValueError):
        yardstick.summary_steps(15)


def test_summary_takes_every_feature_at_its_step_and_the_surroundings_at_the_last():
    n, t = 3, 50
    # value = 1000 * window + 10 * step + feature: every cell says where it came from
    own = (1000 * np.arange(n)[:, None, None] + 10 * np.arange(t)[None, :, None] + np.arange(N_FEATURES)).astype(
        np.float32
    )
    surroundings = -own[:, :, :1] - np.arange(len(SURROUNDING_FEATURES))  # (n, t, S)
    out = yardstick.summarise(own, surroundings)
    names = yardstick.summary_names(with_surroundings=True)
    assert out.shape == (n, len(names)) == (n, 4 * N_FEATURES + len(SURROUNDING_FEATURES))
    column = {name: i for i, name in enumerate(names)}
    for name, step, feature in [("x_rel@-0s", 49, 0), ("x_dev@-0.4s", 45, 3), ("v_y@-1s", 39, 6), ("a_y@-2s", 29, 7)]:
        assert FEATURE_NAMES[feature] == name.split("@")[0]
        np.testing.assert_array_equal(out[:, column[name]], 1000 * np.arange(n) + 10 * step + feature)
    np.testing.assert_array_equal(out[:, column[SURROUNDING_FEATURES[2]]], -(1000 * np.arange(n) + 490) - 2)
    assert yardstick.summarise(own).shape == (n, 4 * N_FEATURES)


# ----------------------------------------------------------------------------------------------
# Causal derivatives


def window_set(x_hist: np.ndarray, y_hist: np.ndarray):
    """The fields of a WindowSet causal_own_motion reads, on I-80."""
    n = x_hist.shape[0]
    return types.SimpleNamespace(
        x_hist=x_hist, y_hist=y_hist, roads=[np.asarray(I80.markings)], road_index=np.zeros(n, dtype=np.int64)
    )


def test_causal_own_motion_is_backward_differences_of_the_raw_positions():
    t = np.arange(50) * DT_S
    x0 = 2.5 * LANE_W + 1.0  # lane 2, 1 m right of its centre, moving right at 0.3 m/s
    x = (x0 + 0.3 * t)[None, :]
    y = (20.0 * t + 0.5 * 1.5 * t**2)[None, :]  # 20 m/s, accelerating at 1.5 m/s^2
    out = yardstick.causal_own_motion(window_set(x, y)).astype(np.float64)
    col = {name: out[0, :, i] for i, name in enumerate(FEATURE_NAMES)}
    k = yardstick.CAUSAL_SPAN_STEPS
    for name in ("x_dev_dot", "x_rel_dot"):
        assert np.isnan(col[name][:k]).all()
        np.testing.assert_allclose(col[name][k:], 0.3, atol=1e-4)
    np.testing.assert_allclose(col["x_dev_ddot"][2 * k :], 0.0, atol=1e-3)
    assert np.isnan(col["a_y"][: 2 * k]).all()
    np.testing.assert_allclose(col["a_y"][2 * k :], 1.5, atol=1e-3)
    # A backward difference over k steps is the speed half-way back: 0.2 s before the last step.
    np.testing.assert_allclose(col["v_y"][-1], 20.0 + 1.5 * (t[-1] - k * DT_S / 2), atol=1e-4)
    # Offsets of the raw position: x_dev from the centre of the lane the last position is in.
    lane = int(x[0, -1] // LANE_W)
    np.testing.assert_allclose(col["x_dev"], x[0] - (lane + 0.5) * LANE_W, atol=1e-5)
    nearest = np.asarray(I80.markings)[np.abs(x[0][:, None] - np.asarray(I80.markings)).argmin(axis=1)]
    np.testing.assert_allclose(col["x_rel"], x[0] - nearest, atol=1e-5)


def test_causal_summary_never_reads_an_undefined_step():
    x = np.full((2, 50), 2.5 * LANE_W)
    y = np.tile(np.arange(50) * 2.0, (2, 1))
    summary = yardstick.summarise(yardstick.causal_own_motion(window_set(x, y)))
    assert np.isfinite(summary).all()


# ----------------------------------------------------------------------------------------------
# Prior shifts


def test_shift_moves_probabilities_to_another_prior_and_zero_shift_keeps_them():
    p = np.array([[0.6, 0.3, 0.1], [0.2, 0.5, 0.3]])
    np.testing.assert_allclose(yardstick.shift_probabilities(p, np.zeros(3)), p)
    shifted = yardstick.shift_probabilities(p, np.log([1.0, 0.1, 0.1]))
    expected = p * [1.0, 0.1, 0.1] / (p * [1.0, 0.1, 0.1]).sum(axis=1, keepdims=True)  # Bayes by hand
    np.testing.assert_allclose(shifted, expected)


def test_choose_alpha_picks_the_shift_that_undoes_an_inflated_change_prior():
    # Changes look likely to a model trained on too many of them: p(change) 0.9 for true keeps,
    # 9 times p(keep); a shift of alpha * log(0.1) divides that by 10**alpha: below 1 at alpha 1.
    labels = np.array([KEEP] * 8 + [LEFT, RIGHT])
    p = np.tile([0.1, 0.9, 0.0], (10, 1))
    p[8], p[9] = [0.02, 0.98, 0.0], [0.02, 0.0, 0.98]
    log_ratio = np.log([1.0, 0.1, 0.1])
    chosen = yardstick.choose_alpha(p, log_ratio, labels)
    assert chosen["alpha"] == 1.0, chosen  # only the full shift turns the keeps back to keep
    assert chosen["val_macro_f1"]["1.0"] == pytest.approx(1.0)
    assert chosen["val_macro_f1"]["0.0"] < 0.5


def test_the_network_at_its_own_alpha_is_unchanged_and_at_zero_is_unshifted():
    script = load_script()
    logits = np.array([[2.0, 0.5, -1.0], [0.0, 1.0, 0.2]])
    r = np.array([0.3, -2.0, -2.5])
    softmax = lambda z: np.exp(z) / np.exp(z).sum(axis=1, keepdims=True)  # noqa: E731
    served = softmax(logits + 0.75 * r)  # the network with its shift in the output bias
    shipped = {"alpha": 0.75, "shift": (0.75 * r).tolist()}
    np.testing.assert_allclose(script.network_at_alpha(served, shipped, 0.75), served)
    np.testing.assert_allclose(script.network_at_alpha(served, shipped, 0.0), softmax(logits))
    np.testing.assert_allclose(script.network_at_alpha(served, shipped, 1.0), softmax(logits + r))


def test_bootstrap_keeps_paired_samples_paired():
    rng = np.random.default_rng(0)
    a = rng.uniform(0, 3, 200)
    assert yardstick.bootstrap_interval(np.median, np.full(50, 1.5)) == (1.5, 1.5)
    # a sample minus itself shifted by 0.5 s is exactly 0.5 s in every resample, when paired
    assert yardstick.bootstrap_interval(lambda x, y: np.median(x) - np.median(y), a + 0.5, a) == pytest.approx(
        (0.5, 0.5)
    )
    lo, hi = yardstick.bootstrap_interval(np.median, a)
    assert lo < np.median(a) < hi


# ----------------------------------------------------------------------------------------------
# Label lead, and the script on hand-made recordings

SPEED = 25.0  # m/s
RAMP_S = 4.0  # s, duration of a lane change's lateral move


def lane_change_x(direction: int, start_s: float, steps: int = 300, lane: int = 2) -> np.ndarray:
    """One lane width over RAMP_S as a cosine ramp from start_s, towards smaller x for LEFT."""
    t = np.arange(steps) * DT_S
    s = np.clip((t - start_s) / RAMP_S, 0.0, 1.0)
    sign = -1.0 if direction == LEFT else 1.0
    return (lane + 0.5) * LANE_W + sign * LANE_W * 0.5 * (1.0 - np.cos(np.pi * s))


def track(x: np.ndarray, vehicle_id: int, first_frame: int = 1000, lane_offset_m: float = 0.0) -> Track:
    t = np.arange(x.size) * DT_S
    return Track(
        vehicle_id=vehicle_id,
        first_frame=first_frame,
        x=x + lane_offset_m,
        y=SPEED * t + 30.0 * (vehicle_id % 5),
        lane_id=np.zeros(x.size, dtype=np.int64),
    )


def vehicles(n: int, seed: int) -> list[Track]:
    """n vehicles on I-80 side by side in time; every third changes left, every third right, at
    a start time and lane of its own; small noise so that the keeps are not all alike."""
    rng = np.random.default_rng(seed)
    tracks = []
    for v in range(n):
        lane = 1 + v % 4
        kind = v % 3
        if kind == 0:
            x = np.full(300, (lane + 0.5) * LANE_W)
        else:
            x = lane_change_x(LEFT if kind == 1 else RIGHT, start_s=9.0 + rng.uniform(0, 6), lane=lane)
        tracks.append(track(x + rng.normal(0, 0.03, x.size), vehicle_id=v + 1, first_frame=1000 + 7 * v))
    return tracks


def test_label_lead_is_3_s_for_the_fixed_rule_and_the_manoeuvre_s_own_for_the_shipped_one():
    recording = Recording("hand-made", I80, [track(lane_change_x(LEFT, start_s=12.0), vehicle_id=1)])
    events = find_all_lane_changes([recording], WindowConfig().labels)
    assert len(events) == 1
    leads = {}
    for rule, from_start in (("fixed", False), ("shipped", True)):
        event_windows = build_event_windows([recording], events, WindowConfig(label_from_manoeuvre_start=from_start))
        leads[rule] = yardstick.label_lead(event_windows, events, observed_from_s=3.1)
    assert leads["fixed"].shape == (1,) and 2.9 < leads["fixed"][0] <= 3.0 + 1e-9
    # The cosine ramp's lateral speed reaches 0.2 m/s 0.2 s into its 4 s: the change starts some
    # 1.8 s before the crossing at its middle.
    assert abs(leads["shipped"][0] - min(3.0, events[0].lead_s)) <= DT_S + 1e-9
    assert 1.5 < leads["shipped"][0] < 2.1
    # An event seen from less than observed_from_s before its crossing does not count.
    assert yardstick.label_lead(event_windows, events, observed_from_s=6.0).size == 0


@pytest.mark.parametrize("direction, sign", [(LEFT, -1.0), (RIGHT, 1.0)])
def test_onset_lead_is_when_the_speed_towards_the_new_lane_last_reached_the_threshold(direction, sign):
    before = np.round(np.arange(5.0, 0.0, -DT_S), 1)  # (50,) s, 5.0 ... 0.1 before the crossing
    speed = np.where(before <= 2.0, 0.5, 0.0)  # towards the new lane from 2 s before the crossing
    speed[before == 3.5] = 0.3  # an early wobble that falls back: not the onset
    event_windows = types.SimpleNamespace(event_id=np.zeros(before.size, dtype=np.int64), time_to_crossing_s=before)
    event = types.SimpleNamespace(direction=direction)
    np.testing.assert_allclose(yardstick.onset_lead(event_windows, [event], sign * speed, 0.2, 3.1), [2.0])
    # moving away from the new lane is never an onset; an event seen from 1 s only does not count
    assert yardstick.onset_lead(event_windows, [event], -sign * speed, 0.2, 3.1).tolist() == [0.0]
    assert yardstick.onset_lead(event_windows, [event], sign * speed, 0.2, 6.0).size == 0


def test_the_script_refuses_the_highd_test_recordings():
    script = load_script()
    for path in ("../shared/data/highd/01", "x/36_tracks.csv.gz", "43"):
        with pytest.raises(SystemExit, match="test recording"):
            script.refuse_test_recordings([path])
    script.refuse_test_recordings(["../shared/data/highd/26", "data/twin/sumo-i80-congested.txt"])


@pytest.mark.slow
def test_the_script_runs_every_row_on_hand_made_recordings(tmp_path, untrained_model_dir):
    files = {}
    for name, seed in (("twin-i80.txt", 1), ("real-a-i80.txt", 2), ("real-b-i80.txt", 3)):
        files[name] = tmp_path / name
        write_ngsim(Recording(name, I80, vehicles(60, seed)), files[name])
    script = load_script()
    out, numbers = tmp_path / "table.md", tmp_path / "results.json"
    argv = ["--twin", str(files["twin-i80.txt"]), "--validation", str(files["real-a-i80.txt"])]
    argv += [str(files["real-b-i80.txt"]), "--model", str(untrained_model_dir), "--max-iter", "20"]
    argv += ["--ceiling-train", "real-a-i80.txt", "--ceiling-eval", "real-b-i80.txt"]
    cache = tmp_path / "cache"
    assert script.main(argv + ["--out", str(out), "--json", str(numbers), "--cache", str(cache)]) == 0
    assert len(list(cache.glob("twin-*.pkl"))) == 2  # one per label rule
    text = out.read_text()
    for row, what in script.DESCRIPTIONS.items():
        assert f"| {row} | {what} |" in text, row
    results = json.loads(numbers.read_text())
    assert sorted(results["rows"]) == ["a", "b", "c", "d", "e", "f", "g"]
    assert sorted(results["ceiling"]) == ["b", "c", "e", "f", "g"]
    assert sorted(results["ceiling_calibration"]) == ["f", "g"]  # and e, for a model with a prior shift
    # The untrained model has no prior shift of its own to vary: only the yardsticks'.
    assert sorted(results["calibration"]) == ["a", "b", "c", "d"]
    for name, row in results["rows"].items():
        assert row["events"] == (40 if name in "fg" else 80), name  # 40 changes per recording
        assert 0 < row["events_observed"] <= row["events"]
        for key in ("macro_f1_shipped", "macro_f1_fixed", "change_f1", "recognised", "false_alarm_rate"):
            assert 0.0 <= row[key] <= 1.0, (name, key, row)
    # Clean, hand-made changes: the yardstick sees them coming on recordings it never saw.
    assert results["rows"]["b"]["recognised"] > 0.8 and results["rows"]["b"]["median_s"] > 1.0
    labels = results["labels"]
    assert labels["validation/fixed"]["p50"] == pytest.approx(3.0, abs=0.1)
    assert labels["validation/shipped"]["p50"] < labels["validation/fixed"]["p50"]
    # A second run reads the twin from the cache and gives the same numbers.
    again = tmp_path / "again.json"
    argv = [a if a != str(untrained_model_dir) else "" for a in argv]
    assert script.main(argv + ["--json", str(again), "--cache", str(cache)]) == 0
    repeated = json.loads(again.read_text())
    assert repeated["labels"] == results["labels"]
    for row in "abcd":
        assert repeated["rows"][row] == results["rows"][row], row
