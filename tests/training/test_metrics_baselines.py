"""Metrics on inputs whose answer is known by hand; baselines on tracks they must predict exactly."""

from __future__ import annotations

import math

import numpy as np
import pytest

from app.core.contract import DT_S, HISTORY_STEPS, HORIZON_STEPS, INTENTIONS
from app.core.kinematics import integrate_longitudinal
from training import baselines, metrics, plots

N_TOTAL = HISTORY_STEPS + HORIZON_STEPS
T_S = np.arange(N_TOTAL) * DT_S  # (100,) s, time of every sample of a history + future track


def split(track: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(N, 100) -> history (N, 50), future (N, 50)."""
    return track[:, :HISTORY_STEPS], track[:, HISTORY_STEPS:]


# ---------------------------------------------------------------- RMSE per horizon


def test_horizon_index_is_the_step_that_lies_h_seconds_ahead():
    assert metrics.HORIZON_INDEX == (9, 19, 29, 39, 49)


def test_constant_offset_gives_that_rmse_at_every_horizon():
    rng = np.random.default_rng(0)
    true_x = rng.normal(5.0, 2.0, (7, HORIZON_STEPS))
    true_y = rng.normal(300.0, 50.0, (7, HORIZON_STEPS))
    m = metrics.rmse_per_horizon(true_x + 0.5, true_y - 2.0, true_x, true_y)
    assert m["rmse_lat_m"] == pytest.approx([0.5] * 5, abs=1e-12)
    assert m["rmse_lon_m"] == pytest.approx([2.0] * 5, abs=1e-12)
    assert m["rmse_m"] == pytest.approx([math.sqrt(4.25)] * 5, abs=1e-12)


def test_error_growing_with_time_is_read_at_the_right_steps():
    # dx = future time (s): the lateral RMSE at h seconds must be exactly h.
    time_s = (np.arange(HORIZON_STEPS) + 1) * DT_S
    zeros = np.zeros((3, HORIZON_STEPS))
    m = metrics.rmse_per_horizon(zeros + time_s, zeros, zeros, zeros)
    assert m["rmse_lat_m"] == pytest.approx([1, 2, 3, 4, 5], abs=1e-12)
    assert m["rmse_lon_m"] == [0.0] * 5


def test_rmse_averages_squares_over_windows():
    # Errors 1 and 3 m in two windows: sqrt((1 + 9) / 2) = sqrt(5), not the mean error 2.
    pred_y = np.array([[1.0] * HORIZON_STEPS, [3.0] * HORIZON_STEPS])
    zeros = np.zeros_like(pred_y)
    m = metrics.rmse_per_horizon(zeros, pred_y, zeros, zeros)
    assert m["rmse_lon_m"] == pytest.approx([math.sqrt(5)] * 5)


@pytest.mark.parametrize(
    "shape_pred, shape_true",
    [((4, HORIZON_STEPS), (5, HORIZON_STEPS)), ((4, 30), (4, 30)), ((HORIZON_STEPS,), (HORIZON_STEPS,))],
)
def test_rmse_rejects_bad_shapes(shape_pred, shape_true):
    with pytest.raises(ValueError):
        metrics.rmse_per_horizon(np.zeros(shape_pred), np.zeros(shape_pred), np.zeros(shape_true), np.zeros(shape_true))


# ---------------------------------------------------------------- classification

CONFUSION = [[5, 1, 0], [2, 3, 1], [0, 0, 4]]  # rows true keep / left / right, columns predicted
# By hand, F1 = 2 tp / (2 tp + fp + fn):
#   keep  tp 5 fp 2 fn 1: P 5/7, R 5/6, F1 10/13
#   left  tp 3 fp 1 fn 3: P 3/4, R 1/2, F1 6/10
#   right tp 4 fp 1 fn 0: P 4/5, R 1,   F1 8/9
EXPECTED = {
    "keep": (5 / 7, 5 / 6, 10 / 13, 6),
    "left": (3 / 4, 1 / 2, 6 / 10, 6),
    "right": (4 / 5, 1.0, 8 / 9, 4),
}


def labels_from_confusion(confusion) -> tuple[np.ndarray, np.ndarray]:
    pairs = [(i, j) for i, row in enumerate(confusion) for j, n in enumerate(row) for _ in range(n)]
    rng = np.random.default_rng(1)
    rng.shuffle(pairs)  # order must not matter
    true, pred = np.array(pairs).T
    return true, pred


@pytest.mark.parametrize("as_names", [False, True], ids=["indices", "names"])
def test_known_confusion_matrix_gives_hand_computed_scores(as_names):
    true, pred = labels_from_confusion(CONFUSION)
    if as_names:
        true, pred = np.array(INTENTIONS)[true], np.array(INTENTIONS)[pred]
    report = metrics.classification_report(true, pred)
    assert report["confusion_matrix"] == CONFUSION
    assert report["accuracy"] == pytest.approx(12 / 16)
    for name, (precision, recall, f1, support) in EXPECTED.items():
        got = report["per_class"][name]
        assert got["precision"] == pytest.approx(precision), name
        assert got["recall"] == pytest.approx(recall), name
        assert got["f1"] == pytest.approx(f1), name
        assert got["support"] == support, name
    assert report["macro_f1"] == pytest.approx((10 / 13 + 6 / 10 + 8 / 9) / 3)


def test_zero_divisions_count_as_zero():
    # 'left' never occurs and is never predicted; 'right' occurs but is never predicted.
    report = metrics.classification_report([0, 0, 2], [0, 0, 0])
    assert report["per_class"]["left"] == {"precision": 0.0, "recall": 0.0, "f1": 0.0, "support": 0}
    assert report["per_class"]["right"] == {"precision": 0.0, "recall": 0.0, "f1": 0.0, "support": 1}
    keep_f1 = 2 * (2 / 3) * 1.0 / (2 / 3 + 1.0)
    assert report["macro_f1"] == pytest.approx(keep_f1 / 3)


@pytest.mark.parametrize(
    "true, pred",
    [([0, 1], [0]), ([0, 3], [0, 1]), (["keep", "straight"], ["keep", "left"]), ([0.5, 1.0], [0, 1])],
)
def test_classification_rejects_bad_labels(true, pred):
    with pytest.raises(ValueError):
        metrics.classification_report(true, pred)


# ---------------------------------------------------------------- anticipation

TIMES = np.round(np.arange(50, -1, -1) * DT_S, 10)  # 5.0, 4.9, ..., 0.0 s before the crossing


def series(high_when) -> np.ndarray:
    """Probability 0.9 where high_when(t) holds, 0.2 elsewhere, on TIMES."""
    return np.where(high_when(TIMES), 0.9, 0.2)


@pytest.mark.parametrize(
    "probability, expected_s",
    [
        (series(lambda t: t <= 2.3 + 1e-9), 2.3),  # rises 2.3 s before and stays
        (series(lambda t: (t <= 4.0 + 1e-9) & ~np.isclose(t, 3.0)), 2.9),  # dip at 3.0 s: last rise
        (series(lambda t: t > 10), 0.0),  # never above
        (series(lambda t: t >= 0.1 - 1e-9), 0.0),  # falls back at the crossing: not recognised
        (series(lambda t: np.isclose(t, 0.0)), 0.0),  # only at the crossing itself
        (series(lambda t: t >= 0), 5.0),  # from the first sample: a lower bound, the window's length
        (np.where(TIMES <= 1.0 + 1e-9, 0.5, 0.2), 0.0),  # exactly 0.5 does not exceed 0.5
    ],
    ids=["rise-2.3", "dip-then-rise", "never", "lost-at-crossing", "only-at-crossing", "always", "at-0.5"],
)
def test_anticipation_time_of_hand_made_series(probability, expected_s):
    assert metrics.anticipation_time(TIMES, probability) == pytest.approx(expected_s, abs=1e-9)


def test_samples_after_the_crossing_are_ignored():
    times = np.round(np.arange(50, -11, -1) * DT_S, 10)  # 5.0 .. -1.0 s
    probability = np.where((times <= 2.3 + 1e-9) & (times >= 0), 0.9, 0.2)
    assert metrics.anticipation_time(times, probability) == pytest.approx(2.3)


@pytest.mark.parametrize(
    "times, probability",
    [(TIMES[::-1], series(lambda t: t < 1)), (TIMES, np.zeros(3)), (-TIMES[:-1] - 1, np.zeros(50))],
    ids=["increasing", "length-mismatch", "all-after-crossing"],
)
def test_anticipation_time_rejects_bad_series(times, probability):
    with pytest.raises(ValueError):
        metrics.anticipation_time(times, probability)


def test_anticipation_statistics_over_events():
    rises = [2.3, 2.9, -1.0, 5.0, 1.0]  # the third never rises above 0.5 before the crossing
    events = [(TIMES, series(lambda t, r=r: t <= r + 1e-9) if r < 10 else series(lambda t: t < 0)) for r in rises]
    result = metrics.anticipation(events)
    # Anticipation times 2.3, 2.9, 0.0, 5.0, 1.0 -> sorted 0, 1, 2.3, 2.9, 5.
    assert result["median_s"] == pytest.approx(2.3)
    assert result["p10_s"] == pytest.approx(0.4)  # linear: 0 + 0.4 * (1 - 0)
    assert result["recognised_before_crossing"] == pytest.approx(0.8)
    assert result["events"] == 5


def test_anticipation_without_events_reports_none():
    assert metrics.anticipation([]) == {
        "median_s": None,
        "p10_s": None,
        "recognised_before_crossing": None,
        "events": 0,
    }


# ---------------------------------------------------------------- baselines


def constant_velocity_tracks() -> tuple[np.ndarray, np.ndarray]:
    """(2, 100) x, y m: straight lines at two speeds, one drifting left, one right."""
    x = np.stack([5.0 + 0.3 * T_S, 9.0 - 0.2 * T_S])
    y = np.stack([100.0 + 25.0 * T_S, 40.0 + 8.0 * T_S])
    return x, y


@pytest.mark.parametrize(
    "baseline",
    [baselines.constant_velocity, baselines.constant_acceleration, baselines.kalman],
    ids=["cv", "ca", "kalman"],
)
def test_baselines_return_one_future_per_track(baseline):
    x, y = constant_velocity_tracks()
    x_fut, y_fut = baseline(split(x)[0], split(y)[0])
    assert x_fut.shape == y_fut.shape == (2, HORIZON_STEPS)


def test_constant_velocity_is_exact_on_a_constant_velocity_track():
    x, y = constant_velocity_tracks()
    x_fut, y_fut = baselines.constant_velocity(split(x)[0], split(y)[0])
    np.testing.assert_allclose(x_fut, split(x)[1], rtol=0, atol=1e-6)
    np.testing.assert_allclose(y_fut, split(y)[1], rtol=0, atol=1e-6)


def discrete_constant_acceleration(p0: np.ndarray, v0: np.ndarray, a: np.ndarray) -> np.ndarray:
    """(N, 100) positions built by eq. 9-10 (app.core.kinematics) from p0, v0, a (N,)."""
    a_steps = np.repeat(a[:, None], N_TOTAL - 1, axis=1)
    return np.concatenate([p0[:, None], integrate_longitudinal(p0, v0, a_steps, DT_S)], axis=1)


# How small, and why: such a track is an exact quadratic in time, y0 + v0 t + a t^2 / 2 + a dt t / 2,
# so the quadratic Savitzky-Golay fit recovers position, velocity and acceleration exactly, and the
# half-step shift of v0 (see baselines._hold_acceleration) makes eq. 9-10 continue it exactly. What
# is left is floating-point rounding of the (50, 50) filter matrices applied to positions of a few
# hundred metres: measured below 1e-10 m, asserted below 1e-6 m.
CA_TOLERANCE_M = 1e-6


def test_constant_acceleration_is_exact_on_a_track_built_by_eq_9_10():
    x = discrete_constant_acceleration(np.array([5.0, 9.0]), np.array([0.4, -0.1]), np.array([-0.05, 0.08]))
    y = discrete_constant_acceleration(np.array([100.0, 0.0]), np.array([20.0, 8.0]), np.array([1.5, -0.8]))
    x_fut, y_fut = baselines.constant_acceleration(split(x)[0], split(y)[0])
    np.testing.assert_allclose(x_fut, split(x)[1], rtol=0, atol=CA_TOLERANCE_M)
    np.testing.assert_allclose(y_fut, split(y)[1], rtol=0, atol=CA_TOLERANCE_M)


def test_constant_acceleration_is_exact_on_a_continuous_track():
    y = np.stack([100.0 + 20.0 * T_S + 0.5 * 1.5 * T_S**2, 8.0 * T_S - 0.5 * 0.8 * T_S**2])
    x = np.stack([5.0 + 0.4 * T_S, 9.0 - 0.5 * 0.05 * T_S**2])
    x_fut, y_fut = baselines.constant_acceleration(split(x)[0], split(y)[0])
    np.testing.assert_allclose(x_fut, split(x)[1], rtol=0, atol=CA_TOLERANCE_M)
    np.testing.assert_allclose(y_fut, split(y)[1], rtol=0, atol=CA_TOLERANCE_M)


def test_without_the_half_step_shift_eq_9_10_would_overshoot_by_a_dt_t_over_2():
    # Why constant_acceleration shifts v0: the unshifted smoothed speed gives an error a dt t / 2.
    a = 1.0
    y = discrete_constant_acceleration(np.array([0.0]), np.array([20.0]), np.array([a]))
    hist, fut = split(y)
    speed = (hist[0, -1] - hist[0, -2]) / DT_S + a * DT_S / 2  # instantaneous speed at the last sample
    naive = integrate_longitudinal(hist[:, -1], np.array([speed]), np.full((1, HORIZON_STEPS), a), DT_S)
    np.testing.assert_allclose(naive - fut, a * DT_S / 2 * baselines.FUTURE_TIME_S[None], atol=1e-9)


@pytest.mark.parametrize(
    "config",
    [
        baselines.KalmanConfig(),
        baselines.KalmanConfig(model_lon="cv", q_lon=0.3, model_lat="cv"),
        baselines.KalmanConfig(model_lon="ca", model_lat="ca", q_lat=0.1),
    ],
    ids=["default", "cv-cv", "ca-ca"],
)
def test_kalman_is_exact_on_a_noiseless_constant_velocity_track(config):
    x, y = constant_velocity_tracks()
    x_fut, y_fut = baselines.kalman(split(x)[0], split(y)[0], config)
    np.testing.assert_allclose(x_fut, split(x)[1], rtol=0, atol=1e-3)
    np.testing.assert_allclose(y_fut, split(y)[1], rtol=0, atol=1e-3)


def noisy_constant_velocity_tracks(n: int, seed: int) -> tuple[np.ndarray, ...]:
    """x_hist, y_hist (noisy, 0.15 m), x_fut, y_fut (true), each (n, 50) m."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(2, 20, (n, 1)) + rng.normal(0, 0.3, (n, 1)) * T_S
    y = rng.uniform(0, 300, (n, 1)) + rng.uniform(5, 30, (n, 1)) * T_S
    x_noisy = x + rng.normal(0, 0.15, x.shape)
    y_noisy = y + rng.normal(0, 0.15, y.shape)
    return split(x_noisy)[0], split(y_noisy)[0], split(x)[1], split(y)[1]


def test_kalman_beats_plain_last_position_extrapolation_on_noisy_tracks():
    x_hist, y_hist, x_true, y_true = noisy_constant_velocity_tracks(300, seed=2)
    # Plain extrapolation: the last raw position moving on at the last raw step's speed.
    t = baselines.FUTURE_TIME_S
    plain_x = x_hist[:, -1:] + (x_hist[:, -1:] - x_hist[:, -2:-1]) / DT_S * t
    plain_y = y_hist[:, -1:] + (y_hist[:, -1:] - y_hist[:, -2:-1]) / DT_S * t
    plain = metrics.rmse_per_horizon(plain_x, plain_y, x_true, y_true)["rmse_m"]
    filtered = metrics.rmse_per_horizon(*baselines.kalman(x_hist, y_hist), x_true, y_true)["rmse_m"]
    # With 0.15 m noise the plain 5 s error is about 15 m. The filter's is about 2.5 m, mostly
    # from the longitudinal acceleration its default "ca" model holds: ~0.2 m/s^2 of estimation
    # noise times t^2 / 2 = 12.5 s^2 (the price of following real speed changes, see KalmanConfig).
    assert all(f < p / 5 for f, p in zip(filtered, plain, strict=True)), (filtered, plain)
    assert filtered[-1] < 3.0, filtered


def test_kalman_treats_every_track_on_its_own():
    x_hist, y_hist, _, _ = noisy_constant_velocity_tracks(5, seed=3)
    x_all, y_all = baselines.kalman(x_hist, y_hist)
    for i in range(5):
        x_one, y_one = baselines.kalman(x_hist[i : i + 1], y_hist[i : i + 1])
        np.testing.assert_allclose(x_one[0], x_all[i], rtol=0, atol=1e-9)
        np.testing.assert_allclose(y_one[0], y_all[i], rtol=0, atol=1e-9)


def test_tune_kalman_picks_acceleration_for_accelerating_tracks():
    rng = np.random.default_rng(4)
    n = 200
    y = rng.uniform(5, 25, (n, 1)) * T_S + 0.5 * rng.choice([-1.0, 1.0], (n, 1)) * 1.5 * T_S**2
    x = np.full((n, N_TOTAL), 5.0)
    y_noisy = y + rng.normal(0, 0.15, y.shape)
    x_noisy = x + rng.normal(0, 0.15, x.shape)
    config = baselines.tune_kalman(split(x_noisy)[0], split(y_noisy)[0], split(x)[1], split(y)[1])
    assert config.model_lon == "ca"
    assert config.q_lon in baselines.Q_GRID and config.q_lat in baselines.Q_GRID


@pytest.mark.parametrize("field, value", [("model_lon", "jerk"), ("q_lat", 0.0), ("measurement_noise_m", -1.0)])
def test_kalman_config_rejects_bad_values(field, value):
    with pytest.raises(ValueError):
        baselines.KalmanConfig(**{field: value})


# ---------------------------------------------------------------- plots

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def assert_png(path) -> None:
    data = path.read_bytes()
    assert len(data) > 1000 and data.startswith(PNG_MAGIC), path


def test_plot_rmse_writes_a_png(tmp_path):
    fake = {
        "model": {"rmse_lon_m": [0.5, 1.4, 2.6, 4.0, 5.8], "rmse_lat_m": [0.15, 0.26, 0.38, 0.45, 0.49]},
        "constant_velocity": {
            "rmse_lon_m": [0.7, 1.8, 3.1, 4.7, 6.7],
            "rmse_lat_m": [0.3, 0.6, 0.9, 1.2, 1.5],
        },
    }
    path = plots.plot_rmse(fake, tmp_path / "rmse.png")
    assert path == tmp_path / "rmse.png"
    assert_png(path)


def test_plot_intention_vs_time_writes_a_png(tmp_path):
    rng = np.random.default_rng(5)
    events = []
    for direction, start in (("left", 50), ("left", 35), ("right", 50)):
        t = TIMES[-(start + 1) :]  # events need not share their first sample
        events.append(
            {
                "direction": direction,
                "time_before_crossing_s": t,
                "probability": np.clip(1 / (1 + np.exp(2 * (t - 2.5))) + rng.normal(0, 0.05, t.size), 0, 1),
            }
        )
    assert_png(plots.plot_intention_vs_time(events, tmp_path / "fig6.png"))
    # A direction without events still gets its panel.
    assert_png(plots.plot_intention_vs_time(events[:2], tmp_path / "left_only.png"))


def test_plot_examples_writes_a_png(tmp_path):
    t_hist, t_fut = T_S[:HISTORY_STEPS], T_S[HISTORY_STEPS:]
    shift = np.array([[0.0], [-3.66], [3.66]]) * (t_fut / t_fut[-1])
    example = {
        "x_hist": 5.5 + 0.0 * t_hist,
        "y_hist": 20.0 * t_hist,
        "x_fut": 5.5 - 3.0 * (t_fut - t_fut[0]) / 5.0,
        "y_fut": 20.0 * t_fut,
        "mode_x": 5.5 + shift,
        "mode_y": np.tile(20.0 * t_fut, (3, 1)),
        "probabilities": np.array([0.3, 0.6, 0.1]),
        "markings": np.arange(7) * 3.6576,
        "title": "vehicle 831",
    }
    path = plots.plot_examples([example, {**example, "title": "vehicle 967"}], tmp_path / "sub" / "fig5.png")
    assert_png(path)


def test_plots_close_their_figures(tmp_path):
    import matplotlib.pyplot as plt

    plots.plot_rmse({"m": {"rmse_lon_m": [1] * 5, "rmse_lat_m": [1] * 5}}, tmp_path / "a.png")
    assert plt.get_fignums() == []


def test_recall_by_time_to_crossing_counts_each_change_window_in_its_bin():
    nan = float("nan")
    true = [0, 1, 1, 2, 1, 2, 0]
    pred = [1, 1, 0, 2, 2, 2, 0]  # the keep false alarm must not count; a wrong direction is a miss
    ttc = [nan, 0.2, 0.4, 1.2, 1.3, 3.0, 3.0]  # the last bin is closed
    rows = metrics.recall_by_time_to_crossing(true, pred, ttc, edges=(0.0, 0.5, 1.0, 2.0, 3.0))
    bins = [(r["from_s"], r["to_s"], r["windows"]) for r in rows]
    assert bins == [(0.0, 0.5, 2), (0.5, 1.0, 0), (1.0, 2.0, 2), (2.0, 3.0, 1)]
    assert [r["recall"] for r in rows] == [0.5, 0.0, 0.5, 1.0]


def test_false_alarms_are_split_by_whether_a_crossing_follows():
    nan = float("nan")
    true = [0, 0, 0, 0, 1]
    pred = [1, 2, 0, 1, 0]
    ttc = [4.0, nan, nan, nan, 1.0]
    assert metrics.false_alarms(true, pred, ttc) == {
        "keep_windows": 4,
        "predicted_change": 3,
        "before_a_crossing": 1,
        "no_crossing_ahead": 2,
    }
    with pytest.raises(ValueError, match="shape"):
        metrics.false_alarms(true, pred[:-1], ttc)
