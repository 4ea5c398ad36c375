"""Neighbours hidden at random in training batches read exactly as the core's empty slots."""

from __future__ import annotations

import numpy as np
import pytest

from app.core.contract import NEIGHBOUR_SLOTS, SURROUNDING_FEATURES
from app.core.surroundings import N_SURROUNDING, empty_surroundings
from training.augment import NeighbourHiding

SEEN = [SURROUNDING_FEATURES.index(f"{slot}_seen") for slot in NEIGHBOUR_SLOTS]
LANES = [SURROUNDING_FEATURES.index("left_lane_exists"), SURROUNDING_FEATURES.index("right_lane_exists")]


def _full(batch: int, steps: int = 5) -> np.ndarray:
    """Every slot seen, 20 m away, 1 m/s faster; both lanes beside exist."""
    out = np.tile(np.tile([20.0, 1.0, 1.0], len(NEIGHBOUR_SLOTS)).tolist() + [1.0, 1.0], (batch, steps, 1))
    return out.astype(np.float32)


def test_hidden_slots_are_empty_slots_over_the_whole_history_and_the_lanes_stay():
    batch = _full(4000)
    hidden = NeighbourHiding(slot_p=0.3, scene_p=0.2).apply(batch, np.random.default_rng(0))
    assert hidden.shape == (4000, 5, N_SURROUNDING) and np.array_equal(batch, _full(4000))  # a copy
    empty = empty_surroundings(())
    for slot, seen in enumerate(SEEN):
        columns = slice(3 * slot, 3 * slot + 3)
        gone = hidden[:, 0, seen] == 0.0
        assert np.all(hidden[gone][:, :, columns] == empty[columns])  # every step of the window
        assert np.all(hidden[~gone][:, :, columns] == batch[~gone][:, :, columns])
    assert np.all(hidden[..., LANES] == 1.0)
    # Lone windows (all six hidden) come from scene_p and from six independent slot draws.
    lone = (hidden[:, 0, SEEN] == 0.0).all(axis=1).mean()
    assert lone == pytest.approx(0.2 + 0.8 * 0.3**6, abs=0.02)
    assert (hidden[:, 0, SEEN] == 0.0).mean() == pytest.approx(0.2 + 0.8 * 0.3, abs=0.02)


def test_no_hiding_changes_nothing_and_bad_probabilities_are_refused():
    batch = _full(10)
    assert np.array_equal(NeighbourHiding(0.0, 0.0).apply(batch, np.random.default_rng(1)), batch)
    with pytest.raises(ValueError, match="slot_p"):
        NeighbourHiding(slot_p=1.5)
