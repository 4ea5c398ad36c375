"""PredictionPipeline around stand-in networks: which rows reach the trajectory network."""

import numpy as np

from app.core import contract, features, road
from app.predictor import PredictionPipeline

MARKINGS = np.array([0.0, 3.66, 7.32, 10.98])  # three lanes; centres 1.83, 5.49, 9.15 m
H = contract.HORIZON_STEPS


def _histories(lateral_positions):
    """(N, HISTORY_STEPS) x, y of vehicles at 20 m/s, each at a constant lateral position."""
    t = np.arange(contract.HISTORY_STEPS) * contract.DT_S
    x = np.repeat(np.asarray(lateral_positions, dtype=float)[:, None], contract.HISTORY_STEPS, axis=1)
    y = np.broadcast_to(20.0 * t, x.shape).copy()
    return x, y


class _RowWiseTrajectoryNet:
    """Outputs (B, H, 2) that depend on each row's features only, and records batch sizes."""

    def __init__(self):
        self.batch_sizes = []

    def __call__(self, batch):
        self.batch_sizes.append(len(batch))
        summary = batch.sum(axis=(1, 2))[:, None] * 1e-3  # (B, 1)
        steps = np.arange(H)[None, :] * 1e-2
        return np.stack([summary + steps, summary - steps], axis=-1).astype(np.float32)


def _pipeline(net):
    def uniform_intention(f):
        return np.full((len(f), len(contract.INTENTIONS)), 1.0 / len(contract.INTENTIONS), np.float32)

    return PredictionPipeline(uniform_intention, net, MARKINGS)


def test_a_change_off_the_road_is_not_run_through_the_trajectory_network():
    net = _RowWiseTrajectoryNet()
    x, y = _histories([1.83, 5.49, 9.15])  # leftmost, middle and rightmost lane
    _pipeline(net).predict(x, y)
    # keep: 3 rows; left: not from the leftmost lane; right: not from the rightmost lane
    assert net.batch_sizes == [3 + 2 + 2]


def test_an_edge_lane_vehicle_gets_the_keep_trajectory_for_the_change_off_the_road():
    x, y = _histories([1.83, 5.49, 9.15])
    predictions = _pipeline(_RowWiseTrajectoryNet()).predict(x, y)
    keep, left, right = (contract.INTENTIONS.index(k) for k in ("keep", "left", "right"))

    # The premise: clamped to the current lane, the off-road change has keep's very features.
    tracks = features.smooth_tracks(x[:1], y[:1])
    lane = features.current_lane_of(tracks, MARKINGS)
    keep_centre = road.target_centre(lane, np.array([keep]), MARKINGS)
    left_centre = road.target_centre(lane, np.array([left]), MARKINGS)
    np.testing.assert_array_equal(
        features.assemble_features(tracks, MARKINGS, keep_centre),
        features.assemble_features(tracks, MARKINGS, left_centre),
    )

    for modes in (predictions.mode_x, predictions.mode_y):
        np.testing.assert_array_equal(modes[0, left], modes[0, keep])  # leftmost lane
        np.testing.assert_array_equal(modes[2, right], modes[2, keep])  # rightmost lane
    # Where both neighbours exist, every mode is the network's own answer for it.
    assert not np.array_equal(predictions.mode_x[1, left], predictions.mode_x[1, keep])
    assert not np.array_equal(predictions.mode_x[1, right], predictions.mode_x[1, keep])
    assert not np.array_equal(predictions.mode_y[1, left], predictions.mode_y[1, right])


def test_with_no_vehicle_in_an_edge_lane_the_batch_is_three_per_track():
    net = _RowWiseTrajectoryNet()
    x, y = _histories([5.49, 5.6])
    _pipeline(net).predict(x, y)
    assert net.batch_sizes == [6]
