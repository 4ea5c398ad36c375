"""Features from positions and positions from outputs, on tracks whose answers are known."""

import numpy as np
import pytest

from app.core import features, kinematics, road
from app.core.contract import DT_S, FEATURE_NAMES, HISTORY_STEPS, HORIZON_STEPS

MARKINGS = np.array([0.0, 3.66, 7.32, 10.98])
T = np.arange(HISTORY_STEPS) * DT_S
COL = {name: i for i, name in enumerate(FEATURE_NAMES)}


def test_straight_track_has_constant_features():
    x = np.full(HISTORY_STEPS, 5.0)  # lane 1, 0.49 m right of its centre... centre is 5.49
    y = 100.0 + 25.0 * T
    tracks = features.smooth_tracks(x, y)
    f = features.intention_features(tracks, MARKINGS)
    assert f.shape == (1, HISTORY_STEPS, len(FEATURE_NAMES)) and f.dtype == np.float32
    assert np.allclose(f[0, :, COL["x_rel"]], 5.0 - 3.66, atol=1e-5)
    assert np.allclose(f[0, :, COL["x_dev"]], 5.0 - 5.49, atol=1e-5)
    for name in ("x_rel_dot", "x_rel_ddot", "x_dev_dot", "x_dev_ddot", "a_y"):
        assert np.allclose(f[0, :, COL[name]], 0.0, atol=1e-4), name
    assert np.allclose(f[0, :, COL["v_y"]], 25.0, atol=1e-4)


def test_quadratic_motion_gives_exact_derivatives_everywhere_including_the_last_step():
    x = 4.0 + 0.3 * T + 0.1 * T**2
    y = 50.0 + 20.0 * T - 0.75 * T**2
    tracks = features.smooth_tracks(x, y)
    assert np.allclose(tracks.x_dot[0], 0.3 + 0.2 * T, atol=1e-9)
    assert np.allclose(tracks.x_ddot[0], 0.2, atol=1e-9)
    assert np.allclose(tracks.v_y[0], 20.0 - 1.5 * T, atol=1e-9)
    assert np.allclose(tracks.a_y[0], -1.5, atol=1e-9)


@pytest.mark.parametrize(("noise_m", "max_v_rms", "max_a_rms"), [(0.1, 0.16, 0.16), (0.3, 0.5, 0.5)])
def test_derivatives_stay_stable_under_position_noise(noise_m, max_v_rms, max_a_rms):
    rng = np.random.default_rng(0)
    y_clean = 20.0 * T
    y = y_clean + rng.normal(0.0, noise_m, (2000, HISTORY_STEPS))
    tracks = features.smooth_tracks(np.full_like(y, 5.0), y)
    # Finite differences would give about noise * sqrt(2) / DT = 4.2 m/s at 0.3 m; the filter
    # must bring the last step (the one prediction starts from) well under a metre per second.
    v_rms = np.sqrt(np.mean((tracks.v_y[:, -1] - 20.0) ** 2))
    a_rms = np.sqrt(np.mean(tracks.a_y[:, -1] ** 2))
    assert v_rms < max_v_rms and a_rms < max_a_rms, (v_rms, a_rms)


def test_features_are_vectorised_row_by_row():
    rng = np.random.default_rng(1)
    x = 5.0 + rng.normal(0, 0.2, (7, HISTORY_STEPS))
    y = 10.0 * T + rng.normal(0, 0.2, (7, HISTORY_STEPS))
    together = features.intention_features(features.smooth_tracks(x, y), MARKINGS)
    for i in range(7):
        alone = features.intention_features(features.smooth_tracks(x[i], y[i]), MARKINGS)
        assert np.allclose(together[i], alone[0], atol=1e-5)


def test_features_per_target_equal_one_assembly_per_target_bit_for_bit():
    rng = np.random.default_rng(2)
    x = np.array([[1.2], [5.0], [9.6]]) + rng.normal(0, 0.2, (3, HISTORY_STEPS))  # one per lane
    y = 10.0 * T + rng.normal(0, 0.2, (3, HISTORY_STEPS))
    tracks = features.smooth_tracks(x, y)
    lane = features.current_lane_of(tracks, MARKINGS)
    centres = road.target_centre(lane[None, :], np.arange(3)[:, None], MARKINGS)  # keep, left, right
    together = features.features_per_target(tracks, MARKINGS, centres)
    assert together.shape == (3, 3, HISTORY_STEPS, len(FEATURE_NAMES)) and together.dtype == np.float32
    for k in range(3):
        np.testing.assert_array_equal(together[k], features.assemble_features(tracks, MARKINGS, centres[k]))
    # The keep hypothesis is the intention network's input (x_dev from the current lane's centre).
    np.testing.assert_array_equal(together[0], features.intention_features(tracks, MARKINGS))
    assert not np.array_equal(together[1][1], together[0][1])  # a real left change differs in x_dev


@pytest.mark.parametrize(
    ("x", "y", "field"),
    [
        (np.full(50, np.nan), np.zeros(50), "x"),
        (np.zeros(50), np.full(50, np.inf), "y"),
        (np.zeros(50), np.zeros(49), "y"),
        (np.zeros((2, 3, 50)), np.zeros((2, 3, 50)), "x"),
    ],
)
def test_bad_positions_raise_naming_the_array(x, y, field):
    with pytest.raises(features.FeatureInputError) as info:
        features.smooth_tracks(x, y)
    assert info.value.field == field


def test_constant_acceleration_track_integrates_back_exactly():
    """A track built step by step with eq. 9-10 is recovered exactly by the core's integration."""
    dt, a, v, y = DT_S, -0.8, 22.0, 37.0
    expected = []
    for _ in range(HORIZON_STEPS):
        v += a * dt
        y += v * dt
        expected.append(y)
    got = kinematics.integrate_longitudinal(np.array([37.0]), np.array([22.0]), np.full((1, HORIZON_STEPS), a), dt)
    assert np.allclose(got[0], expected, atol=1e-9)


def test_lateral_positions_are_target_centre_plus_deviation():
    centre = road.lane_centres(MARKINGS)[[0, 2]]
    x_dev = np.array([[0.1] * HORIZON_STEPS, [-0.2] * HORIZON_STEPS])
    assert np.allclose(kinematics.lateral_positions(x_dev, centre), [[1.93] * 50, [8.95] * 50])


def test_integration_matrix_matches_a_step_by_step_loop_for_any_acceleration():
    rng = np.random.default_rng(2)
    a = rng.normal(0, 1, (3, HORIZON_STEPS))
    got = kinematics.integrate_longitudinal(np.zeros(3), np.full(3, 10.0), a, DT_S)
    v, y = np.full(3, 10.0), np.zeros(3)
    for k in range(HORIZON_STEPS):
        v = v + a[:, k] * DT_S
        y = y + v * DT_S
        assert np.allclose(got[:, k], y, atol=1e-9)
