"""Driving statistics (training/data/driving_stats.py) on hand-made tracks with known answers,
and the `trajpred compare` subcommand on NGSIM files written from them."""

from __future__ import annotations

import json
import math
import re

import numpy as np
import pytest

from app.cli import main
from app.core.contract import DT_S
from training.data.driving_stats import (
    StatsConfig,
    centred_difference,
    driving_stats,
    format_comparison,
    moving_average,
)
from training.data.labels import centred_moving_average
from training.data.ngsim import write_ngsim
from training.data.roads import I80
from training.data.tracks import Recording, Road, Track

LANE_W = 3.5  # m
ROAD = Road("test-4-lanes", tuple(k * LANE_W for k in range(5)))  # lanes 0..3, 0 leftmost
WIDE = Road("test-one-wide-lane", (0.0, 40.0))  # no line to cross: lateral motion without changes


def centre(lane: int, width: float = LANE_W) -> float:
    return (lane + 0.5) * width


def track(x, speed: float = 25.0, vehicle_id: int = 1, first_frame: int = 100) -> Track:
    x = np.asarray(x, dtype=np.float64)
    t = np.arange(x.shape[0]) * DT_S
    return Track(vehicle_id, first_frame, x, speed * t, np.zeros(x.shape[0], dtype=np.int64))


def min_jerk(t: np.ndarray, start_s: float, duration_s: float, amplitude_m: float) -> np.ndarray:
    """Minimum-jerk lateral move by amplitude_m from start_s over duration_s (0 before, A after).

    v(s) = A / D * 30 s^2 (1 - s)^2 (peak 1.875 A / D at s = 1/2); |a| peaks at
    s = (3 - sqrt 3) / 6 with 10 / sqrt(3) * A / D^2 = 5.7735 A / D^2.
    """
    s = np.clip((t - start_s) / duration_s, 0.0, 1.0)
    return amplitude_m * (10 * s**3 - 15 * s**4 + 6 * s**5)


def min_jerk_time_above(speed_mps: float, duration_s: float, amplitude_m: float) -> float:
    """Time (s) the min-jerk move's lateral speed exceeds speed_mps: solve 30 s^2 (1-s)^2 A/D = v."""
    q = math.sqrt(speed_mps * duration_s / (30 * abs(amplitude_m)))  # s (1 - s)
    s1 = (1 - math.sqrt(1 - 4 * q)) / 2
    return duration_s * (1 - 2 * s1)


def stats(tracks: list[Track], road: Road = ROAD) -> dict:
    return driving_stats([Recording("hand-made", road, tracks)]).summary


# ----------------------------------------------------------------------------------------------
# Kinematics


def test_flat_moving_average_and_difference_match_the_per_track_versions():
    rng = np.random.default_rng(0)
    parts = [500 + 10 * rng.standard_normal(n) for n in (1, 2, 3, 4, 5, 7, 12, 30, 101)]
    offsets = np.concatenate(([0], np.cumsum([p.size for p in parts])))
    flat = np.concatenate(parts)
    for steps in (1, 3, 5, 11, 25):
        expected = np.concatenate([centred_moving_average(p, steps) for p in parts])
        np.testing.assert_allclose(moving_average(flat, offsets, steps), expected, rtol=0, atol=1e-9)
    expected = np.concatenate([np.gradient(p, DT_S) if p.size > 1 else [0.0] for p in parts])
    np.testing.assert_allclose(centred_difference(flat, offsets), expected, rtol=0, atol=1e-9)


# ----------------------------------------------------------------------------------------------
# Counts, speed, offset from the lane centre


def test_lane_keepers_counts_speed_and_offset_from_centre():
    n = 300  # 29.9 s each
    s = stats(
        [
            track(np.full(n, centre(1) + 0.3), speed=20.0, vehicle_id=1),
            track(np.full(n, centre(2) - 0.6), speed=30.0, vehicle_id=2),
        ]
    )
    c = s["counts"]
    assert (c["vehicles"], c["tracks"], c["steps"]) == (2, 2, 2 * n)
    assert c["vehicle_hours"] == pytest.approx(2 * 29.9 / 3600)
    assert c["vehicle_km"] == pytest.approx((20 + 30) * 29.9 / 1000)
    assert s["lane_changes"]["total"] == 0 and s["lane_changes"]["per_vehicle_km"] == 0.0
    # Speed: half the steps at 20 m/s, half at 30; the median interpolates between them.
    assert s["speed"] == pytest.approx({"p10_mps": 20.0, "p50_mps": 25.0, "p90_mps": 30.0, "mean_mps": 25.0})
    # Every step keeps its lane: half at 0.3 m from the centre, half at 0.6 m.
    assert s["keep_offset"]["steps"] == 2 * n
    assert s["keep_offset"]["p50_m"] == pytest.approx(0.45)
    assert s["keep_offset"]["p90_m"] == pytest.approx(0.6)
    assert s["jitter"]["tracks"] == 2 and s["jitter"]["p90_m"] == pytest.approx(0.0, abs=1e-9)
    # Nothing moves sideways or stands.
    assert s["heading_moving_laterally"]["steps"] == 0 and s["heading_moving_laterally"]["p50_deg"] is None
    assert s["standing"]["steps"] == 0 and s["standing"]["mean_abs_vx_mps"] is None
    assert s["crab"]["share"] == 0.0
    assert s["abandoned"]["abandoned"] == 0 and s["abandoned"]["share"] is None


# ----------------------------------------------------------------------------------------------
# Lane changes: count, duration, peaks, heading, and that they are not "keeping"


@pytest.mark.parametrize(
    ("amplitude_m", "duration_s", "direction"),
    [(LANE_W, 8.0, "right"), (-LANE_W, 5.0, "left")],
)
def test_lane_change_duration_peaks_and_heading(amplitude_m, duration_s, direction):
    speed = 25.0
    t = np.arange(400) * DT_S  # 39.9 s
    start = 16.0
    x = centre(1) + min_jerk(t, start, duration_s, amplitude_m)
    result = driving_stats([Recording("hand-made", ROAD, [track(x, speed=speed)])])
    s = result.summary
    lc = s["lane_changes"]
    assert (lc["total"], lc[direction]) == (1, 1)
    assert lc["per_vehicle"] == 1.0
    assert lc["per_vehicle_km"] == pytest.approx(1 / (speed * 39.9 / 1000))

    motion = s["lane_change_motion"]
    assert (motion["measured"], motion["censored"], motion["no_motion"]) == (1, 0, 0)
    a = abs(amplitude_m)
    # Above 0.1 m/s for 6.45 s (D = 8) / 4.28 s (D = 5); a 0.2 m/s bound would give 0.3-0.5 s less.
    expected_duration = min_jerk_time_above(0.1, duration_s, a)
    assert motion["duration"]["p50_s"] == pytest.approx(expected_duration, abs=0.1)
    # The peaks, less what the smoothing takes off them: a symmetric kernel of variance var
    # changes a smooth f by var / 2 * f''. The 5-sample average has variance 2 dt^2, a centred
    # difference averages the derivative over +-dt (variance dt^2 / 3): v = f' passes both once,
    # a_x twice. At the speed peak (s = 1/2) v'' = -30 A / D^3; at the acceleration peak
    # (s = (3 - sqrt 3) / 6) a'' = -120 sqrt(3) A / D^4.
    var_v = (2 + 1 / 3) * DT_S**2
    v_peak = 1.875 * a / duration_s - var_v / 2 * 30 * a / duration_s**3
    a_peak = 10 / math.sqrt(3) * a / duration_s**2 - var_v * 120 * math.sqrt(3) * a / duration_s**4
    assert motion["peak_lateral_speed"]["p50_mps"] == pytest.approx(v_peak, rel=0.003)
    assert motion["peak_lateral_accel"]["p50_mps2"] == pytest.approx(a_peak, rel=0.005)

    # Heading over the steps above 0.2 m/s: by symmetry their median speed is the move's speed
    # half-way (in s) between where it passes 0.2 m/s and its peak; the top 1 % is the peak.
    s1 = (1 - min_jerk_time_above(0.2, duration_s, a) / duration_s) / 2
    s_med = (s1 + 0.5) / 2
    v_med = 30 * a / duration_s * s_med**2 * (1 - s_med) ** 2
    heading = s["heading_moving_laterally"]
    assert heading["p50_deg"] == pytest.approx(math.degrees(math.atan(v_med / speed)), rel=0.03)
    assert heading["p99_deg"] == pytest.approx(math.degrees(math.atan(1.875 * a / duration_s / speed)), rel=0.01)
    assert heading["share_above_15deg"] == 0.0

    # The change's whole motion is outside "keeping" (with only +-3 s around the crossing, the
    # 8 s change would leave a second of its motion at each end inside): offsets stay 0.
    assert result.distributions["keep_offset_m"].size > 200
    assert result.distributions["keep_offset_m"].max() == pytest.approx(0.0, abs=1e-9)
    assert s["jitter"]["p90_m"] == pytest.approx(0.0, abs=1e-9)
    assert s["abandoned"]["abandoned"] == 0 and s["abandoned"]["completed"] == 1


def test_lane_change_running_off_the_track_is_censored():
    # The track ends at 18.2 s, 0.7 s before the move does but late enough for the detector to
    # see the new lane settled.
    t = np.arange(183) * DT_S
    x = centre(1) + min_jerk(t, 13.9, 5.0, LANE_W)
    s = stats([track(x)])
    assert s["lane_changes"]["total"] == 1
    assert (s["lane_change_motion"]["measured"], s["lane_change_motion"]["censored"]) == (0, 1)
    assert s["lane_change_motion"]["duration"]["p50_s"] is None


# ----------------------------------------------------------------------------------------------
# Heading, crab steps, standing: constant lateral speeds on a single wide lane (no changes)


def slide(vx_mps: float, n: int = 300, start_s: float = 5.0, stop_s: float = 25.0) -> np.ndarray:
    """x (n,) m: 8 m, then vx_mps from start_s to stop_s (20 s), then still."""
    t = np.arange(n) * DT_S
    return 8.0 + vx_mps * (np.clip(t, start_s, stop_s) - start_s)


def test_heading_crab_and_lateral_motion_while_standing():
    s = stats(
        [
            track(slide(0.3), speed=0.0, vehicle_id=1),  # standing, sliding sideways: 90 deg
            track(slide(0.5), speed=10.0, vehicle_id=2),  # atan(0.05) = 2.86 deg
            track(slide(0.0), speed=1.5, vehicle_id=3),  # creeping straight: standing, not sliding
            track(slide(1.2), speed=3.0, vehicle_id=4),  # atan(0.4) = 21.8 deg, a crab (1.2 > 0.3 * 3)
        ],
        road=WIDE,
    )
    assert s["lane_changes"]["total"] == 0
    # 20 s of lateral motion = 200 steps per sliding vehicle; the 0.5 s smoothing shaves about a
    # step off each end. 1 % of 600 steps is 6 steps.
    heading = s["heading_moving_laterally"]
    assert heading["steps"] == pytest.approx(600, abs=6)
    assert heading["p50_deg"] == pytest.approx(math.degrees(math.atan(0.4)), rel=0.01)
    assert heading["p90_deg"] == pytest.approx(90.0)
    assert heading["p99_deg"] == pytest.approx(90.0)
    assert heading["share_above_15deg"] == pytest.approx(2 / 3, abs=0.01)
    assert heading["share_above_30deg"] == pytest.approx(1 / 3, abs=0.01)
    # Crab: of the 900 steps with v_y > 1 m/s (vehicles 2-4), vehicle 4's 200 sliding ones.
    assert s["crab"]["steps_forward"] == 900
    assert s["crab"]["share"] == pytest.approx(200 / 900, abs=0.006)
    # Standing (v_y < 2 m/s): vehicles 1 and 3; sliding: vehicle 1's 200 steps.
    standing = s["standing"]
    assert standing["steps"] == 600 and standing["share_of_steps"] == pytest.approx(0.5)
    assert standing["share_sliding"] == pytest.approx(200 / 600, abs=0.006)
    # Mean |v_x| over all standing steps: 6 m of sliding over 600 steps of 0.1 s. Exact: the
    # centred differences of a monotonic x sum to its displacement over one step.
    assert standing["mean_abs_vx_mps"] == pytest.approx(6.0 / (600 * DT_S), rel=1e-6)
    # Towards the edge of the road is towards no lane: no manoeuvre.
    assert s["abandoned"]["episodes"] == 0


# ----------------------------------------------------------------------------------------------
# Manoeuvres started and abandoned


def there_and_back(lane: int, amplitude_m: float, duration_s: float, start_s: float = 10.0) -> np.ndarray:
    """x (400,) m: from the lane's centre, amplitude_m in duration_s, 2 s still, then back."""
    t = np.arange(400) * DT_S
    back = start_s + duration_s + 2.0
    return centre(lane) + min_jerk(t, start_s, duration_s, amplitude_m) - min_jerk(t, back, duration_s, amplitude_m)


def lane_change(lane: int, amplitude_m: float, duration_s: float = 6.0) -> np.ndarray:
    t = np.arange(400) * DT_S
    return centre(lane) + min_jerk(t, 15.0, duration_s, amplitude_m)


@pytest.mark.parametrize(
    ("x", "abandoned", "changes", "censored", "relaxed"),
    [
        # 1 m towards the right line in 3 s (above 0.2 m/s for 2 s, moving 0.92 m), then back.
        pytest.param(there_and_back(1, 1.0, 3.0), 1, 0, 0, None, id="drift-right-and-back"),
        pytest.param(there_and_back(2, -1.0, 3.0), 1, 0, 0, None, id="drift-left-and-back"),
        # Over the line by 0.45 m, never settled in the other lane: no change, one abandoned
        # manoeuvre (coming back to the home lane is not a second one).
        pytest.param(there_and_back(1, 2.2, 3.0), 1, 0, 0, None, id="touches-other-lane"),
        # Each of these fails one condition, and counts once that condition is relaxed.
        # 0.45 m in 2.5 s: above 0.2 m/s for 1.2 s but moving only 0.35 m meanwhile, ending
        # 0.4 m off the centre.
        pytest.param(
            there_and_back(1, 0.45, 2.5),
            0,
            0,
            0,
            {"abandon_min_move_m": 0.3, "abandon_min_offset_m": 0.3},
            id="too-small",
        ),
        # 1 m in 12 s: never faster than 0.16 m/s.
        pytest.param(there_and_back(1, 1.0, 12.0), 0, 0, 0, {"abandon_speed_mps": 0.1}, id="too-slow"),
        # 1 m in 0.6 s: above 0.2 m/s for 0.5 s (9 steps once smoothed over 0.5 s).
        pytest.param(there_and_back(1, 1.0, 0.6), 0, 0, 0, {"abandon_min_s": 0.5}, id="too-short"),
        # From 0.8 m left of the centre to it: re-centring, not heading for the line.
        pytest.param(
            centre(1) - 0.8 + min_jerk(np.arange(400) * DT_S, 10.0, 3.0, 0.8),
            0,
            0,
            0,
            {"abandon_min_offset_m": -1.0},
            id="re-centring",
        ),
        # Drifting out 2 s before the track ends: the outcome is not known.
        pytest.param(there_and_back(1, 1.0, 3.0, start_s=36.0), 0, 0, 1, {"abandon_follow_s": 1.0}, id="censored"),
        # The rightmost lane: its right side is the road's edge.
        pytest.param(there_and_back(3, 1.0, 3.0), 0, 0, 0, None, id="towards-road-edge"),
        pytest.param(lane_change(1, LANE_W), 0, 1, 0, None, id="completed-change"),
    ],
)
def test_abandoned_manoeuvres(x, abandoned, changes, censored, relaxed):
    s = stats([track(x)])
    assert s["lane_changes"]["total"] == changes
    assert s["abandoned"]["abandoned"] == abandoned
    assert s["abandoned"]["censored"] == censored
    km = 25.0 * (len(x) - 1) * DT_S / 1000
    if abandoned:
        assert s["abandoned"]["per_vehicle_km"] == pytest.approx(abandoned / km)
        assert s["abandoned"]["share"] == 1.0
    if relaxed:
        loose = driving_stats([Recording("hand-made", ROAD, [track(x)])], StatsConfig(**relaxed)).summary
        assert loose["abandoned"]["abandoned"] == 1


def test_abandoned_share_counts_completed_changes():
    s = stats([track(there_and_back(1, 1.0, 3.0), vehicle_id=1), track(lane_change(2, -LANE_W), vehicle_id=2)])
    assert s["lane_changes"]["total"] == 1 and s["abandoned"]["abandoned"] == 1
    assert s["abandoned"]["share"] == pytest.approx(0.5)
    assert s["abandoned"]["per_vehicle_km"] == pytest.approx(1 / (2 * 25.0 * 39.9 / 1000))


# ----------------------------------------------------------------------------------------------
# Lateral jitter


def test_lateral_jitter_is_the_rms_around_the_moving_average():
    # A 0.5 s (5-sample) sinusoid: the 2.5 s average (5 periods) is the lane centre exactly, and
    # the mean of sin^2 over 5 evenly spaced phases is 1/2, so each track's jitter is a / sqrt 2.
    t = np.arange(299) * DT_S  # 299 - 24 = 275 steps with a full 2.5 s window: 55 periods
    wiggle = np.sin(2 * np.pi * t / 0.5 + 0.3)
    amplitudes = (0.0, 0.1, 0.2)
    tracks = [track(centre(1) + a * wiggle, vehicle_id=k + 1) for k, a in enumerate(amplitudes)]
    tracks.append(track(centre(1) + 0.3 * wiggle[:40], vehicle_id=9))  # 4 s: too short to count
    s = stats(tracks)
    per_track = np.array(amplitudes) / math.sqrt(2)
    jitter = s["jitter"]
    assert jitter["tracks"] == 3
    assert jitter["p10_m"] == pytest.approx(np.percentile(per_track, 10), abs=1e-9)
    assert jitter["p50_m"] == pytest.approx(0.1 / math.sqrt(2), abs=1e-9)
    assert jitter["p90_m"] == pytest.approx(np.percentile(per_track, 90), abs=1e-9)
    assert jitter["rms_m"] == pytest.approx(math.sqrt(np.mean(per_track**2)), abs=1e-9)
    # The 0.5 s smoothing cancels the wiggle: the vehicles keep the centre and do not move sideways.
    assert s["keep_offset"]["p90_m"] == pytest.approx(0.0, abs=1e-9)


def test_longitudinal_acceleration_size_and_persistence():
    # Speed swinging as 25 + A sin(2 pi t / P): a_y = A w cos(w t), whose correlation with itself
    # L seconds later is cos(w L) (the smoothing filters both alike), and whose size |a_y| has the
    # median of |cos| over a uniform phase, cos(pi / 4), times A w.
    period_s, amplitude_mps = 12.0, 1.5
    w = 2 * np.pi / period_s
    t = np.arange(6000) * DT_S  # 50 periods: the ends barely weigh
    y = 25.0 * t - amplitude_mps / w * np.cos(w * t)
    tracks = [
        Track(k + 1, 100, np.full(t.shape, centre(1)), y + 100.0 * k, np.zeros(t.shape, dtype=np.int64))
        for k in range(2)
    ]
    accel = stats(tracks)["longitudinal_accel"]
    assert accel["persistence_1s"] == pytest.approx(math.cos(w * 1.0), abs=0.01)
    assert accel["persistence_3s"] == pytest.approx(math.cos(w * 3.0), abs=0.01)  # a quarter period: 0
    assert accel["p50_mps2"] == pytest.approx(amplitude_mps * w * math.cos(math.pi / 4), rel=0.02)


def test_acceleration_of_standing_vehicles_is_left_out():
    t = np.arange(300) * DT_S
    standing = Track(1, 100, np.full(t.shape, centre(1)), 0.5 * t, np.zeros(t.shape, dtype=np.int64))
    accel = stats([standing])["longitudinal_accel"]
    assert accel["steps"] == 0
    assert accel["p50_mps2"] is None and accel["persistence_1s"] is None


def test_config_rejects_even_windows():
    with pytest.raises(ValueError, match="smooth_steps"):
        StatsConfig(smooth_steps=4)


# ----------------------------------------------------------------------------------------------
# The table and the subcommand


def test_format_comparison_has_a_column_per_set_and_their_ratio():
    a = stats([track(np.full(100, centre(1)), speed=20.0)])
    b = stats([track(np.full(100, centre(1)), speed=25.0)])
    text = format_comparison({"sim": a, "real": b})
    header, *rows = text.splitlines()
    assert header.split() == ["sim", "real", "sim/real"]
    speed = next(r for r in rows if r.startswith("speed mean"))
    assert speed.split()[-3:] == ["20.00", "25.00", "0.80"]
    changes = next(r for r in rows if r.startswith("lane changes"))
    assert changes.split()[-1] == "-"  # 0 / 0


def test_table_labels_follow_the_config():
    config = StatsConfig(
        moving_speed_mps=0.3,
        heading_thresholds_deg=(10.0,),
        crab_ratio=0.25,
        crab_min_speed_mps=1.5,
        standing_speed_mps=3.0,
        standing_lateral_mps=0.15,
        accel_lags_s=(2.0,),
        interaction_range_m=80.0,
        follow_min_speed_mps=4.0,
        gap_sample_s=2.0,
    )
    t = np.arange(100) * DT_S
    moving = Track(1, 100, centre(1) + 0.5 * t, 2.0 * t, np.zeros(100, dtype=np.int64))  # heading 14 deg
    s = driving_stats([Recording("hand-made", WIDE, [moving])], config).summary
    rows = format_comparison({"a": s}, config).splitlines()[1:]
    labels = {re.split(r"\s{2,}", line.strip())[0]: line for line in rows}
    for label in (
        "steps |v_x| > 0.3 m/s (share)",
        "share > 10 deg",
        "crab |v_x| > 0.25 v_y (v_y > 1.5)",
        "standing v_y < 3 m/s (share)",
        "of them |v_x| > 0.15 m/s",
        "|a_y| p50 (m/s2), v_y >= 3 m/s",
        "a_y persistence, 2 s",
        "v_y > 4 m/s: leader <= 80 m (share)",
        "no lead <= 80 m (share)",
        "keepers, adjacent lanes every 2 s: lead in view",
    ):
        assert label in labels, label
    assert labels["share > 10 deg"].split()[-1] == "100.00%"  # the row reads the key the config made
    text = format_comparison({"a": s}, config)
    for stale in ("0.2 m/s", "15 deg", "30 deg", "0.3 v_y", "v_y < 2 m/s", "1 s", "100 m"):
        assert stale not in text, stale


def i80_recording(with_change: bool) -> Recording:
    t = np.arange(300) * DT_S
    markings = I80.markings_array()
    lane_1 = (markings[1] + markings[2]) / 2
    tracks = [track(np.full(300, lane_1 + 0.2), speed=15.0, vehicle_id=1, first_frame=1)]
    if with_change:
        x = lane_1 + min_jerk(t, 10.0, 5.0, markings[2] - markings[1])
        tracks.append(track(x, speed=20.0, vehicle_id=2, first_frame=1))
    return Recording("hand-made", I80, tracks)


def test_compare_cli_writes_json_and_plot(tmp_path, capsys):
    sim, real = tmp_path / "sim-i80.txt", tmp_path / "real-i80.txt"
    write_ngsim(i80_recording(with_change=True), sim)
    write_ngsim(i80_recording(with_change=False), real)
    out = tmp_path / "out"
    argv = ["compare", "--data", str(sim), "--against", str(real), "--names", "sim", "real", "--out", str(out)]
    assert main(argv) == 0
    printed = capsys.readouterr().out
    assert printed.splitlines()[0].split() == ["sim", "real", "sim/real"]
    document = json.loads((out / "driving_stats.json").read_text())
    assert list(document["sets"]) == ["sim", "real"]
    assert document["sets"]["sim"]["lane_changes"]["total"] == 1
    assert document["sets"]["real"]["lane_changes"]["total"] == 0
    assert document["sets"]["sim"]["counts"]["vehicles"] == 2
    assert document["sets"]["sim"]["sources"] == [str(sim)]
    assert document["ratio_of"] == "sim/real"
    assert document["ratios"]["counts.vehicles"] == pytest.approx(2.0)
    assert document["config"]["smooth_steps"] == 5
    assert document["config"]["interaction_range_m"] == 100.0
    assert document["sets"]["sim"]["lane_change_gaps"]["changes"] == 1
    assert "following.gap.p50_m" in document["ratios"]
    for png in ("driving_stats.png", "interactions.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not list(out.glob(".*.tmp"))  # nothing left of the atomic writes


def test_compare_cli_one_set_without_out(tmp_path, capsys):
    sim = tmp_path / "sim-i80.txt"
    write_ngsim(i80_recording(with_change=True), sim)
    assert main(["compare", "--data", str(sim)]) == 0
    assert capsys.readouterr().out.splitlines()[0].split() == ["data"]


@pytest.mark.parametrize("case", ["missing", "bad", "names"])
def test_compare_cli_expected_failures_are_one_line_and_exit_2(tmp_path, capsys, case):
    good = tmp_path / "good-i80.txt"
    write_ngsim(i80_recording(with_change=False), good)
    argv = ["compare", "--data", str(good), "--against"]
    if case == "missing":
        argv.append(str(tmp_path / "nowhere.txt"))
    elif case == "bad":
        bad = tmp_path / "bad-i80.txt"
        bad.write_text("this is not an NGSIM file\n")
        argv.append(str(bad))
    else:
        argv += [str(good), "--names", "only-one"]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    captured = capsys.readouterr()
    assert captured.err.startswith("trajpred compare: ")
    assert len(captured.err.strip().splitlines()) == 1
    assert not (tmp_path / "out").exists()
