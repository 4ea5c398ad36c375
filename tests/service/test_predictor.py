"""PredictionPipeline around stand-in networks: which rows reach the trajectory network."""

import numpy as np
import pytest

from app.core import contract, features, kinematics, road
from app.core.contract import KEEP, LEFT, RIGHT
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


def _uniform_intention(f):
    return np.full((len(f), len(contract.INTENTIONS)), 1.0 / len(contract.INTENTIONS), np.float32)


def _row_wise_intention(f):
    """(B, 3) probabilities that depend on each row's features only."""
    logits = f.sum(axis=(1, 2))[:, None] * np.array([1e-3, 2e-3, -1e-3])
    p = np.exp(logits - logits.max(axis=1, keepdims=True))
    return (p / p.sum(axis=1, keepdims=True)).astype(np.float32)


def _pipeline(net, markings=MARKINGS, intention=_uniform_intention):
    return PredictionPipeline(intention, net, markings)


def test_a_change_off_the_road_is_not_run_through_the_trajectory_network():
    net = _RowWiseTrajectoryNet()
    x, y = _histories([1.83, 5.49, 9.15])  # leftmost, middle and rightmost lane
    _pipeline(net).predict(x, y)
    # keep: 3 rows; left: not from the leftmost lane; right: not from the rightmost lane
    assert net.batch_sizes == [3 + 2 + 2]


def _every_row_through_the_network(net, x, y, markings):
    """The reference: (3, N, H, 2) outputs of all 3 N (intention, track) rows, none skipped, with
    the tracks and the (3, N) target centres they were computed for."""
    tracks = features.smooth_tracks(x, y)
    lane = features.current_lane_of(tracks, markings)
    centres = road.target_centre(lane[None, :], np.arange(len(contract.INTENTIONS))[:, None], markings)
    batch = np.concatenate([features.assemble_features(tracks, markings, c) for c in centres])
    return net(batch).astype(np.float64).reshape(len(centres), len(x), H, 2), tracks, centres


@pytest.mark.parametrize(
    ("markings", "lateral_positions"),
    [
        (MARKINGS, [1.83, 5.49, 9.15, 1.5, 9.9]),  # both edge lanes, the middle one, mixed order
        (np.array([0.0, 3.66]), [1.2, 1.83, 2.5]),  # one lane: both changes are clamped
    ],
)
def test_the_answers_are_those_of_every_row_through_the_network(markings, lateral_positions):
    x, y = _histories(lateral_positions)
    net = _RowWiseTrajectoryNet()
    predictions = _pipeline(net, markings, _row_wise_intention).predict(x, y)
    want, tracks, centres = _every_row_through_the_network(_RowWiseTrajectoryNet(), x, y, markings)
    # The intention network sees x_dev from the current lane's centre: keep's features.
    want_p = _row_wise_intention(features.assemble_features(tracks, markings, centres[KEEP])).astype(np.float64)
    want_y = kinematics.integrate_longitudinal(tracks.y[:, -1], tracks.v_y[:, -1], want[..., 0], contract.DT_S)
    want_x = kinematics.lateral_positions(want[..., 1], centres)
    np.testing.assert_array_equal(predictions.mode_y, want_y.transpose(1, 0, 2))
    np.testing.assert_array_equal(predictions.mode_x, want_x.transpose(1, 0, 2))
    np.testing.assert_array_equal(predictions.probabilities, want_p)
    np.testing.assert_allclose(predictions.time_s, contract.DT_S * np.arange(1, H + 1), rtol=0, atol=1e-12)
    if len(markings) == 2:
        assert net.batch_sizes == [len(x)]  # keep only


def test_an_edge_lane_vehicle_gets_the_keep_trajectory_for_the_change_off_the_road():
    x, y = _histories([1.83, 5.49, 9.15])
    predictions = _pipeline(_RowWiseTrajectoryNet()).predict(x, y)

    # The premise: clamped to the current lane, the off-road change has keep's very features.
    tracks = features.smooth_tracks(x[:1], y[:1])
    lane = features.current_lane_of(tracks, MARKINGS)
    keep_centre = road.target_centre(lane, np.array([KEEP]), MARKINGS)
    left_centre = road.target_centre(lane, np.array([LEFT]), MARKINGS)
    np.testing.assert_array_equal(
        features.assemble_features(tracks, MARKINGS, keep_centre),
        features.assemble_features(tracks, MARKINGS, left_centre),
    )

    for modes in (predictions.mode_x, predictions.mode_y):
        np.testing.assert_array_equal(modes[0, LEFT], modes[0, KEEP])  # leftmost lane
        np.testing.assert_array_equal(modes[2, RIGHT], modes[2, KEEP])  # rightmost lane
    # Where both neighbours exist, every mode is the network's own answer for it (mode_y depends
    # on the network's output only, mode_x also on the target centre).
    assert not np.array_equal(predictions.mode_y[1, LEFT], predictions.mode_y[1, KEEP])
    assert not np.array_equal(predictions.mode_y[1, RIGHT], predictions.mode_y[1, KEEP])
    assert not np.array_equal(predictions.mode_y[1, LEFT], predictions.mode_y[1, RIGHT])


def test_with_no_vehicle_in_an_edge_lane_the_batch_is_three_per_track():
    net = _RowWiseTrajectoryNet()
    x, y = _histories([5.49, 5.6])
    _pipeline(net).predict(x, y)
    assert net.batch_sizes == [6]
