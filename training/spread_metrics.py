"""How good the spreads are: NLL, coverage (calibration), reliability, and minADE / minFDE.

Pure numpy, plain dicts of floats and lists for metrics.json. Shapes: N windows, K = 3 modes in
INTENTIONS order, H = HORIZON_STEPS; positions in m, x lateral and y longitudinal.

Two readings of one prediction are scored:
- the most probable mode alone, a Gaussian per axis around its point with its sigma_x, sigma_y:
  what a planner that takes one trajectory uses; its coverage is the share of true positions
  within k sigma;
- the mixture of all modes weighted by their intention probabilities (docs/API.md, "How sure:
  combining modes, probabilities and spreads"): the model's whole distribution; its coverage is
  the share inside the mixture's central interval of the same probability mass as k sigma of a
  Gaussian (68.3 %, 95.4 %), per axis.
"""

from __future__ import annotations

import math

import numpy as np
import torch

from training.metrics import HORIZON_INDEX

LOG_2PI = math.log(2 * math.pi)
SIGMA_MASS = {1: math.erf(1 / math.sqrt(2)), 2: math.erf(2 / math.sqrt(2))}
"""Share of a Gaussian within 1 and 2 standard deviations: 0.6827, 0.9545."""
RELIABILITY_LEVELS: tuple[float, ...] = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.683, 0.7, 0.8, 0.9, 0.954, 0.99)
"""Nominal central-interval masses of the reliability curves."""


def ndtr(z: np.ndarray) -> np.ndarray:
    """The standard normal CDF, elementwise (torch's, in float64: numpy has no erf)."""
    return torch.special.ndtr(torch.from_numpy(np.asarray(z, dtype=np.float64))).numpy()


def _at_horizons(values: np.ndarray) -> list[float]:
    """(H,) or (..., H) per step -> its values at 1..5 s as a list."""
    return np.asarray(values)[..., list(HORIZON_INDEX)].tolist()


def gaussian_nll_2d(err_x: np.ndarray, err_y: np.ndarray, sigma_x: np.ndarray, sigma_y: np.ndarray) -> np.ndarray:
    """-log density (m^-2) of errors under independent zero-mean Gaussians, elementwise."""
    return LOG_2PI + np.log(sigma_x) + np.log(sigma_y) + 0.5 * ((err_x / sigma_x) ** 2 + (err_y / sigma_y) ** 2)


def mixture_nll(
    probabilities: np.ndarray,
    mode_x: np.ndarray,
    mode_y: np.ndarray,
    sigma_x: np.ndarray,
    sigma_y: np.ndarray,
    true_x: np.ndarray,
    true_y: np.ndarray,
) -> np.ndarray:
    """(N, H) -log density (m^-2) of the true positions under the mixture of the K modes.

    probabilities (N, K); mode_*, sigma_* (N, K, H); true_* (N, H). Log-sum-exp over the modes,
    so that a mode far from the truth does not underflow to 0 and a lone good mode still counts.
    """
    with np.errstate(divide="ignore"):  # a mode of probability 0 adds nothing: log 0 = -inf
        log_p = np.log(probabilities)
    log_components = log_p[..., None] - gaussian_nll_2d(
        true_x[:, None] - mode_x, true_y[:, None] - mode_y, sigma_x, sigma_y
    )
    top = log_components.max(axis=1)
    return -(top + np.log(np.exp(log_components - top[:, None]).sum(axis=1)))


def fitted_spread(err_x: np.ndarray, err_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sigma_x (H,), sigma_y (H,)) m: the maximum-likelihood zero-mean Gaussian of a baseline's
    errors (N, H) per step, i.e. their RMS: how constant velocity gets a spread to be scored by."""
    return np.sqrt(np.mean(err_x**2, axis=0)), np.sqrt(np.mean(err_y**2, axis=0))


def mixture_cdf(probabilities: np.ndarray, means: np.ndarray, sigmas: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(N, H) the mixture's marginal CDF at the truth, for one axis: sum_k p_k Phi((t - m_k) / s_k)."""
    return np.einsum("nk,nkh->nh", probabilities, ndtr((truth[:, None] - means) / sigmas))


def central_coverage(pit: np.ndarray, mass: float) -> np.ndarray:
    """(H,) share of windows whose truth lies in the central interval holding `mass`, from the
    probability integral transform pit (N, H) (a CDF at the truth)."""
    return np.mean(np.abs(pit - 0.5) <= mass / 2, axis=0)


def spread_report(
    probabilities: np.ndarray,
    mode_x: np.ndarray,
    mode_y: np.ndarray,
    sigma_x: np.ndarray,
    sigma_y: np.ndarray,
    true_x: np.ndarray,
    true_y: np.ndarray,
    baseline: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
) -> dict:
    """Everything the spreads are judged by, at 1..5 s.

    baseline: (pred_x, pred_y, sigma_x (H,), sigma_y (H,)) constant velocity's points (N, H) and
    its spread fitted per step on the training split (fitted_spread).
    Returns {"nll": {"model_mixture", "constant_velocity"}, "coverage": {"best_mode", "mixture"}
    per axis and k, "reliability" (levels and per axis per horizon the observed share),
    "sigma_median_m" of the best mode per axis}.
    """
    rows = np.arange(len(probabilities))
    best = probabilities.argmax(axis=1)
    err_x = true_x - mode_x[rows, best]
    err_y = true_y - mode_y[rows, best]
    bx, by = sigma_x[rows, best], sigma_y[rows, best]
    cv_x, cv_y, cv_sx, cv_sy = baseline
    model_nll = mixture_nll(probabilities, mode_x, mode_y, sigma_x, sigma_y, true_x, true_y)
    cv_nll = gaussian_nll_2d(true_x - cv_x, true_y - cv_y, cv_sx[None], cv_sy[None])
    pit = {
        "x": mixture_cdf(probabilities, mode_x, sigma_x, true_x),
        "y": mixture_cdf(probabilities, mode_y, sigma_y, true_y),
    }
    best_pit = {"x": ndtr(err_x / bx), "y": ndtr(err_y / by)}
    axes = {"x": "lateral", "y": "longitudinal"}
    return {
        "nll": {
            "unit": "nats, -log of the 2-D density in m^-2, mean over windows",
            "model_mixture": _at_horizons(model_nll.mean(axis=0)),
            "constant_velocity": _at_horizons(cv_nll.mean(axis=0)),
            "constant_velocity_sigma_m": {"x": _at_horizons(cv_sx), "y": _at_horizons(cv_sy)},
        },
        "coverage": {
            reading: {
                f"{axis}_{k}sigma": _at_horizons(central_coverage(values[axis], SIGMA_MASS[k]))
                for axis in axes
                for k in (1, 2)
            }
            for reading, values in (("best_mode", best_pit), ("mixture", pit))
        },
        "reliability": {
            "levels": list(RELIABILITY_LEVELS),
            **{
                reading: {
                    axis: [_at_horizons(central_coverage(values[axis], level)) for level in RELIABILITY_LEVELS]
                    for axis in axes
                }
                for reading, values in (("best_mode", best_pit), ("mixture", pit))
            },
        },
        "sigma_median_m": {"x": _at_horizons(np.median(bx, axis=0)), "y": _at_horizons(np.median(by, axis=0))},
    }


def displacement_report(probabilities, mode_x, mode_y, true_x, true_y) -> dict:
    """minADE / minFDE over the K modes beside the most probable mode's ADE / FDE, m.

    ADE: mean over the 50 steps of the Euclidean error; FDE: the error at 5 s; min over modes per
    window, then the mean over windows (the convention of the multi-modal prediction literature).
    """
    dist = np.hypot(mode_x - true_x[:, None], mode_y - true_y[:, None])  # (N, K, H)
    rows = np.arange(len(probabilities))
    best = probabilities.argmax(axis=1)
    return {
        "min_ade_m": float(dist.mean(axis=2).min(axis=1).mean()),
        "min_fde_m": float(dist[..., -1].min(axis=1).mean()),
        "best_mode_ade_m": float(dist[rows, best].mean()),
        "best_mode_fde_m": float(dist[rows, best, -1].mean()),
        "modes": int(mode_x.shape[1]),
    }
