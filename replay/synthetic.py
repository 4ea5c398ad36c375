"""A small kinematic traffic scene written as an NGSIM file: for the replay's test and benchmark.

Not the SUMO twin (`trajpred synth` takes minutes): platoons on every lane of a known road, all in
sight for the whole scene, so that a scene of N vehicles is N tracks in every frame. Every lane
moves at the same mean speed, each vehicle with a slow speed wave of its own, and lanes are
staggered by half a gap, so that a vehicle changing lanes (a share of them, once each, over
LANE_CHANGE_S) lands between two others instead of on one. Simulated data only.
"""

from __future__ import annotations

import os

import numpy as np

from app.core.contract import DT_S
from training.data.roads import road_named
from training.data.tracks import Recording, Track

LANE_CHANGE_S = 4.0
"""Duration of a lane change's lateral move, s (smoothstep from one lane centre to the next)."""


def traffic_scene(
    road_name: str,
    vehicles: int,
    seconds: float,
    seed: int = 0,
    speed_mps: float = 20.0,
    gap_m: float = 30.0,
    lane_change_share: float = 0.25,
) -> Recording:
    """`vehicles` tracks of `seconds` s at 10 Hz on the known road `road_name` (training.data.roads).

    Positions are the front centre (NGSIM's reference), x on the lane centres except while
    changing lanes, y growing from 0 at the platoon's last vehicle.
    """
    road = road_named(road_name)
    markings = road.markings_array()
    centres = 0.5 * (markings[:-1] + markings[1:])  # (L,) m
    lanes = centres.size
    rng = np.random.default_rng(seed)
    steps = int(round(seconds / DT_S))
    t = np.arange(steps) * DT_S  # (T,) s
    tracks = []
    for i in range(vehicles):
        lane, slot = i % lanes, i // lanes
        y0 = slot * gap_m + (lane % 2) * gap_m / 2  # staggered lanes
        # A speed wave of +-0.6 m/s: its displacement stays within +-2 m, far inside a gap.
        period = rng.uniform(12.0, 25.0)
        phase = rng.uniform(0, 2 * np.pi)
        amplitude = 0.6 * period / (2 * np.pi)
        y = y0 + speed_mps * t + amplitude * (np.sin(2 * np.pi * t / period + phase) - np.sin(phase))
        x = centres[lane] + 0.08 * np.sin(2 * np.pi * t / rng.uniform(6.0, 11.0))  # a little weaving
        lane_id = np.full(steps, lane + 1)
        changes = rng.random() < lane_change_share and seconds > 2 * LANE_CHANGE_S + 6.0
        if changes:
            target = lane + (1 if lane == 0 or (lane < lanes - 1 and rng.random() < 0.5) else -1)
            start = rng.uniform(6.0, seconds - LANE_CHANGE_S - 2.0)
            u = np.clip((t - start) / LANE_CHANGE_S, 0.0, 1.0)
            x = x + (centres[target] - centres[lane]) * u * u * (3 - 2 * u)  # smoothstep
            lane_id = np.where(u >= 0.5, target + 1, lane_id)
        truck = rng.random() < 0.05
        tracks.append(
            Track(
                vehicle_id=i + 1,
                first_frame=1,
                x=np.round(x, 4),
                y=np.round(y, 4),
                lane_id=lane_id.astype(np.int64),
                v_class=3 if truck else 2,
                length_m=12.0 if truck else 4.5,
            )
        )
    return Recording(source="synthetic", road=road, tracks=tracks)


def write_scene(path: str | os.PathLike, road_name: str, vehicles: int, seconds: float, seed: int = 0) -> str:
    """traffic_scene(...) written as a native NGSIM file at path; returns the path. The file's name
    should name the road for the reader ('motorway' or 'i80' in it, training.data.roads.guess_road)."""
    from training.data.ngsim import write_ngsim

    write_ngsim(traffic_scene(road_name, vehicles, seconds, seed), path)
    return os.fspath(path)
