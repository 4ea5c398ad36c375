"""A curved road for the world-coordinate tests, made without the code under test: a circular arc
in closed form, its reference line sampled from it, and road-aligned tracks wrapped onto it.

Imported by the tests beside it (pytest puts this directory on sys.path).
"""

from __future__ import annotations

import math

import numpy as np

from app.core.contract import DT_S, HISTORY_STEPS
from benchmarks.arc import arc_world

LANE_M = 3.6576
MODEL_MARKINGS = [round(LANE_M * k, 4) for k in range(8)]  # the untrained model's road (tests/conftest.py)


def arc_line(radius: float, length_m: float, spacing_m: float, left: bool = True) -> list[list[float]]:
    """The arc's reference line: a point every spacing_m along it, [x, y] in m."""
    s = np.arange(0.0, length_m + 1e-9, spacing_m)
    x, y = arc_world(s, np.zeros_like(s), radius, left)
    return np.c_[x, y].tolist()


def road_track(lane: int, speed_mps: float, s0: float, drift_mps: float = 0.0, offset_m: float = 0.4) -> tuple:
    """(d, s) (HISTORY_STEPS,) m: a vehicle in `lane` of the model's road, offset_m off its centre."""
    k = np.arange(HISTORY_STEPS) * DT_S
    d = (lane + 0.5) * LANE_M + offset_m + drift_mps * k
    return d, s0 + speed_mps * k


def moved(x, y, angle: float, shift: tuple[float, float]):
    """Points x, y rotated by angle (rad) about the origin, then shifted."""
    c, s = math.cos(angle), math.sin(angle)
    x, y = np.asarray(x, dtype=np.float64), np.asarray(y, dtype=np.float64)
    return c * x - s * y + shift[0], s * x + c * y + shift[1]
