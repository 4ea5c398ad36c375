"""The spread head (training.spread) and the spread metrics (training.spread_metrics)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from app.core.contract import HORIZON_STEPS
from app.core.manifest import load_manifest
from training import spread_metrics
from training.export import load_pytorch_networks
from training.models import TrajectoryNet, WithSpreads
from training.spread import SpreadConfig, calibrate_scale, coverage, fit_spread_head

HIDDEN = 128


def _net(seed: int = 0) -> TrajectoryNet:
    torch.manual_seed(seed)
    return TrajectoryNet(np.zeros(8), np.ones(8), np.ones(2)).eval()


def _heteroscedastic(n: int, seed: int) -> tuple[tuple[np.ndarray, np.ndarray], np.ndarray]:
    """(hidden (n, 128), errors (n, H, 2)) whose true sigma is exp(0.8 * hidden[:, 0]) * growing
    with the horizon, and that true sigma (n, H, 2)."""
    rng = np.random.default_rng(seed)
    hidden = rng.uniform(-1, 1, (n, HIDDEN)).astype(np.float32)
    steps = np.arange(1, HORIZON_STEPS + 1) / 10
    sigma = np.exp(0.8 * hidden[:, :1, None]) * np.stack([0.5 * steps, 0.1 * steps], axis=-1)[None]
    errors = (sigma * rng.standard_normal(sigma.shape)).astype(np.float32)
    return (hidden, errors), sigma


def test_the_head_learns_each_windows_spread_and_beats_a_constant_one():
    train, _ = _heteroscedastic(20000, seed=1)
    val, true_sigma = _heteroscedastic(5000, seed=2)
    net = _net()
    summary = fit_spread_head(net, train, val, SpreadConfig(max_epochs=30))
    assert summary["val_nll_per_number"] < summary["val_nll_constant_spread"] - 0.05
    with torch.no_grad():
        sigma = net.spreads_from_hidden(torch.from_numpy(val[0])).numpy()
    ratio = sigma / true_sigma
    assert np.median(np.abs(np.log(ratio))) < 0.1  # each window's own sigma, within ~10 %
    # Gaussian errors and the right sigma: a Gaussian's shares within 1 and 2 sigma
    assert coverage(val[1], sigma, 1).mean() == pytest.approx(0.683, abs=0.02)
    assert coverage(val[1], sigma, 2).mean() == pytest.approx(0.954, abs=0.01)


def test_the_head_leaves_the_points_alone():
    net = _net()
    features = torch.randn(4, 50, 8)
    before = net(features).detach().clone()
    train, _ = _heteroscedastic(2000, seed=3)
    fit_spread_head(net, train, train, SpreadConfig(max_epochs=2))
    outputs, spreads = net.forward_with_spreads(features)
    torch.testing.assert_close(outputs, before)
    torch.testing.assert_close(net(features), before)
    assert spreads.shape == (4, HORIZON_STEPS, 2) and bool((spreads > 0).all())


def test_calibration_on_heavy_tails_levels_the_two_misses():
    """Student-t errors (3 degrees of freedom) with a Gaussian's maximum-likelihood sigma cover
    too much at 1 sigma and too little at 2: the chosen factor makes the two misses level."""
    rng = np.random.default_rng(4)
    n = 40000
    hidden = rng.uniform(-1, 1, (n, HIDDEN)).astype(np.float32)
    errors = rng.standard_t(3, (n, HORIZON_STEPS, 2)).astype(np.float32)
    net = _net()
    net.add_spread_head()
    with torch.no_grad():
        net.spread_head.weight.zero_()
        net.spread_head.bias.fill_(math.log(math.sqrt(3.0)))  # the t(3)'s standard deviation
    sigma = np.sqrt(3.0)
    before_1, before_2 = coverage(errors, sigma, 1).mean(), coverage(errors, sigma, 2).mean()
    assert before_1 > 0.75 and before_2 < 0.96  # the heavy tails
    report = calibrate_scale(net, (hidden, errors), rule="level")
    with torch.no_grad():
        calibrated = net.spreads_from_hidden(torch.from_numpy(hidden)).numpy()
    miss_1 = np.abs(coverage(errors, calibrated, 1) - 0.6827)
    miss_2 = np.abs(coverage(errors, calibrated, 2) - 0.9545)
    worst = np.maximum(miss_1, miss_2)
    assert worst.max() < max(abs(before_1 - 0.6827), abs(before_2 - 0.9545))
    assert np.abs(miss_1 - miss_2).max() < 0.01  # level, to the grid's resolution
    assert report["worst_coverage_miss"]["sigma_x"] == pytest.approx(float(worst[:, 1].max()), abs=1e-3)


def test_likelihood_calibration_gives_unit_variance_and_undoes_a_misscaled_head():
    """Gaussian errors, a head whose sigma is 3x too small: the "nll" factor is 3 per step."""
    rng = np.random.default_rng(7)
    n = 20000
    hidden = rng.uniform(-1, 1, (n, HIDDEN)).astype(np.float32)
    errors = (0.6 * rng.standard_normal((n, HORIZON_STEPS, 2))).astype(np.float32)
    net = _net()
    net.add_spread_head()
    with torch.no_grad():
        net.spread_head.weight.zero_()
        net.spread_head.bias.fill_(math.log(0.2))
    report = calibrate_scale(net, (hidden, errors))
    assert report["rule"] == "nll"
    np.testing.assert_allclose(net.spread_scale.numpy(), 3.0, rtol=0.03)
    assert max(report["worst_coverage_miss"].values()) < 0.02  # Gaussian errors: both shares right
    with pytest.raises(ValueError, match="calibration rule"):
        calibrate_scale(net, (hidden, errors), rule="median")


def test_a_spread_model_exports_with_parity_and_reloads(untrained_spread_model):
    model_dir, _, trajectory_net = untrained_spread_model
    manifest = load_manifest(model_dir)
    assert manifest.has_spread and manifest.parity.max_abs_diff["trajectory"] <= 1e-4
    reloaded = load_pytorch_networks(model_dir)["trajectory"]
    assert reloaded.has_spread
    features = torch.randn(3, 50, 8) * 2
    for a, b in zip(WithSpreads(reloaded)(features), WithSpreads(trajectory_net)(features), strict=True):
        torch.testing.assert_close(a, b)


def test_export_refuses_a_spread_graph_that_disagrees(tmp_path, monkeypatch):
    """Parity covers the second output too: a graph whose spreads differ is never written."""
    from tests.conftest import export_untrained_model
    from training import export

    real = export.parity_error

    def spreads_off(module, path, inputs, input_name):
        worst = real(module, path, inputs, input_name)
        return worst + (1.0 if isinstance(module, WithSpreads) else 0.0)

    monkeypatch.setattr(export, "parity_error", spreads_off)
    with pytest.raises(export.ExportError, match="trajectory"):
        export_untrained_model(tmp_path / "m" / "1", spread=True)
    assert not (tmp_path / "m" / "1").exists()


# spread_metrics -------------------------------------------------------------------------------


def test_mixture_nll_of_one_certain_mode_is_that_gaussians():
    rng = np.random.default_rng(5)
    n, h = 200, HORIZON_STEPS
    mode_x, mode_y = rng.normal(size=(n, 3, h)), rng.normal(size=(n, 3, h))
    sx, sy = rng.uniform(0.5, 2, (n, 3, h)), rng.uniform(0.5, 2, (n, 3, h))
    tx, ty = rng.normal(size=(n, h)), rng.normal(size=(n, h))
    p = np.tile([1.0, 0.0, 0.0], (n, 1))
    got = spread_metrics.mixture_nll(p, mode_x, mode_y, sx, sy, tx, ty)
    want = (
        np.log(2 * np.pi * sx[:, 0] * sy[:, 0])
        + 0.5 * ((tx - mode_x[:, 0]) / sx[:, 0]) ** 2
        + 0.5 * ((ty - mode_y[:, 0]) / sy[:, 0]) ** 2
    )
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # two equal modes of weight 1/2 are the same density
    twice = spread_metrics.mixture_nll(
        np.tile([0.5, 0.5, 0.0], (n, 1)),
        np.repeat(mode_x[:, :1], 3, 1),
        np.repeat(mode_y[:, :1], 3, 1),
        np.repeat(sx[:, :1], 3, 1),
        np.repeat(sy[:, :1], 3, 1),
        tx,
        ty,
    )
    np.testing.assert_allclose(twice, want, rtol=1e-9)


def test_report_of_calibrated_gaussians_and_of_a_bimodal_truth():
    """Truth drawn from the model's own mixture: both readings of coverage near nominal for the
    mixture; the most probable mode alone undercovers when the other mode is often taken."""
    rng = np.random.default_rng(6)
    n, h = 20000, HORIZON_STEPS
    p = np.tile([0.7, 0.3, 0.0], (n, 1))
    mode_x = np.zeros((n, 3, h))
    mode_x[:, 1] = -3.5
    mode_y = np.zeros((n, 3, h))
    sx = np.full((n, 3, h), 0.3)
    sy = np.full((n, 3, h), 1.0)
    taken = rng.random(n) < 0.3
    tx = np.where(taken[:, None], -3.5, 0.0) + 0.3 * rng.standard_normal((n, h))
    ty = rng.standard_normal((n, h))
    cv = (np.zeros((n, h)), np.zeros((n, h)), *spread_metrics.fitted_spread(tx, ty))
    report = spread_metrics.spread_report(p, mode_x, mode_y, sx, sy, tx, ty, cv)
    mixture = report["coverage"]["mixture"]
    for key in ("x_1sigma", "y_1sigma"):
        assert np.allclose(mixture[key], 0.683, atol=0.02)
    assert np.allclose(mixture["x_2sigma"], 0.954, atol=0.01)
    assert max(report["coverage"]["best_mode"]["x_1sigma"]) < 0.55  # 30 % of truths are in the other lane
    assert all(m < c for m, c in zip(report["nll"]["model_mixture"], report["nll"]["constant_velocity"], strict=True))
    levels = report["reliability"]["levels"]
    assert len(report["reliability"]["mixture"]["y"]) == len(levels)


def test_displacement_takes_the_best_mode_per_window():
    n, h = 2, HORIZON_STEPS
    truth_x, truth_y = np.zeros((n, h)), np.zeros((n, h))
    mode_x = np.stack([np.full((3, h), 1.0), np.full((3, h), 2.0)])  # every mode 1 m or 2 m off in x
    mode_x[0, 2] = 0.0  # window 0's third mode is exact
    mode_y = np.zeros((n, 3, h))
    p = np.array([[0.6, 0.3, 0.1], [0.2, 0.7, 0.1]])
    report = spread_metrics.displacement_report(p, mode_x, mode_y, truth_x, truth_y)
    assert report["min_ade_m"] == pytest.approx((0.0 + 2.0) / 2)
    assert report["best_mode_ade_m"] == pytest.approx((1.0 + 2.0) / 2)
    assert report["min_fde_m"] == pytest.approx(1.0)
