"""The spread head: how far to trust each predicted step (beyond the paper).

After the trajectory network is trained, its LSTM and point head are frozen and a second dense
layer on the same last hidden state learns, per future step, the log standard deviation of the
longitudinal and lateral position error, by the Gaussian negative log-likelihood of the errors the
frozen network makes on the training windows (each with its true target lane, as the point head
was trained). Frozen, because a joint NLL lets the network buy a lower loss with larger spreads
on hard windows instead of better points there (Seitzer et al., "On the pitfalls of heteroscedastic
uncertainty estimation", 2022): the points stay exactly those of the network without spreads.
With the LSTM fixed the loss is convex in the new layer's weights (a linear model of log sigma),
so the fit is quick and has one optimum.

Then a per-step, per-axis factor on the validation windows (calibrate_scale), by one of two rules:
- "nll" (the default): the factor of the best validation likelihood, c^2 = mean((error / sigma)^2),
  so that the normalised errors have unit variance where the training windows' fit left them;
- "level": the factor that levels the misses of the shares within 1 and 2 sigma. Position errors
  have heavier tails than a Gaussian (most vehicles keep their lane within centimetres, a few
  drift or start a change), so no factor puts both shares where a Gaussian has them; this one
  makes the larger miss smallest, by narrowing the spreads until 1 sigma holds as many points too
  many as 2 sigma holds too few.
"nll" is the default because it errs on the wide side when both shares cannot be met: a sigma too
wide costs a planner some caution, one too narrow puts more true positions outside 2 sigma than
the 4.6 % the planner allows for, the unsafe side. That is where "level" put twin-trained spreads
on real drivers (highD's validation recordings; by how much: docs/MODEL.md, "How sure: the spreads
of dual_lstm/6").
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
import torch

from app.core.contract import DT_S, HORIZON_STEPS
from app.core.kinematics import longitudinal_integration
from app.core.manifest import SPREAD_COLUMNS
from training.models import LOG_SPREAD_RANGE, TrajectoryNet
from training.prepare import NetworkInputs
from training.spread_metrics import SIGMA_MASS

CHUNK = 8192  # windows per frozen-network pass: bounded memory
ONE_SIGMA, TWO_SIGMA = SIGMA_MASS[1], SIGMA_MASS[2]


@dataclass
class SpreadConfig:
    """Settings of the spread head's fit; saved into the manifest."""

    seed: int = 0
    batch_size: int = 4096
    lr: float = 0.01
    max_epochs: int = 40
    patience: int = 3  # epochs without validation improvement before stopping
    weight_decay: float = 1e-4


def frozen_errors(net: TrajectoryNet, inputs: NetworkInputs) -> tuple[np.ndarray, np.ndarray]:
    """What the spread head learns from: (hidden (N, hidden) float32, the last LSTM state of each
    window; errors (N, H, 2) float32 m, true minus predicted position, [..., 0] longitudinal y,
    [..., 1] lateral x), with each window's true target lane."""
    time_s, K = longitudinal_integration(HORIZON_STEPS, DT_S)
    hidden, errors = [], []
    net.eval()
    with torch.no_grad():
        for start in range(0, len(inputs), CHUNK):
            rows = slice(start, start + CHUNK)
            features = torch.from_numpy(inputs.features_for("trajectory", net.normalise.n_features, rows))
            h = net.last_hidden(features)
            out = net.outputs_from_hidden(h, features).numpy().astype(np.float64)
            y_pred = inputs.v0[rows, None] * time_s + out[..., 0] @ K.T
            lon = inputs.y_rel_true[rows] - y_pred
            lat = inputs.x_dev_true[rows] - out[..., 1]
            hidden.append(h.numpy())
            errors.append(np.stack([lon, lat], axis=-1).astype(np.float32))
    return np.concatenate(hidden), np.concatenate(errors)


def gaussian_nll(errors: torch.Tensor, log_sigma: torch.Tensor) -> torch.Tensor:
    """Mean negative log-likelihood (nats per number) of errors under zero-mean Gaussians."""
    return torch.mean(log_sigma + 0.5 * (errors * torch.exp(-log_sigma)) ** 2) + 0.5 * math.log(2 * math.pi)


def _log_sigma(net: TrajectoryNet, hidden: torch.Tensor) -> torch.Tensor:
    """(B, hidden) -> (B, H, 2) the head's log-sigma, bounded as the exported graph bounds it."""
    assert net.spread_head is not None
    return torch.clamp(net.spread_head(hidden).reshape(-1, HORIZON_STEPS, len(SPREAD_COLUMNS)), *LOG_SPREAD_RANGE)


def fit_spread_head(
    net: TrajectoryNet,
    train: tuple[np.ndarray, np.ndarray],
    val: tuple[np.ndarray, np.ndarray],
    config: SpreadConfig,
    log=None,
) -> dict:
    """Adds and trains net's spread head on (hidden, errors) of frozen_errors; returns a summary.

    Starts from the constant spread (weights 0, bias the log RMS error per step and axis) and
    keeps the state of the best validation NLL.
    """
    net.add_spread_head()
    assert net.spread_head is not None
    head = net.spread_head
    torch.manual_seed(config.seed)
    h_train, e_train = (torch.from_numpy(a) for a in train)
    h_val, e_val = (torch.from_numpy(a) for a in val)
    with torch.no_grad():
        head.weight.zero_()
        head.bias.copy_(torch.log(torch.sqrt(torch.mean(e_train.double() ** 2, dim=0)) + 1e-3).float().reshape(-1))
    optimiser = torch.optim.Adam(head.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    rng = np.random.default_rng(config.seed)

    def val_nll() -> float:
        with torch.no_grad():
            return float(gaussian_nll(e_val, _log_sigma(net, h_val)))

    constant_nll = val_nll()
    best = {"val_nll": constant_nll, "epoch": -1, "state": {k: v.clone() for k, v in head.state_dict().items()}}
    epoch = 0
    for epoch in range(config.max_epochs):
        order = torch.from_numpy(rng.permutation(len(h_train)))
        for start in range(0, len(order), config.batch_size):
            idx = order[start : start + config.batch_size]
            optimiser.zero_grad()
            loss = gaussian_nll(e_train[idx], _log_sigma(net, h_train[idx]))
            loss.backward()
            optimiser.step()
        nll = val_nll()
        if log is not None:
            log.write({"network": "spread", "epoch": epoch + 1, "val_nll": nll})
        if nll < best["val_nll"]:
            best = {"val_nll": nll, "epoch": epoch, "state": {k: v.clone() for k, v in head.state_dict().items()}}
        elif epoch - best["epoch"] >= config.patience:
            break
    head.load_state_dict(best["state"])
    return {
        "config": asdict(config),
        "best_epoch": best["epoch"] + 1,
        "epochs_run": epoch + 1,
        "val_nll_per_number": best["val_nll"],
        "val_nll_constant_spread": constant_nll,
    }


def coverage(errors: np.ndarray, sigma: np.ndarray, k: float) -> np.ndarray:
    """Share of |errors| <= k sigma over windows: errors, sigma (N, ...) -> (...)."""
    return np.mean(np.abs(errors) <= k * sigma, axis=0)


CALIBRATION_RULES = {
    "nll": "per step and axis, the factor of the best likelihood: c^2 = mean((error / sigma)^2)",
    "level": "per step and axis, the factor levelling the misses of the shares within 1 and 2 sigma",
}


def _levelling_scale(z: np.ndarray) -> np.ndarray:
    """(H, 2) factors c minimising max(|share |z| <= c - 68.3 %|, |share |z| <= 2c - 95.4 %|) over a
    fine grid, from |z| (N, H, 2), the errors in units of the uncalibrated sigma."""
    grid = np.exp(np.linspace(np.log(0.25), np.log(4.0), 401))
    z_sorted = np.sort(z, axis=0)
    scale = np.empty(z.shape[1:])
    for step in range(z.shape[1]):
        for axis in range(z.shape[2]):
            column = z_sorted[:, step, axis]
            within_1 = np.searchsorted(column, grid, side="right") / len(z)
            within_2 = np.searchsorted(column, 2 * grid, side="right") / len(z)
            worst = np.maximum(np.abs(within_1 - ONE_SIGMA), np.abs(within_2 - TWO_SIGMA))
            scale[step, axis] = grid[int(np.argmin(worst))]
    return scale


def calibrate_scale(net: TrajectoryNet, windows: tuple[np.ndarray, np.ndarray], rule: str = "nll") -> dict:
    """Sets net.spread_scale (H, 2) from (hidden, errors) of calibration windows (validation
    ones unless the caller says otherwise) by `rule` (CALIBRATION_RULES); returns what it chose
    and the calibration windows' worst coverage miss after it."""
    if rule not in CALIBRATION_RULES:
        raise ValueError(f"calibration rule must be one of {sorted(CALIBRATION_RULES)}, got {rule!r}")
    hidden, errors = windows
    with torch.no_grad():
        net.spread_scale.fill_(1.0)
        sigma = net.spreads_from_hidden(torch.from_numpy(hidden)).numpy().astype(np.float64)
    z = np.abs(errors.astype(np.float64)) / sigma  # (N, H, 2)
    scale = np.sqrt(np.mean(z**2, axis=0)) if rule == "nll" else _levelling_scale(z)
    z = z / scale
    miss = np.maximum(np.abs(np.mean(z <= 1, axis=0) - ONE_SIGMA), np.abs(np.mean(z <= 2, axis=0) - TWO_SIGMA))
    with torch.no_grad():
        net.spread_scale.copy_(torch.as_tensor(scale, dtype=torch.float32))
    return {
        "rule": rule,
        "described": CALIBRATION_RULES[rule],
        "on": "the validation vehicles of the training data",
        "windows": int(len(z)),
        "scale": {name: np.round(scale[:, i], 4).tolist() for i, name in enumerate(SPREAD_COLUMNS)},
        "worst_coverage_miss": {name: round(float(miss[:, i].max()), 4) for i, name in enumerate(SPREAD_COLUMNS)},
    }
