"""Fixtures shared across the suite."""

from __future__ import annotations

import numpy as np
import pytest

I80_MARKINGS = [round(3.6576 * k, 4) for k in range(8)]


def export_untrained_model(out_dir, seed: int = 0, spread: bool = False, surroundings: bool = False):
    """A real model directory with untrained weights: the fast stand-in for the shipped model.

    spread: its trajectory network also predicts spreads (an untrained spread head);
    surroundings: its networks also see the surrounding vehicles (contract.SCENE_FEATURE_NAMES).
    Returns (model_dir, intention_net, trajectory_net) so tests can compare with PyTorch.
    """
    import torch

    from app.core.manifest import ModelDescription, RoadInfo, TrainedOn
    from training.export import write_model_dir
    from training.models import IntentionNet, TrajectoryNet

    torch.manual_seed(seed)
    mean = np.array([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 15.0, 0.0])
    std = np.array([1.0, 0.5, 0.5, 1.5, 0.5, 0.5, 8.0, 1.0])
    if surroundings:
        from app.core.contract import NEIGHBOUR_SLOTS

        # Per slot (gap m, dv m/s, seen), then the two lane-exists flags.
        mean = np.concatenate([mean, np.tile([70.0, 0.0, 0.5], len(NEIGHBOUR_SLOTS)), [0.5, 0.5]])
        std = np.concatenate([std, np.tile([30.0, 3.0, 0.5], len(NEIGHBOUR_SLOTS)), [0.5, 0.5]])
    intention = IntentionNet(mean, std).eval()
    trajectory = TrajectoryNet(mean, std, np.array([1.0, 1.0])).eval()
    if spread:
        trajectory.add_spread_head()
    rng = np.random.default_rng(seed)
    parity_inputs = (mean + std * rng.standard_normal((8, 50, mean.size))).astype(np.float32)
    description = ModelDescription(
        name="untrained",
        version="test",
        road=RoadInfo(name="i80", markings=I80_MARKINGS),
        trained_on=TrainedOn(kind="none", description="untrained weights, for tests only"),
    )
    model_dir = write_model_dir(out_dir, intention, trajectory, description, parity_inputs)
    return model_dir, intention, trajectory


@pytest.fixture(scope="session")
def untrained_model(tmp_path_factory):
    """(model_dir, intention_net, trajectory_net) of an untrained but real exported model."""
    return export_untrained_model(tmp_path_factory.mktemp("model_store") / "untrained" / "test")


@pytest.fixture(scope="session")
def untrained_model_dir(untrained_model):
    return untrained_model[0]


@pytest.fixture(scope="session")
def untrained_spread_model(tmp_path_factory):
    """(model_dir, intention_net, trajectory_net) of an untrained model that predicts spreads."""
    return export_untrained_model(tmp_path_factory.mktemp("model_store") / "untrained_spread" / "test", spread=True)


@pytest.fixture(scope="session")
def untrained_scene_model(tmp_path_factory):
    """(model_dir, intention_net, trajectory_net) of an untrained model that sees the surrounding
    vehicles and predicts spreads, as the shipped model does."""
    return export_untrained_model(
        tmp_path_factory.mktemp("model_store") / "untrained_scene" / "test", spread=True, surroundings=True
    )
