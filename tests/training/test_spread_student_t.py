"""The Student-t reading of the spreads: its numpy t functions, the "student_t" calibration rule
(training.spread), its manifest (app.core.manifest.Spread), its evaluation (training.spread_metrics)
and its report (training.report)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest
import torch

from app.core.contract import HORIZON_STEPS
from app.core.manifest import ManifestError, Spread, load_manifest, parse_manifest
from training import spread_metrics
from training.models import TrajectoryNet
from training.report import _spread_lines
from training.spread import DOF_BOUNDS, calibrate_scale, fit_student_t
from training.spread_metrics import SIGMA_MASS, interval_half_width, log_t_density, t_cdf, t_ppf

ROOT = Path(__file__).resolve().parents[2]
HIDDEN = 128
ONE, TWO = SIGMA_MASS[1], SIGMA_MASS[2]


# The t functions, against closed forms ---------------------------------------------------------

Z = np.array([-40.0, -3.0, -1.0, -0.3, 0.0, 0.2, 1.0, 2.5, 7.0, 1e4])


def _cdf_nu4(z: np.ndarray) -> np.ndarray:
    """The closed form for 4 degrees of freedom: 1/2 + (3/4) s (1 - s^2 / 3), s = z / sqrt(4 + z^2)."""
    s = z / np.sqrt(4 + z**2)
    return 0.5 + 0.75 * s * (1 - s**2 / 3)


@pytest.mark.parametrize(
    "dof, closed_form",
    [
        (1.0, lambda z: 0.5 + np.arctan(z) / np.pi),  # Cauchy
        (2.0, lambda z: 0.5 + z / (2 * np.sqrt(2 + z**2))),
        (4.0, _cdf_nu4),
        (math.inf, lambda z: 0.5 * (1 + np.vectorize(math.erf)(z / math.sqrt(2)))),
    ],
)
def test_the_t_cdf_and_quantiles_match_closed_forms(dof, closed_form):
    np.testing.assert_allclose(t_cdf(Z, dof), closed_form(Z), atol=1e-6)
    for p in (0.05, 0.3, 0.8413, 0.97725, 0.995):
        z = float(t_ppf(p, dof))
        assert closed_form(np.array(z)) == pytest.approx(p, abs=1e-6), p


def test_the_t_density_integrates_to_one_and_is_the_normals_at_infinity():
    z = np.linspace(-2000, 2000, 2_000_001)
    for dof in (1.5, 3.0, 30.0):
        mass = np.trapezoid(np.exp(log_t_density(z, dof)), z)
        assert mass == pytest.approx(1 - 2 * (1 - float(t_cdf(np.array(2000.0), dof))), abs=1e-6)
    np.testing.assert_allclose(log_t_density(Z[1:-1], math.inf), -0.5 * Z[1:-1] ** 2 - 0.5 * math.log(2 * math.pi))
    # per-step dof broadcast over the last axis, as the evaluation uses them
    per_step = t_cdf(np.ones((3, 2)), np.array([2.0, math.inf]))
    np.testing.assert_allclose(per_step[:, 0], 0.5 + 1 / (2 * math.sqrt(3)), atol=1e-6)
    np.testing.assert_allclose(per_step[:, 1], 0.5 * (1 + math.erf(1 / math.sqrt(2))), atol=1e-12)


def test_the_half_widths_are_a_gaussians_1_and_2_at_infinity_and_wider_for_heavier_tails():
    assert float(interval_half_width(ONE, math.inf)) == pytest.approx(1.0, abs=1e-9)
    assert float(interval_half_width(TWO, math.inf)) == pytest.approx(2.0, abs=1e-9)
    widths = interval_half_width(TWO, np.array([2.0, 4.0, 30.0])) / interval_half_width(ONE, np.array([2.0, 4.0, 30.0]))
    assert np.all(np.diff(widths) < 0) and widths[-1] > 2.0


def test_scipy_agrees_where_it_is_installed():
    stats = pytest.importorskip("scipy.stats")
    z = np.linspace(-30, 30, 601)
    for dof in (1.5, 2.7, 5.3, 60.0):
        np.testing.assert_allclose(t_cdf(z, dof), stats.t.cdf(z, dof), atol=1e-6)
        np.testing.assert_allclose(log_t_density(z, dof), stats.t.logpdf(z, dof), atol=1e-10)
        np.testing.assert_allclose(t_ppf(0.8413, dof), stats.t.ppf(0.8413, dof), rtol=1e-4)


# Calibration -----------------------------------------------------------------------------------


def _constant_head_net(sigma: float) -> TrajectoryNet:
    """A spread net whose head says sigma for every window, step and axis."""
    torch.manual_seed(0)
    net = TrajectoryNet(np.zeros(8), np.ones(8), np.ones(2)).eval()
    net.add_spread_head()
    with torch.no_grad():
        net.spread_head.weight.zero_()
        net.spread_head.bias.fill_(math.log(sigma))
    return net


def test_calibration_recovers_the_degrees_of_freedom_and_the_scale_of_t_errors():
    """Errors 0.6 t(4) across the road and 0.6 t(2.5) along it, a head that says 0.3: those nu
    per axis and the factor 2 at every step."""
    rng = np.random.default_rng(11)
    n = 40000
    hidden = rng.uniform(-1, 1, (n, HIDDEN)).astype(np.float32)
    errors = 0.6 * np.stack([rng.standard_t(2.5, (n, HORIZON_STEPS)), rng.standard_t(4.0, (n, HORIZON_STEPS))], -1)
    net = _constant_head_net(0.3)
    report = calibrate_scale(net, (hidden, errors.astype(np.float32)), rule="student_t")  # columns (y, x)
    assert report["rule"] == "student_t" and report["distribution"] == "student_t"
    for key, true_dof in (("dof_x", 4.0), ("dof_y", 2.5)):
        dof = np.array(report[key])
        assert dof.shape == (HORIZON_STEPS,) and np.all(np.abs(dof - true_dof) < 0.15 * true_dof), (key, dof)
        assert abs(np.median(dof) - true_dof) < 0.06 * true_dof, key
    np.testing.assert_allclose(net.spread_scale.numpy(), 2.0, rtol=0.03)
    assert max(report["worst_coverage_miss"].values()) < 0.01


def test_calibration_of_gaussian_errors_gives_a_large_nu():
    rng = np.random.default_rng(12)
    n = 40000
    hidden = rng.uniform(-1, 1, (n, HIDDEN)).astype(np.float32)
    errors = (0.5 * rng.standard_normal((n, HORIZON_STEPS, 2))).astype(np.float32)
    net = _constant_head_net(0.5)
    report = calibrate_scale(net, (hidden, errors), rule="student_t")
    for key in ("dof_x", "dof_y"):
        assert min(report[key]) >= 15 and max(report[key]) <= DOF_BOUNDS[1], report[key]
    np.testing.assert_allclose(net.spread_scale.numpy(), 1.0, rtol=0.03)


def test_the_fitted_intervals_hold_on_fresh_samples_where_a_gaussians_do_not():
    """Fitted on one sample of t(3) errors, the t's 68.3 % and 95.4 % intervals hold within a
    point on a fresh one; the best-likelihood Gaussian on the same errors misses by more."""
    rng = np.random.default_rng(13)
    n = 100_000  # per step and axis: both samples' noise well inside the point, over 100 of them
    fit = np.abs(rng.standard_t(3.0, (n, HORIZON_STEPS, 2)))
    fresh = np.abs(rng.standard_t(3.0, (n, HORIZON_STEPS, 2)))
    dof, scale = fit_student_t(fit)
    within_1 = np.mean(fresh <= scale * interval_half_width(ONE, dof), axis=0)
    within_2 = np.mean(fresh <= scale * interval_half_width(TWO, dof), axis=0)
    assert np.abs(within_1 - ONE).max() < 0.01 and np.abs(within_2 - TWO).max() < 0.01
    gaussian = np.sqrt(np.mean(fit**2, axis=0))  # the "nll" rule's factor
    assert np.mean(fresh <= gaussian, axis=0).min() > ONE + 0.05  # heavy tails: 1 sigma holds too much


def test_tails_beyond_the_bound_split_the_miss():
    """Errors far heavier than a t of 1.5 degrees (mostly tiny, a few huge): nu at its bound, the
    68.3 % interval too wide and the 95.4 % one too narrow by the same log factor."""
    rng = np.random.default_rng(14)
    n = 40000
    z = np.abs(
        np.where(rng.random((n, HORIZON_STEPS, 2)) < 0.9, 0.05, 3.0) * rng.standard_normal((n, HORIZON_STEPS, 2))
    )
    dof, scale = fit_student_t(z)
    assert np.all(dof == DOF_BOUNDS[0])
    q1, q2 = np.quantile(z, ONE, axis=0), np.quantile(z, TWO, axis=0)
    wide = scale * interval_half_width(ONE, dof) / q1
    narrow = q2 / (scale * interval_half_width(TWO, dof))
    assert np.all(wide > 1) and np.allclose(wide, narrow, rtol=1e-9)


# Manifest --------------------------------------------------------------------------------------


def _t_calibration(**changes) -> dict:
    calibration = {
        "rule": "student_t",
        "distribution": "student_t",
        "dof_x": [4.0] * HORIZON_STEPS,
        "dof_y": [2.5 + 0.01 * k for k in range(HORIZON_STEPS)],
        "scale": {"sigma_y": [1.0] * HORIZON_STEPS, "sigma_x": [0.5] * HORIZON_STEPS},
    }
    return calibration | changes


def test_a_student_t_spread_round_trips_through_its_manifest(untrained_spread_model, tmp_path):
    model_dir, _, _ = untrained_spread_model
    manifest = load_manifest(model_dir)
    changed = manifest.model_copy(update={"spread": Spread(calibration=_t_calibration())})
    again = parse_manifest(changed.to_json())
    assert again == changed
    assert again.spread.distribution == "student_t"
    assert again.spread.dof == (_t_calibration()["dof_x"], _t_calibration()["dof_y"])


@pytest.mark.parametrize(
    "calibration, names",
    [
        (_t_calibration(distribution="cauchy"), "distribution must be one of"),
        (_t_calibration(dof_x=None), "dof_x"),
        (_t_calibration(dof_y=[3.0] * (HORIZON_STEPS - 1)), "dof_y"),
        (_t_calibration(dof_x=[0.0] * HORIZON_STEPS), "dof_x"),
        (_t_calibration(dof_x=["4"] * HORIZON_STEPS), "dof_x"),
    ],
)
def test_a_student_t_spread_without_its_degrees_of_freedom_is_refused(untrained_spread_model, calibration, names):
    model_dir, _, _ = untrained_spread_model
    document = json.loads((model_dir / "manifest.json").read_text())
    document["spread"]["calibration"] = calibration
    with pytest.raises(ManifestError, match=rf"spread\.calibration: .*{names}"):
        parse_manifest(json.dumps(document))


def test_a_gaussian_calibrated_model_loads_unchanged():
    """dual_lstm/6, calibrated ("nll") before the distribution was declared: Gaussian."""
    manifest = load_manifest(ROOT / "model_store" / "dual_lstm" / "6")
    assert manifest.spread.calibration["rule"] == "nll" and "distribution" not in manifest.spread.calibration
    assert manifest.spread.distribution == "gaussian" and manifest.spread.dof is None
    text = (ROOT / "model_store" / "dual_lstm" / "6" / "manifest.json").read_text()
    assert json.loads(manifest.to_json()) == json.loads(text)


def test_an_exported_student_t_model_declares_it_and_its_graph_carries_the_scale(tmp_path):
    """calibrate_scale's report, written by export: the manifest says student_t with the fitted
    nu, and the ONNX graph's spreads are the head's times the fitted scale."""
    from tests.conftest import export_untrained_model
    from training.export import load_pytorch_networks, write_model_dir

    model_dir, intention, trajectory = export_untrained_model(tmp_path / "m" / "1", spread=True)
    rng = np.random.default_rng(15)
    n = 20000
    hidden = rng.uniform(-1, 1, (n, HIDDEN)).astype(np.float32)
    with torch.no_grad():
        head_sigma = trajectory.spreads_from_hidden(torch.from_numpy(hidden)).numpy()
    errors = (head_sigma * 1.5 * rng.standard_t(5.0, head_sigma.shape)).astype(np.float32)
    calibration = calibrate_scale(trajectory, (hidden, errors), rule="student_t")
    manifest = load_manifest(model_dir)
    description = {key: getattr(manifest, key) for key in ("name", "version", "road", "trained_on")}
    from app.core.manifest import ModelDescription

    parity = (rng.standard_normal((8, 50, 8)) * 2).astype(np.float32)
    out = write_model_dir(
        tmp_path / "m" / "2",
        intention,
        trajectory,
        ModelDescription(**description),
        parity,
        spread_calibration=calibration,
    )
    written = load_manifest(out).spread
    assert written.distribution == "student_t" and written.dof == (calibration["dof_x"], calibration["dof_y"])
    assert np.median(written.dof[0]) == pytest.approx(5.0, rel=0.2)
    reloaded = load_pytorch_networks(out)["trajectory"]
    np.testing.assert_allclose(reloaded.spread_scale.numpy(), trajectory.spread_scale.numpy())
    np.testing.assert_allclose(reloaded.spread_scale.numpy(), 1.5, rtol=0.05)


# Evaluation ------------------------------------------------------------------------------------


def test_the_mixture_nll_of_one_certain_t_mode_is_the_product_of_its_axes():
    rng = np.random.default_rng(16)
    n, h = 300, HORIZON_STEPS
    mode_x, mode_y = rng.normal(size=(n, 3, h)), rng.normal(size=(n, 3, h))
    sx, sy = rng.uniform(0.5, 2, (n, 3, h)), rng.uniform(0.5, 2, (n, 3, h))
    tx, ty = rng.normal(size=(n, h)) * 3, rng.normal(size=(n, h))
    nu_x, nu_y = np.linspace(1.5, 10, h), np.full(h, 3.0)
    p = np.tile([1.0, 0.0, 0.0], (n, 1))
    got = spread_metrics.mixture_nll(p, mode_x, mode_y, sx, sy, tx, ty, (nu_x, nu_y))

    def log_t(z, nu):  # written out from the density's textbook form
        lg = np.vectorize(math.lgamma)
        return lg((nu + 1) / 2) - lg(nu / 2) - 0.5 * np.log(nu * np.pi) - (nu + 1) / 2 * np.log(1 + z**2 / nu)

    ex, ey = (tx - mode_x[:, 0]) / sx[:, 0], (ty - mode_y[:, 0]) / sy[:, 0]
    want = np.log(sx[:, 0] * sy[:, 0]) - log_t(ex, nu_x) - log_t(ey, nu_y)
    np.testing.assert_allclose(got, want, rtol=1e-9)
    # infinite degrees of freedom: exactly the Gaussian mixture's
    inf = (np.full(h, math.inf), np.full(h, math.inf))
    np.testing.assert_allclose(
        spread_metrics.mixture_nll(p, mode_x, mode_y, sx, sy, tx, ty, inf),
        spread_metrics.mixture_nll(p, mode_x, mode_y, sx, sy, tx, ty),
        rtol=1e-12,
    )


def _bimodal_t_truth(seed: int, dof: float, n: int = 30000):
    """n windows' predictions of two modes (0.7 keep, 0.3 a lane to the left) and truths drawn
    from that very mixture of t's with dof degrees of freedom on both axes."""
    rng = np.random.default_rng(seed)
    h = HORIZON_STEPS
    p = np.tile([0.7, 0.3, 0.0], (n, 1))
    mode_x = np.zeros((n, 3, h))
    mode_x[:, 1] = -3.5
    mode_y = np.zeros((n, 3, h))
    sx, sy = np.full((n, 3, h), 0.3), np.full((n, 3, h), 1.0)
    taken = rng.random(n) < 0.3
    tx = np.where(taken[:, None], -3.5, 0.0) + 0.3 * rng.standard_t(dof, (n, h))
    ty = rng.standard_t(dof, (n, h))
    cv = (np.zeros((n, h)), np.zeros((n, h)), *spread_metrics.fitted_spread(tx, ty))
    return p, mode_x, mode_y, sx, sy, tx, ty, cv


def test_a_t_model_whose_truth_is_its_own_mixture_covers_nominally_and_a_gaussian_reading_does_not():
    p, mode_x, mode_y, sx, sy, tx, ty, cv = _bimodal_t_truth(17, dof=3.0)
    nu = np.full(HORIZON_STEPS, 3.0)
    report = spread_metrics.spread_report(p, mode_x, mode_y, sx, sy, tx, ty, cv, dof=(nu, nu))
    assert report["distribution"]["name"] == "student_t"
    assert report["distribution"]["dof"] == {"x": [3.0] * 5, "y": [3.0] * 5}
    half = report["distribution"]["half_width_sigma"]["y"]
    assert half["1sigma"][0] == pytest.approx(1.1968, abs=1e-3) and half["2sigma"][0] == pytest.approx(3.3068, abs=2e-3)
    mixture = report["coverage"]["mixture"]
    for axis in ("x", "y"):
        assert np.allclose(mixture[f"{axis}_1sigma"], ONE, atol=0.015), axis
        assert np.allclose(mixture[f"{axis}_2sigma"], TWO, atol=0.01), axis
    # The longitudinal axis has one mode's t for every window: the most probable mode is exact there.
    assert np.allclose(report["coverage"]["best_mode"]["y_1sigma"], ONE, atol=0.015)
    assert np.allclose(
        report["reliability"]["mixture"]["y"], np.array(report["reliability"]["levels"])[:, None], atol=0.015
    )
    # The same predictions read as Gaussians, the t's scale as a standard deviation: both shares short.
    gaussian = spread_metrics.spread_report(p, mode_x, mode_y, sx, sy, tx, ty, cv)
    assert gaussian["distribution"] == {"name": "gaussian"}
    assert max(gaussian["coverage"]["mixture"]["y_1sigma"]) < ONE - 0.05
    assert max(gaussian["coverage"]["mixture"]["y_2sigma"]) < TWO - 0.05
    # and its likelihood of the truth is lower than the t's
    assert all(t < g for t, g in zip(report["nll"]["model_mixture"], gaussian["nll"]["model_mixture"], strict=True))


def test_the_report_says_how_to_read_sigma():
    p, mode_x, mode_y, sx, sy, tx, ty, cv = _bimodal_t_truth(18, dof=4.0, n=2000)
    nu = np.full(HORIZON_STEPS, 4.0)
    t_text = "\n".join(_spread_lines(spread_metrics.spread_report(p, mode_x, mode_y, sx, sy, tx, ty, cv, dof=(nu, nu))))
    assert "Student-t" in t_text and "sqrt(nu / (nu - 2))" in t_text
    assert "| lateral | nu | 4.00 | 4.00 | 4.00 | 4.00 | 4.00 |" in t_text
    assert "| best mode | lateral | 95.4 % |" in t_text and "1 sigma" not in t_text
    g_text = "\n".join(_spread_lines(spread_metrics.spread_report(p, mode_x, mode_y, sx, sy, tx, ty, cv)))
    assert "a Gaussian; sigma_x, sigma_y are its standard deviations" in g_text
    assert "| best mode | lateral | 1 sigma |" in g_text and "Student-t" not in g_text
    # a report written before the distribution was recorded reads as Gaussian
    old = spread_metrics.spread_report(p, mode_x, mode_y, sx, sy, tx, ty, cv)
    del old["distribution"]
    assert "\n".join(_spread_lines(old)) == g_text
