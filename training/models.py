"""The two networks of the paper (III-A, III-D), in PyTorch.

Both take raw features (B, HISTORY_STEPS, N_FEATURES) in FEATURE_NAMES order and normalise them
inside, with statistics of the training split stored as buffers: the exported ONNX graphs then
take raw features and return physical units, and no caller can apply the wrong statistics.
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from app.core.contract import DT_S, HORIZON_STEPS, INTENTIONS, N_FEATURES, TRAJECTORY_OUTPUTS, X_DEV, X_DEV_DOT


class _Normaliser(nn.Module):
    def __init__(self, mean: np.ndarray, std: np.ndarray):
        super().__init__()
        self.register_buffer("mean", torch.as_tensor(mean, dtype=torch.float32).reshape(N_FEATURES))
        # Guard constant features (std 0) against division by zero.
        self.register_buffer("std", torch.as_tensor(np.maximum(std, 1e-6), dtype=torch.float32))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return (features - self.mean) / self.std


class IntentionNet(nn.Module):
    """LSTM(64) over the history, a dense layer on the last hidden state, softmax (eq. 12)."""

    def __init__(self, feature_mean: np.ndarray, feature_std: np.ndarray, hidden: int = 64):
        super().__init__()
        self.normalise = _Normaliser(feature_mean, feature_std)
        self.lstm = nn.LSTM(N_FEATURES, hidden, batch_first=True)
        self.head = nn.Linear(hidden, len(INTENTIONS))

    def logits(self, features: torch.Tensor) -> torch.Tensor:
        """(B, T, F) raw features -> (B, 3) unnormalised scores; used by the training loss."""
        hidden_states, _ = self.lstm(self.normalise(features))
        return self.head(hidden_states[:, -1])

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, T, F) raw features -> (B, 3) probabilities of keep / left / right."""
        return torch.softmax(self.logits(features), dim=-1)


class TrajectoryNet(nn.Module):
    """LSTM(128) and a dense layer to 50 future (a_y, x_dev) pairs (paper III-D).

    Outputs (B, HORIZON_STEPS, 2): a_y in m/s^2 and x_dev in m from the target lane's centre.
    x_dev is predicted as a change from the last observed x_dev (a skip connection): the first
    future steps then start where the vehicle is, and the network spends its capacity on the
    motion. With velocity_skip the skip is constant velocity instead, x_dev(t) = x_dev_last +
    x_dev_dot_last * t + network(t): the network predicts how the lateral motion departs from
    straight-line extrapolation, which is what it has to beat in the first seconds of a change,
    rather than re-deriving the product of a speed and a time from normalised features.
    output_scale (2,) brings the dense layer's unit-scale outputs to physical units.
    """

    def __init__(
        self,
        feature_mean: np.ndarray,
        feature_std: np.ndarray,
        output_scale: np.ndarray,
        hidden: int = 128,
        velocity_skip: bool = False,
    ):
        super().__init__()
        self.normalise = _Normaliser(feature_mean, feature_std)
        self.lstm = nn.LSTM(N_FEATURES, hidden, batch_first=True)
        self.head = nn.Linear(hidden, HORIZON_STEPS * len(TRAJECTORY_OUTPUTS))
        self.register_buffer("output_scale", torch.as_tensor(output_scale, dtype=torch.float32).reshape(2))
        # (H,) s, the times the last lateral speed is multiplied by in the skip; all zeros is the
        # position-only skip. A buffer, so a saved state says which skip its weights were trained with.
        skip_time = skip_times(velocity_skip)
        self.register_buffer("lateral_skip_time_s", torch.as_tensor(skip_time, dtype=torch.float32))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, T, F) raw features -> (B, HORIZON_STEPS, 2) with [..., 0] a_y, [..., 1] x_dev."""
        hidden_states, _ = self.lstm(self.normalise(features))
        raw = self.head(hidden_states[:, -1]).reshape(-1, HORIZON_STEPS, len(TRAJECTORY_OUTPUTS))
        raw = raw * self.output_scale
        last_x_dev = features[:, -1, X_DEV].unsqueeze(-1)
        last_x_dev_dot = features[:, -1, X_DEV_DOT].unsqueeze(-1)
        skip = last_x_dev + last_x_dev_dot * self.lateral_skip_time_s
        return torch.stack((raw[..., 0], raw[..., 1] + skip), dim=-1)


def skip_times(velocity_skip: bool) -> np.ndarray:
    """(HORIZON_STEPS,) s: the future steps' times for the constant-velocity skip, zeros without it."""
    times = (np.arange(HORIZON_STEPS) + 1) * DT_S
    return times if velocity_skip else np.zeros(HORIZON_STEPS)
