"""The paper's 8 input features from raw positions, vectorised over tracks.

Training and the service call these functions and nothing else to make network inputs.

Shapes: N tracks of T steps (T = HISTORY_STEPS for the networks). x is lateral (m, growing to the
right), y longitudinal (m, direction of travel), both sampled every DT_S.

Why derivatives of x_rel and x_dev are those of x: the nearest marking (eq. 1) and the target
centre (eq. 2) are constant within a lane, so d/dt (x - x_n) = dx/dt except at the instant the
nearest marking switches, where differentiating the offset itself would give a spike of a whole
lane width. The offsets themselves are taken of the smoothed position.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.core import road
from app.core.contract import DT_S, FEATURE_NAMES, KEEP, N_FEATURES, SCENE_FEATURE_NAMES, X_DEV
from app.core.smoothing import derivative_matrices


class FeatureInputError(ValueError):
    """Positions that cannot be turned into features (shape, non-finite values)."""

    def __init__(self, message: str, field: str):
        super().__init__(message)
        self.field = field


@dataclass(frozen=True)
class SmoothedTracks:
    """Smoothed kinematics of N tracks over T steps; every array is (N, T) float64."""

    x: np.ndarray  # m, smoothed lateral position
    x_dot: np.ndarray  # m/s
    x_ddot: np.ndarray  # m/s^2
    y: np.ndarray  # m, smoothed longitudinal position
    v_y: np.ndarray  # m/s
    a_y: np.ndarray  # m/s^2

    @property
    def last_x(self) -> np.ndarray:
        """(N,) m, smoothed lateral position at the last observed step."""
        return self.x[:, -1]


def _as_tracks(values, field: str) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2:
        raise FeatureInputError(f"{field} must have shape (tracks, steps), got {arr.shape}", field)
    if not np.all(np.isfinite(arr)):
        raise FeatureInputError(f"{field} contains NaN or infinite values", field)
    return arr


def smooth_tracks(x, y, dt: float = DT_S) -> SmoothedTracks:
    """Smooths positions x, y (N, T) m and differentiates them (see app.core.smoothing)."""
    x = _as_tracks(x, "x")
    y = _as_tracks(y, "y")
    if x.shape != y.shape:
        raise FeatureInputError(f"x has shape {x.shape} but y has {y.shape}", "y")
    d0, d1, d2 = derivative_matrices(x.shape[1], dt)
    return SmoothedTracks(x=x @ d0.T, x_dot=x @ d1.T, x_ddot=x @ d2.T, y=y @ d0.T, v_y=y @ d1.T, a_y=y @ d2.T)


def assemble_features(tracks: SmoothedTracks, markings: np.ndarray, target_centre: np.ndarray) -> np.ndarray:
    """Feature tensor (N, T, N_FEATURES) float32 in FEATURE_NAMES order.

    markings: (M,) m, validated (road.validate_markings); target_centre: (N,) m, the centre of the
    lane each track is assumed to head for (eq. 2), constant over its window.
    """
    x_dev = tracks.x - np.asarray(target_centre, dtype=np.float64)[:, None]
    columns = {
        "x_rel": tracks.x - road.nearest_marking(tracks.x, markings),
        "x_rel_dot": tracks.x_dot,
        "x_rel_ddot": tracks.x_ddot,
        "x_dev": x_dev,
        "x_dev_dot": tracks.x_dot,
        "x_dev_ddot": tracks.x_ddot,
        "v_y": tracks.v_y,
        "a_y": tracks.a_y,
    }
    out = np.empty(tracks.x.shape + (N_FEATURES,), dtype=np.float32)
    for i, name in enumerate(FEATURE_NAMES):
        out[..., i] = columns[name]
    return out


def with_surroundings(own: np.ndarray, surroundings: np.ndarray) -> np.ndarray:
    """The feature set of a model with surroundings (contract.SCENE_FEATURE_NAMES), float32.

    own: (..., N, T, N_FEATURES), e.g. features_per_target's (K, N, T, F) or assemble_features';
    surroundings: (N, T, N_SURROUNDING) (app.core.surroundings), the same for every leading index
    (the surroundings do not depend on the target lane). Returns (..., N, T, len(SCENE_FEATURE_NAMES)).
    """
    surroundings = np.asarray(surroundings, dtype=np.float32)
    if surroundings.shape != own.shape[-3:-1] + (len(SCENE_FEATURE_NAMES) - N_FEATURES,):
        raise FeatureInputError(
            f"surroundings have shape {surroundings.shape}, expected {own.shape[-3:-1]} + "
            f"({len(SCENE_FEATURE_NAMES) - N_FEATURES},)",
            "surroundings",
        )
    out = np.empty(own.shape[:-1] + (len(SCENE_FEATURE_NAMES),), dtype=np.float32)
    out[..., :N_FEATURES] = own
    out[..., N_FEATURES:] = surroundings
    return out


def features_per_target(tracks: SmoothedTracks, markings: np.ndarray, target_centres: np.ndarray) -> np.ndarray:
    """assemble_features for K target hypotheses at once: (K, N, T, N_FEATURES) float32.

    target_centres: (K, N) m. Row k equals assemble_features(tracks, markings, target_centres[k])
    bit for bit; only x_dev depends on the target, so the other columns are computed once.
    """
    centres = np.asarray(target_centres, dtype=np.float64)
    first = assemble_features(tracks, markings, centres[0])
    out = np.empty((len(centres),) + first.shape, dtype=np.float32)
    out[:] = first
    out[1:, ..., X_DEV] = tracks.x[None] - centres[1:, :, None]
    return out


def current_lane_of(tracks: SmoothedTracks, markings: np.ndarray) -> np.ndarray:
    """(N,) int lane index at the last observed step (lane 0 leftmost)."""
    return road.current_lane(tracks.last_x, markings)


def intention_features(tracks: SmoothedTracks, markings: np.ndarray) -> np.ndarray:
    """Input of the intention network: x_dev taken from the current lane's centre.

    The intention is not known yet when the intention network runs, so its x_dev uses the keep
    target (the lane of the last observed step).
    """
    centre = road.target_centre(current_lane_of(tracks, markings), np.asarray(KEEP), markings)
    return assemble_features(tracks, markings, centre)
