"""An analytic curved road: a circular reference line, for measuring world coordinates.

The line starts at the origin heading +x and turns left (centre at (0, radius)) or right
(centre at (0, -radius)). A road position is (s, d): s m along the line, d m to its right, as in
the contract (app/core/reference_line.py). The benchmark's world scenario, scripts/curved_road.py
and the service's world tests all wrap road-aligned tracks onto it with these two functions.
"""

from __future__ import annotations

import numpy as np


def arc_world(s, d, radius: float, left: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """World (x, y) m of road positions s, d (any equal shapes) m on the arc of `radius` m."""
    s, d = np.asarray(s, dtype=np.float64), np.asarray(d, dtype=np.float64)
    side = 1.0 if left else -1.0
    r = radius + side * d  # right of a left turn is outward
    return r * np.sin(s / radius), side * (radius - r * np.cos(s / radius))


def arc_road(x, y, radius: float, left: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """The exact inverse of arc_world: road positions (s, d) m of world points (x, y) m."""
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    side = 1.0 if left else -1.0
    r = np.hypot(x, side * radius - y)
    return radius * np.arctan2(x, side * (side * radius - y)), side * (r - radius)
