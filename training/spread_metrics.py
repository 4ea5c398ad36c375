"""How good the spreads are: NLL, coverage (calibration), reliability, and minADE / minFDE.

Pure numpy, plain dicts of floats and lists for metrics.json. Shapes: N windows, K = 3 modes in
INTENTIONS order, H = HORIZON_STEPS; positions in m, x lateral and y longitudinal.

Two readings of one prediction are scored:
- the most probable mode alone, a distribution per axis around its point with its sigma_x,
  sigma_y: what a planner that takes one trajectory uses; its coverage is the share of true
  positions within its central intervals of the masses a Gaussian holds within 1 and 2 sigma
  (68.3 %, 95.4 %): within k sigma for a Gaussian;
- the mixture of all modes weighted by their intention probabilities (docs/API.md, "How sure:
  combining modes, probabilities and spreads"): the model's whole distribution; its coverage is
  the share inside the mixture's central interval of the same masses, per axis.

The distribution per mode, step and axis is the manifest's (app.core.manifest.Spread): a Gaussian
with standard deviation sigma, or, for a model calibrated as "student_t", a Student-t with that
step's and axis' degrees of freedom nu and scale sigma. Each mode's 2-D density is the product of
the two axes' 1-D densities: the axes have tails of their own (a lane change stretches the
lateral one, braking the longitudinal one), which a bivariate t, one nu for both, cannot say.
No scipy: the t's CDF is tabulated once per nu by quadrature of its closed-form density.
"""

from __future__ import annotations

import math
from functools import lru_cache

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


Dof = tuple[np.ndarray, np.ndarray]
"""Degrees of freedom of a Student-t reading, (nu_x, nu_y), each (H,) per step; None: Gaussian."""

_LGAMMA = np.vectorize(math.lgamma, otypes=[float])
# The t's CDF table: u = asinh(z) on a uniform grid, so that steps are fine near 0 and the tail
# reaches z = 1e8 (mass beyond it under 1e-11 for nu >= 1.5). Trapezoids in u are accurate to
# about 1e-7 here, as the integrand's derivative vanishes at both ends.
_TABLE_U = np.linspace(0.0, math.asinh(1e8), 8193)


def log_t_density(z: np.ndarray, dof: np.ndarray | float) -> np.ndarray:
    """log density of the standard Student-t (location 0, scale 1) with dof degrees of freedom,
    elementwise with broadcasting; dof = inf is the standard normal."""
    z = np.asarray(z, dtype=np.float64)
    dof = np.asarray(dof, dtype=np.float64)
    finite = np.isfinite(dof)
    nu = np.where(finite, dof, 1.0)
    constant = np.where(finite, _LGAMMA((nu + 1) / 2) - _LGAMMA(nu / 2) - 0.5 * np.log(nu * math.pi), -0.5 * LOG_2PI)
    return constant + np.where(finite, -(nu + 1) / 2 * np.log1p(z**2 / nu), -0.5 * z**2)


@lru_cache(maxsize=1024)
def _t_cdf_table(dof: float) -> np.ndarray:
    """The t's CDF at z = sinh(_TABLE_U) (z >= 0), by cumulative trapezoids of its density in u."""
    integrand = np.exp(log_t_density(np.sinh(_TABLE_U), dof)) * np.cosh(_TABLE_U)
    steps = 0.5 * (integrand[1:] + integrand[:-1]) * np.diff(_TABLE_U)
    return 0.5 + np.concatenate([[0.0], np.cumsum(steps)])


def t_cdf(z: np.ndarray, dof: np.ndarray | float) -> np.ndarray:
    """The standard Student-t's CDF, elementwise with broadcasting; dof = inf is the normal's.
    One table per distinct dof (a model has at most 2 x H of them)."""
    z = np.asarray(z, dtype=np.float64)
    dof = np.broadcast_to(np.asarray(dof, dtype=np.float64), z.shape)
    out = np.empty(z.shape)
    for value in np.unique(dof):
        where = dof == value
        chosen = z[where]
        if np.isinf(value):
            out[where] = ndtr(chosen)
            continue
        upper = np.interp(np.arcsinh(np.abs(chosen)), _TABLE_U, _t_cdf_table(float(value)))
        out[where] = np.where(chosen >= 0, upper, 1.0 - upper)
    return out


def t_ppf(p: float, dof: np.ndarray | float) -> np.ndarray:
    """The standard Student-t's quantile of probability p (0 < p < 1) for each dof (inf: the
    normal's): the CDF table inverted, then two Newton steps on it with the exact density."""
    dof = np.asarray(dof, dtype=np.float64)
    upper = abs(p - 0.5) + 0.5
    out = np.empty(dof.shape)
    for index, value in np.ndenumerate(dof):
        if np.isinf(value):
            out[index] = torch.special.ndtri(torch.tensor(upper, dtype=torch.float64)).item()
            continue
        table = _t_cdf_table(float(value))
        z = math.sinh(float(np.interp(upper, table, _TABLE_U)))
        for _ in range(2):
            cdf = float(np.interp(math.asinh(z), _TABLE_U, table))
            z -= (cdf - upper) / math.exp(float(log_t_density(z, value)))
        out[index] = z
    return np.sign(p - 0.5) * out


def interval_half_width(mass: float, dof: np.ndarray | float) -> np.ndarray:
    """Half-width, in units of sigma (the t's scale), of the central interval holding `mass`:
    t_nu.ppf((1 + mass) / 2); 1 and 2 for a Gaussian at 68.3 % and 95.4 %."""
    return t_ppf((1 + mass) / 2, dof)


def _at_horizons(values: np.ndarray) -> list[float]:
    """(H,) or (..., H) per step -> its values at 1..5 s as a list."""
    return np.asarray(values)[..., list(HORIZON_INDEX)].tolist()


def gaussian_nll_2d(err_x: np.ndarray, err_y: np.ndarray, sigma_x: np.ndarray, sigma_y: np.ndarray) -> np.ndarray:
    """-log density (m^-2) of errors under independent zero-mean Gaussians, elementwise."""
    return LOG_2PI + np.log(sigma_x) + np.log(sigma_y) + 0.5 * ((err_x / sigma_x) ** 2 + (err_y / sigma_y) ** 2)


def student_t_nll_2d(
    err_x: np.ndarray, err_y: np.ndarray, sigma_x: np.ndarray, sigma_y: np.ndarray, dof: Dof
) -> np.ndarray:
    """-log density (m^-2) of errors under independent zero-mean Student-t's of scales sigma_*
    and degrees of freedom dof = (nu_x, nu_y) (H,) per step, elementwise over (..., H)."""
    nu_x, nu_y = dof
    return (
        np.log(sigma_x) + np.log(sigma_y) - log_t_density(err_x / sigma_x, nu_x) - log_t_density(err_y / sigma_y, nu_y)
    )


def mixture_nll(
    probabilities: np.ndarray,
    mode_x: np.ndarray,
    mode_y: np.ndarray,
    sigma_x: np.ndarray,
    sigma_y: np.ndarray,
    true_x: np.ndarray,
    true_y: np.ndarray,
    dof: Dof | None = None,
) -> np.ndarray:
    """(N, H) -log density (m^-2) of the true positions under the mixture of the K modes.

    probabilities (N, K); mode_*, sigma_* (N, K, H); true_* (N, H); dof: each mode a Student-t
    per axis with these (nu_x, nu_y) (H,), None: a Gaussian. Log-sum-exp over the modes, so that
    a mode far from the truth does not underflow to 0 and a lone good mode still counts.
    """
    with np.errstate(divide="ignore"):  # a mode of probability 0 adds nothing: log 0 = -inf
        log_p = np.log(probabilities)
    err_x, err_y = true_x[:, None] - mode_x, true_y[:, None] - mode_y
    component_nll = (
        gaussian_nll_2d(err_x, err_y, sigma_x, sigma_y)
        if dof is None
        else student_t_nll_2d(err_x, err_y, sigma_x, sigma_y, dof)
    )
    log_components = log_p[..., None] - component_nll
    top = log_components.max(axis=1)
    return -(top + np.log(np.exp(log_components - top[:, None]).sum(axis=1)))


def fitted_spread(err_x: np.ndarray, err_y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sigma_x (H,), sigma_y (H,)) m: the maximum-likelihood zero-mean Gaussian of a baseline's
    errors (N, H) per step, i.e. their RMS: how constant velocity gets a spread to be scored by."""
    return np.sqrt(np.mean(err_x**2, axis=0)), np.sqrt(np.mean(err_y**2, axis=0))


def mixture_cdf(
    probabilities: np.ndarray,
    means: np.ndarray,
    sigmas: np.ndarray,
    truth: np.ndarray,
    dof: np.ndarray | None = None,
) -> np.ndarray:
    """(N, H) the mixture's marginal CDF at the truth, for one axis: sum_k p_k F((t - m_k) / s_k),
    F the normal's CDF, or the Student-t's with dof (H,) per step."""
    z = (truth[:, None] - means) / sigmas
    return np.einsum("nk,nkh->nh", probabilities, ndtr(z) if dof is None else t_cdf(z, dof))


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
    dof: Dof | None = None,
) -> dict:
    """Everything the spreads are judged by, at 1..5 s.

    baseline: (pred_x, pred_y, sigma_x (H,), sigma_y (H,)) constant velocity's points (N, H) and
    its spread fitted per step on the training split (fitted_spread); a Gaussian, whatever the model's.
    dof: the model's Student-t degrees of freedom (nu_x, nu_y) (H,) per step (Spread.dof), None
    for a Gaussian model.
    Returns {"distribution" (its name, and for a t nu and the intervals' half-widths in sigma at
    1..5 s), "nll": {"model_mixture", "constant_velocity"}, "coverage": {"best_mode", "mixture"}
    per axis and k (the central intervals of the masses a Gaussian holds within k = 1, 2 sigma),
    "reliability" (levels and per axis per horizon the observed share), "sigma_median_m" of the
    best mode per axis}.
    """
    rows = np.arange(len(probabilities))
    best = probabilities.argmax(axis=1)
    err_x = true_x - mode_x[rows, best]
    err_y = true_y - mode_y[rows, best]
    bx, by = sigma_x[rows, best], sigma_y[rows, best]
    cv_x, cv_y, cv_sx, cv_sy = baseline
    model_nll = mixture_nll(probabilities, mode_x, mode_y, sigma_x, sigma_y, true_x, true_y, dof)
    cv_nll = gaussian_nll_2d(true_x - cv_x, true_y - cv_y, cv_sx[None], cv_sy[None])
    nu = {"x": None, "y": None} if dof is None else {"x": np.asarray(dof[0]), "y": np.asarray(dof[1])}
    pit = {
        "x": mixture_cdf(probabilities, mode_x, sigma_x, true_x, nu["x"]),
        "y": mixture_cdf(probabilities, mode_y, sigma_y, true_y, nu["y"]),
    }
    best_pit = {
        axis: ndtr(err / sigma) if nu[axis] is None else t_cdf(err / sigma, nu[axis])
        for axis, err, sigma in (("x", err_x, bx), ("y", err_y, by))
    }
    axes = {"x": "lateral", "y": "longitudinal"}
    return {
        "distribution": _distribution(nu),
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


def _distribution(nu: dict) -> dict:
    """The "distribution" part of spread_report: which one, and for a t how to read its sigma."""
    if nu["x"] is None:
        return {"name": "gaussian"}
    return {
        "name": "student_t",
        "dof": {axis: _at_horizons(values) for axis, values in nu.items()},
        "half_width_sigma": {
            axis: {f"{k}sigma": _at_horizons(interval_half_width(mass, values)) for k, mass in SIGMA_MASS.items()}
            for axis, values in nu.items()
        },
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
