"""In-memory form of a trajectory recording, shared by the NGSIM reader and the SUMO twin."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Road:
    """A road in the road-aligned frame: its name and sorted lane-marking positions (M,) m."""

    name: str
    markings: tuple[float, ...]

    def markings_array(self) -> np.ndarray:
        return np.asarray(self.markings, dtype=np.float64)


MIN_TRACK_STEPS = 2
"""Fewest steps of a Track: the readers and the SUMO twin drop shorter pieces (a single position has
no velocity)."""


@dataclass
class Track:
    """One vehicle's continuous track at 10 Hz (no gaps). Arrays are (T,)."""

    vehicle_id: int
    first_frame: int  # frame number of x[0]; frame k is at k * 0.1 s
    x: np.ndarray  # m, lateral from the road's left edge, growing to the right
    y: np.ndarray  # m, longitudinal in the direction of travel
    lane_id: np.ndarray  # int, lane as recorded in the file (1 = leftmost); 0 if unknown
    v_class: int = 2  # NGSIM vehicle class: 1 motorcycle, 2 car, 3 truck
    length_m: float = 4.5
    segment: int = 0  # index of this piece when a vehicle's record had gaps and was split

    def __len__(self) -> int:
        return int(self.x.shape[0])

    @property
    def key(self) -> str:
        """Unique id of the piece within its recording, e.g. '831' or '831.1'."""
        return f"{self.vehicle_id}" if self.segment == 0 else f"{self.vehicle_id}.{self.segment}"


@dataclass
class Recording:
    """Every track of one file, with the road they were recorded on."""

    source: str  # path of the file read (or written)
    road: Road
    tracks: list[Track] = field(default_factory=list)
