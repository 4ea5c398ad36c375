"""Physics baselines the dual LSTM is compared against, vectorised over tracks.

Every baseline takes the observed history x_hist, y_hist, each (N, T) m (T = HISTORY_STEPS,
oldest first, x lateral growing to the right, y longitudinal in the direction of travel) and
returns (x_fut, y_fut), each (N, HORIZON_STEPS) m, where future step k lies (k + 1) * DT_S after
the last observation. Both axes are extrapolated the same way: a baseline knows nothing of lanes.

constant_velocity and constant_acceleration start from the same Savitzky-Golay estimates the
networks see (app.core.features.smooth_tracks), so they differ from the model only in what they
do with them; kalman estimates its state from the raw positions with its own filter.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Literal

import numpy as np

from app.core.contract import DT_S, HORIZON_STEPS
from app.core.features import smooth_tracks
from app.core.kinematics import integrate_longitudinal, longitudinal_integration
from training.metrics import HORIZON_INDEX

FUTURE_TIME_S = longitudinal_integration(HORIZON_STEPS, DT_S)[0]
"""(HORIZON_STEPS,) s, time of each future step after the last observation: 0.1 .. 5.0."""


def constant_velocity(x_hist, y_hist) -> tuple[np.ndarray, np.ndarray]:
    """Straight-line extrapolation of the last smoothed position and velocity, both axes.

    x_hist, y_hist: (N, T) m. Returns x_fut, y_fut: (N, HORIZON_STEPS) m,
    p(t) = p_last + v_last * t.
    """
    s = smooth_tracks(x_hist, y_hist)
    x_fut = s.x[:, -1:] + s.x_dot[:, -1:] * FUTURE_TIME_S
    y_fut = s.y[:, -1:] + s.v_y[:, -1:] * FUTURE_TIME_S
    return x_fut, y_fut


def _hold_acceleration(p0: np.ndarray, v0: np.ndarray, a0: np.ndarray) -> np.ndarray:
    # Eq. 9 integrates v(k) = v(k-1) + a(k) dt, then y(k) = y(k-1) + v(k) dt: v(k) is the mean
    # speed over the step ending at k, i.e. the instantaneous speed half a step earlier. The
    # smoothed v0 is instantaneous at the last sample, so feeding it unchanged would add
    # a0 * dt / 2 * t (0.25 m at 5 s for 1 m/s^2). Shifting it back half a step makes the scheme
    # exact for a constant acceleration, whether the track is continuous or built by eq. 9-10.
    a_fut = np.broadcast_to(a0[:, None], (a0.shape[0], HORIZON_STEPS))
    return integrate_longitudinal(p0, v0 - 0.5 * DT_S * a0, a_fut, DT_S)


def constant_acceleration(x_hist, y_hist) -> tuple[np.ndarray, np.ndarray]:
    """Holds the last smoothed acceleration on both axes, integrated by eq. 9-10 like the model.

    x_hist, y_hist: (N, T) m. Returns x_fut, y_fut: (N, HORIZON_STEPS) m, from the last
    smoothed position, velocity and acceleration through app.core.kinematics.integrate_longitudinal
    (used for the lateral axis too: it is plain kinematics). Exact on a constant-acceleration track.
    """
    s = smooth_tracks(x_hist, y_hist)
    x_fut = _hold_acceleration(s.x[:, -1], s.x_dot[:, -1], s.x_ddot[:, -1])
    y_fut = _hold_acceleration(s.y[:, -1], s.v_y[:, -1], s.a_y[:, -1])
    return x_fut, y_fut


Model = Literal["cv", "ca"]


@dataclass(frozen=True)
class KalmanConfig:
    """A linear Kalman filter per axis, driven by continuous white noise on its highest derivative.

    Per axis, model "cv": state (position, velocity), white-noise acceleration of spectral density
    q in m^2/s^3 (Bar-Shalom's CWNA model); "ca": state (position, velocity, acceleration),
    white-noise jerk of density q in m^2/s^5 (CWNJ). Over one step of DT_S, sqrt(q * DT_S) is the
    standard deviation of the change of the highest derivative.

    Defaults, longitudinal "ca" with q_lon = 0.1 m^2/s^5 and lateral "cv" with
    q_lat = 0.1 m^2/s^3, were picked on a coarse grid (0.01 .. 3 in factors of about 3) on seeded
    synthetic highway tracks (speed 5-30 m/s with an Ornstein-Uhlenbeck acceleration of
    0.3-1.0 m/s^2 lasting 2-8 s, lateral wander, 4-6 s lane changes, 0.15 m noise), never on
    evaluation data; tune_kalman redoes the choice on a validation split. Why the models differ:
    speed changes in traffic last seconds, and a cv filter's velocity lags behind them (at its
    best q its 5 s longitudinal error was 6-9 % larger on those tracks); a lateral acceleration
    estimate is mostly noise, and a lane change reverses it within 2-3 s, so holding it for 5 s
    multiplies its error by t^2 / 2 = 12.5 s^2 (ca gave at least twice the cv lateral error at
    5 s, whatever its q).
    """

    model_lon: Model = "ca"
    q_lon: float = 0.1
    model_lat: Model = "cv"
    q_lat: float = 0.1
    measurement_noise_m: float = 0.15  # std of the position noise, NGSIM-like (0.1-0.3 m)
    # Diffuse prior on the derivatives at the first sample (positions start at the first
    # measurement): far wider than any highway speed or acceleration, so after a few samples the
    # state depends on the data alone. It also makes a noiseless constant-velocity track exact.
    prior_velocity_std: float = 50.0  # m/s
    prior_acceleration_std: float = 10.0  # m/s^2

    def __post_init__(self) -> None:
        for name in ("model_lon", "model_lat"):
            if getattr(self, name) not in ("cv", "ca"):
                raise ValueError(f"{name} must be 'cv' or 'ca', got {getattr(self, name)!r}")
        for name in ("q_lon", "q_lat", "measurement_noise_m", "prior_velocity_std", "prior_acceleration_std"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)}")


def _history(name: str, value) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise ValueError(f"{name} must have shape (N, T) with T >= 2, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _model_matrices(model: Model, q: float, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """(F, Q): the exact discretisation over dt of the continuous white-noise model."""
    if model == "cv":
        f = np.array([[1.0, dt], [0.0, 1.0]])
        qm = q * np.array([[dt**3 / 3, dt**2 / 2], [dt**2 / 2, dt]])
    else:
        f = np.array([[1.0, dt, dt**2 / 2], [0.0, 1.0, dt], [0.0, 0.0, 1.0]])
        qm = q * np.array(
            [
                [dt**5 / 20, dt**4 / 8, dt**3 / 6],
                [dt**4 / 8, dt**3 / 3, dt**2 / 2],
                [dt**3 / 6, dt**2 / 2, dt],
            ]
        )
    return f, qm


def _filter_axis(z: np.ndarray, f: np.ndarray, qm: np.ndarray, config: KalmanConfig) -> np.ndarray:
    """Filtered state (N, S) at the last sample of measurements z (N, T) m."""
    n_states = f.shape[0]
    r = config.measurement_noise_m**2
    state = np.zeros((z.shape[0], n_states))
    state[:, 0] = z[:, 0]
    prior = [r, config.prior_velocity_std**2, config.prior_acceleration_std**2]
    cov = np.diag(prior[:n_states])
    # All tracks share F, Q, R and the sampling times, so the covariance and the gain evolve
    # identically for every track: one (S, S) covariance serves all N states, and only the state
    # update is batched. The loop runs over time steps, never over tracks.
    identity = np.eye(n_states)
    for k in range(1, z.shape[1]):
        state = state @ f.T
        cov = f @ cov @ f.T + qm
        gain = cov[:, 0] / (cov[0, 0] + r)  # (S,), the measurement observes the position only
        state = state + (z[:, k] - state[:, 0])[:, None] * gain
        # Joseph form: keeps the covariance symmetric positive definite despite rounding.
        i_kh = identity - np.outer(gain, identity[0])
        cov = i_kh @ cov @ i_kh.T + r * np.outer(gain, gain)
    return state


def _predict_axis(state: np.ndarray, f: np.ndarray) -> np.ndarray:
    """Positions (N, HORIZON_STEPS) m from the state (N, S) by the model's own noiseless motion."""
    out = np.empty((state.shape[0], HORIZON_STEPS))
    for k in range(HORIZON_STEPS):
        state = state @ f.T
        out[:, k] = state[:, 0]
    return out


def _kalman_axis(z: np.ndarray, model: Model, q: float, config: KalmanConfig) -> np.ndarray:
    """Future positions (N, HORIZON_STEPS) m of one axis from its raw history z (N, T) m."""
    f, qm = _model_matrices(model, q, DT_S)
    return _predict_axis(_filter_axis(z, f, qm, config), f)


def _histories(x_hist, y_hist) -> tuple[np.ndarray, np.ndarray]:
    x = _history("x_hist", x_hist)
    y = _history("y_hist", y_hist)
    if x.shape != y.shape:
        raise ValueError(f"x_hist has shape {x.shape} but y_hist has {y.shape}")
    return x, y


def kalman(x_hist, y_hist, config: KalmanConfig = KalmanConfig()) -> tuple[np.ndarray, np.ndarray]:
    """Kalman filter over the raw history, then its open-loop prediction, per axis.

    x_hist, y_hist: (N, T) m, raw (unsmoothed) positions. Returns x_fut, y_fut:
    (N, HORIZON_STEPS) m. An axis with model "cv" is predicted as p + v t, one with "ca" as
    p + v t + a t^2 / 2 (the exact motion of the filter's model, not eq. 9-10).
    """
    x, y = _histories(x_hist, y_hist)
    x_fut = _kalman_axis(x, config.model_lat, config.q_lat, config)
    y_fut = _kalman_axis(y, config.model_lon, config.q_lon, config)
    return x_fut, y_fut


Q_GRID: tuple[float, ...] = (0.01, 0.03, 0.1, 0.3, 1.0, 3.0)
"""Process-noise densities tried by tune_kalman (m^2/s^3 for cv, m^2/s^5 for ca)."""


def tune_kalman(
    x_hist, y_hist, x_fut, y_fut, q_grid: tuple[float, ...] = Q_GRID, base: KalmanConfig = KalmanConfig()
) -> KalmanConfig:
    """The model and q per axis with the lowest RMSE on the given windows: a validation split.

    x_hist, y_hist: (N, T) m raw histories; x_fut, y_fut: (N, HORIZON_STEPS) m true futures.
    Each axis is scored by its RMSE averaged over the horizons 1..5 s; the axes are filtered
    independently, so they are tuned independently. Never pass the test split: a baseline tuned
    on the test set would be unfairly strong, the model is not tuned on it either.
    """
    x, y = _histories(x_hist, y_hist)
    idx = list(HORIZON_INDEX)
    chosen = {}
    for axis, z, future in (("lat", x, x_fut), ("lon", y, y_fut)):
        truth = np.asarray(future, dtype=np.float64)[:, idx]
        scores = {}
        for model in ("cv", "ca"):
            for q in q_grid:
                pred = _kalman_axis(z, model, q, base)[:, idx]
                scores[(model, q)] = float(np.sqrt(((pred - truth) ** 2).mean(axis=0)).mean())
        model, q = min(scores, key=scores.get)
        chosen[f"model_{axis}"], chosen[f"q_{axis}"] = model, q
    return replace(base, **chosen)
