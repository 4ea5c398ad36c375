"""The trajectory network's skip connections (training/models.py) and their round trip through
a saved model directory."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from app.core.contract import DT_S, HISTORY_STEPS, HORIZON_STEPS, N_FEATURES, X_DEV, X_DEV_DOT
from training.models import TrajectoryNet


def _silenced(velocity_skip: bool) -> TrajectoryNet:
    """A network whose dense layer outputs 0: what is left is the skip alone."""
    net = TrajectoryNet(np.zeros(N_FEATURES), np.ones(N_FEATURES), np.ones(2), velocity_skip=velocity_skip)
    with torch.no_grad():
        net.head.weight.zero_()
        net.head.bias.zero_()
    return net.eval()


def _features(rng: np.random.Generator, n: int = 5) -> torch.Tensor:
    return torch.as_tensor(rng.standard_normal((n, HISTORY_STEPS, N_FEATURES)), dtype=torch.float32)


@pytest.mark.parametrize("velocity_skip", [False, True])
def test_the_skip_alone_is_the_last_position_or_constant_velocity(velocity_skip):
    features = _features(np.random.default_rng(0))
    out = _silenced(velocity_skip)(features).detach().numpy()
    last_x_dev = features[:, -1, X_DEV].numpy()[:, None]
    last_speed = features[:, -1, X_DEV_DOT].numpy()[:, None]
    times = (np.arange(HORIZON_STEPS) + 1) * DT_S
    want = last_x_dev + (last_speed if velocity_skip else 0.0) * times
    np.testing.assert_allclose(out[..., 1], want, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(out[..., 0], 0.0)


def test_a_saved_state_remembers_its_skip_and_old_states_load_as_position_only(tmp_path):
    from training.export import PYTORCH_FILE, load_pytorch_networks

    features = _features(np.random.default_rng(1))
    with_skip = _silenced(True)
    old = {k: v for k, v in _silenced(False).state_dict().items() if k != "lateral_skip_time_s"}
    torch.save({"trajectory": with_skip.state_dict(), "no_intention": old}, tmp_path / PYTORCH_FILE)
    loaded = load_pytorch_networks(tmp_path)
    torch.testing.assert_close(loaded["trajectory"](features), with_skip(features))
    torch.testing.assert_close(loaded["no_intention"](features), _silenced(False)(features))
