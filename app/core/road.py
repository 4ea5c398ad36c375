"""Road geometry from lane markings, in the road-aligned frame.

A road is described by the sorted lateral positions of its lane lines (metres, x growing to the
right, the leftmost line first). Lane i lies between markings[i] and markings[i + 1]; lane 0 is
the leftmost. Every function is vectorised over tracks.
"""

from __future__ import annotations

import numpy as np

from app.core.contract import LEFT, RIGHT

OFF_ROAD_MARGIN_M = 1.0
"""How far past the outer lines a vehicle centre may be before it counts as off the road.
Wide vehicles hugging a line, and position noise, put centres slightly outside; more than a metre
past the edge is not a vehicle on this road."""


class RoadGeometryError(ValueError):
    """Lane markings that describe no road, or a position that is not on it."""

    def __init__(self, message: str, field: str = "lane_markings"):
        super().__init__(message)
        self.field = field


def validate_markings(markings) -> np.ndarray:
    """Checks lane markings and returns them as a float64 array of shape (M,), M >= 2."""
    m = np.asarray(markings, dtype=np.float64)
    if m.ndim != 1:
        raise RoadGeometryError(f"lane markings must be a flat list of numbers, got shape {m.shape}")
    if m.size < 2:
        raise RoadGeometryError(f"need at least two lane markings to make a lane, got {m.size}")
    if not np.all(np.isfinite(m)):
        raise RoadGeometryError("lane markings must be finite numbers")
    if not np.all(np.diff(m) > 0):
        raise RoadGeometryError("lane markings must be strictly increasing (sorted left to right)")
    return m


def lane_centres(markings: np.ndarray) -> np.ndarray:
    """Centre lines of the lanes: shape (M - 1,), metres."""
    return 0.5 * (markings[:-1] + markings[1:])


def off_road(x: np.ndarray, markings: np.ndarray) -> np.ndarray:
    """Boolean mask, shape of x: lateral positions x (m) more than OFF_ROAD_MARGIN_M outside the
    outer markings."""
    return (x < markings[0] - OFF_ROAD_MARGIN_M) | (x > markings[-1] + OFF_ROAD_MARGIN_M)


def check_on_road(x: np.ndarray, markings: np.ndarray, field: str = "x") -> None:
    """Raises RoadGeometryError if any lateral position x (any shape, m) is off the road."""
    outside = off_road(x, markings)
    if np.any(outside):
        worst = float(np.asarray(x)[outside].flat[0])
        raise RoadGeometryError(
            f"lateral position {worst:.2f} m is outside the road [{markings[0]:.2f}, "
            f"{markings[-1]:.2f}] m (margin {OFF_ROAD_MARGIN_M} m)",
            field=field,
        )


def current_lane(x: np.ndarray, markings: np.ndarray) -> np.ndarray:
    """Lane index (int64, same shape as x) of lateral positions x (m); clipped to the road."""
    lane = np.searchsorted(markings, x, side="right") - 1
    return np.clip(lane, 0, markings.size - 2)


def nearest_marking(x: np.ndarray, markings: np.ndarray) -> np.ndarray:
    """Lateral position (m, same shape as x) of the lane marking nearest to each x."""
    # Rounded to a micrometre first: at a lane centre both markings are equally near, and
    # without it float rounding (which differs with batch composition) would pick either.
    idx = np.abs(np.round(np.asarray(x), 6)[..., None] - markings).argmin(axis=-1)
    return markings[idx]


def target_lane(lane: np.ndarray, intention: np.ndarray, markings: np.ndarray) -> np.ndarray:
    """Lane each intention heads for: the current lane for keep, its neighbour otherwise.

    lane, intention: int arrays of one shape (intention in KEEP / LEFT / RIGHT). Left is the
    neighbour towards smaller x. A change off the road (left from lane 0, right from the last
    lane) has no target lane; it is clamped to the current lane, so that mode equals keep.
    """
    step = np.where(intention == LEFT, -1, np.where(intention == RIGHT, 1, 0))
    return np.clip(lane + step, 0, markings.size - 2)


def target_centre(lane: np.ndarray, intention: np.ndarray, markings: np.ndarray) -> np.ndarray:
    """Lateral position (m) of the centre of the target lane, see target_lane."""
    return lane_centres(markings)[target_lane(lane, intention, markings)]
