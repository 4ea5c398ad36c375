"""Runs one regime of the SUMO twin and turns what it saw into an NGSIM-frame Recording.

SUMO runs in-process through libsumo (one simulation per process: run regimes in separate
processes). Every 0.1 s step, the vehicles whose front bumper lies inside the study segment are
recorded. Recording starts only after the regime's warm-up (`Regime.warmup_s`), when the network
has filled and the queue of the congested regime has formed.
"""

from __future__ import annotations

import time
from array import array
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.core.contract import DT_S
from app.core.road import current_lane
from training.data.roads import I80, TWIN_MOTORWAY
from training.data.tracks import MIN_TRACK_STEPS, Recording, Road, Track
from training.synth import tools
from training.synth.demand import NGSIM_CLASS_OF_TYPE_PREFIX, Regime, write_routes
from training.synth.network import BuiltNetwork, NetworkLayout, build_network, motorway_layout

SUBLANES_PER_LANE = 4
"""SL2015's lateral resolution is a quarter lane (I-80: 3 ft; the motorway: 0.9375 m), so sublane
borders fall on the lane markings. Without one SUMO moves a vehicle a whole lane in one step."""

LANE_CHANGE_DEBOUNCE_STEPS = 10
"""A lane must be held this many steps (1 s) before a move into it counts as a lane change, so
that a centre wobbling on a marking is not counted as several changes."""

_VAR_POSITION = 0x42  # libsumo.constants.VAR_POSITION, kept literal so importing this is cheap


@dataclass(frozen=True)
class SumoOptions:
    """Simulation settings shared by every regime."""

    step_length_s: float = DT_S
    lateral_resolution_m: float | None = None  # m; None: the layout's lane width / SUBLANES_PER_LANE
    # Whether drivers may pass on the right is the regime's rule (Regime.overtake_right).
    time_to_teleport_s: float = 180.0
    max_depart_delay_s: float = 60.0  # an insertion backlog past this is dropped, not queued
    # A collision (rare; mostly two sublane manoeuvres touching) is counted, not punished by a
    # teleport, which would cut the track in two and leave a gap in the data.
    collision_action: str = "warn"

    def command(
        self, built: BuiltNetwork, routes: Path, seed: int, end_s: float, overtake_right: bool = True
    ) -> list[str]:
        """The sumo command line for libsumo.start (which runs SUMO in this process and ignores the
        program; traci.start would run it)."""
        resolution = self.lateral_resolution_m or built.layout.lane_width_m / SUBLANES_PER_LANE
        return [
            tools.sumo_tool("sumo"),
            "--net-file", str(built.net_file),
            "--route-files", str(routes),
            "--begin", "0",
            "--end", f"{end_s:.1f}",
            "--step-length", f"{self.step_length_s}",
            "--lateral-resolution", f"{resolution:.4f}",
            # Ballistic position updates: speed varies linearly within a step, so positions
            # (and the accelerations derived from them downstream) are smooth.
            "--step-method.ballistic", "true",
            "--lanechange.overtake-right", str(overtake_right).lower(),
            "--time-to-teleport", f"{self.time_to_teleport_s}",
            "--max-depart-delay", f"{self.max_depart_delay_s}",
            "--collision.action", self.collision_action,
            "--seed", str(seed),
            "--no-step-log", "true",
            "--no-warnings", "true",
            "--duration-log.disable", "true",
        ]  # fmt: skip


@dataclass
class RegimeResult:
    """One simulated regime: its recording (vehicle ids local to it, from 1) and statistics."""

    regime: Regime
    layout: NetworkLayout
    recording: Recording
    stats: dict = field(default_factory=dict)


def regime_seed(seed: int, regime_index: int, purpose: int = 0) -> int:
    """A 31-bit seed derived from the run seed, the regime and what it seeds (0 SUMO, 1 types, 2 noise)."""
    state = np.random.SeedSequence([seed, regime_index, purpose]).generate_state(1)[0]
    return int(state) & 0x7FFFFFFF


def layout_of(regime: Regime) -> NetworkLayout:
    """The network a regime runs on: the highD-like motorway, or I-80 with the regime's bottleneck."""
    if regime.road == "motorway":
        return motorway_layout()
    return NetworkLayout(bottleneck_speed_ms=regime.bottleneck_speed_ms)


def road_of(layout: NetworkLayout) -> Road:
    """The twin's road in the NGSIM frame: the reader's road for the layout (I-80 or the twin's
    motorway), after checking the lanes agree."""
    road = I80 if layout.kind == "i80" else TWIN_MOTORWAY
    markings = tuple(k * layout.lane_width_m for k in range(layout.main_lanes + layout.aux_lanes + 1))  # m
    if len(road.markings) != len(markings) or not np.allclose(road.markings, markings, atol=1e-3):
        raise RuntimeError(f"the twin's lane markings {markings} do not match the reader's {road.name} {road.markings}")
    return road


def lane_changes(lane_id: np.ndarray, debounce_steps: int = LANE_CHANGE_DEBOUNCE_STEPS) -> tuple[int, int]:
    """Counts (left, right) lane changes in one track's Lane_ID sequence (1 = leftmost).

    Runs of a lane shorter than debounce_steps are ignored, except at the track's ends; a move
    between two held lanes counts once per lane crossed, left when Lane_ID decreases.
    """
    lane_id = np.asarray(lane_id)
    if lane_id.size == 0:
        return 0, 0
    starts = np.flatnonzero(np.r_[True, lane_id[1:] != lane_id[:-1]])
    lengths = np.diff(np.r_[starts, lane_id.size])
    lanes = lane_id[starts]
    held = lanes[lengths >= debounce_steps]
    if held.size < 2:
        return 0, 0
    step = np.diff(held.astype(np.int64))
    return int(-step[step < 0].sum()), int(step[step > 0].sum())


def add_position_noise(recording: Recording, noise_m: float, seed: int) -> None:
    """Adds seeded Gaussian noise (std noise_m, m) to every x and y in place; Lane_ID keeps the truth.

    Lane_ID stays the lane of the true position, as an NGSIM annotator's lane would: the noise
    models the position measurement, not the driver.
    """
    if noise_m <= 0:
        return
    rng = np.random.default_rng(seed)
    for track in recording.tracks:  # tracks are in a fixed order, so the draws are too
        track.x = track.x + rng.normal(0.0, noise_m, size=track.x.shape)
        track.y = track.y + rng.normal(0.0, noise_m, size=track.y.shape)


def _tracks_from_samples(
    vehicle: np.ndarray,
    step: np.ndarray,
    x: np.ndarray,
    y: np.ndarray,
    info: list[tuple[int, float]],
    road: Road,
) -> list[Track]:
    """Groups per-step samples into tracks: one per vehicle, split where it was not seen (teleports)."""
    order = np.lexsort((step, vehicle))
    vehicle, step, x, y = vehicle[order], step[order], x[order], y[order]
    # A new piece starts at a new vehicle or after a missing step.
    breaks = np.flatnonzero((np.diff(vehicle) != 0) | (np.diff(step) != 1)) + 1
    bounds = np.r_[0, breaks, vehicle.size]
    markings = road.markings_array()
    lane_id = (current_lane(x, markings) + 1).astype(np.int64)
    tracks: list[Track] = []
    piece_of_vehicle: dict[int, int] = {}
    new_id: dict[int, int] = {}  # compact ids again where a vehicle's only piece was dropped
    for a, b in zip(bounds[:-1], bounds[1:], strict=True):
        if b - a < MIN_TRACK_STEPS:
            continue
        vid = int(vehicle[a])
        segment = piece_of_vehicle.get(vid, -1) + 1
        piece_of_vehicle[vid] = segment
        v_class, length = info[vid - 1]
        tracks.append(
            Track(
                vehicle_id=new_id.setdefault(vid, len(new_id) + 1),
                first_frame=int(step[a]),
                x=x[a:b].copy(),
                y=y[a:b].copy(),
                lane_id=lane_id[a:b].copy(),
                v_class=v_class,
                length_m=length,
                segment=segment,
            )
        )
    return tracks


def simulate_regime(
    regime: Regime,
    regime_index: int,
    seed: int,
    work_dir: Path,
    noise_m: float = 0.0,
    options: SumoOptions | None = None,
    layout: NetworkLayout | None = None,
) -> RegimeResult:
    """Builds the network and demand in work_dir, runs SUMO and returns the regime's recording.

    Vehicle ids count from 1 in order of entry into the study segment. Frame 1 is the first
    recorded step; the regime's clock_start_s shifts the frames (36,000 frames an hour), so that
    the writer's Global_Time shows the regime's time of day.
    """
    import libsumo  # heavy, and one simulation per process: imported where it is used

    options = options or SumoOptions()
    layout = layout or layout_of(regime)
    work_dir = Path(work_dir)
    t0 = time.perf_counter()
    built = build_network(work_dir, layout)
    road = road_of(layout)
    warmup_steps = int(round(regime.warmup_s / options.step_length_s))
    record_steps = int(round(regime.minutes * 60.0 / options.step_length_s))
    end_s = (warmup_steps + record_steps) * options.step_length_s
    routes = write_routes(regime, work_dir / "twin.rou.xml", regime_seed(seed, regime_index, 1), end_s, layout)
    libsumo.start(options.command(built, routes, regime_seed(seed, regime_index, 0), end_s, regime.overtake_right))
    try:
        # A context subscription around the segment's centre lets SUMO pick the nearby vehicles in
        # C++; the exact rectangle is cut below. Radius: half the segment's diagonal plus a margin.
        centre_x = built.entry_sumo_x + 0.5 * layout.study_length_m
        centre_y = built.left_edge_sumo_y - 0.5 * built.road_width_m
        radius = float(np.hypot(0.5 * layout.study_length_m, 0.5 * built.road_width_m)) + 10.0
        libsumo.poi.add("study_centre", centre_x, centre_y, (0, 0, 0, 0))
        libsumo.poi.subscribeContext(
            "study_centre", libsumo.constants.CMD_GET_VEHICLE_VARIABLE, radius, [_VAR_POSITION]
        )
        for _ in range(warmup_steps):
            libsumo.simulationStep()
        ids: dict[str, int] = {}
        info: list[tuple[int, float]] = []  # (NGSIM v_Class, length m) per local vehicle id
        s_vehicle, s_step = array("i"), array("i")
        s_x, s_y = array("d"), array("d")
        x_lo = built.entry_sumo_x
        x_hi = built.entry_sumo_x + layout.study_length_m
        teleports = collision_steps = 0  # over the whole network, recorded period only
        for k in range(1, record_steps + 1):
            libsumo.simulationStep()
            teleports += libsumo.simulation.getStartingTeleportNumber()
            # With collision.action 'warn' an overlap is reported again every step it lasts.
            collision_steps += libsumo.simulation.getCollidingVehiclesNumber()
            seen = libsumo.poi.getContextSubscriptionResults("study_centre")
            # Sorted, so that ids given to vehicles entering in the same step do not depend on
            # the dictionary's order.
            for sumo_id in sorted(seen):
                px, py = seen[sumo_id][_VAR_POSITION]
                if not x_lo <= px <= x_hi:
                    continue
                vid = ids.get(sumo_id)
                if vid is None:
                    vid = ids[sumo_id] = len(ids) + 1
                    family = libsumo.vehicle.getTypeID(sumo_id).split("_", 1)[0]
                    info.append((NGSIM_CLASS_OF_TYPE_PREFIX[family], libsumo.vehicle.getLength(sumo_id)))
                s_vehicle.append(vid)
                s_step.append(k)
                s_x.append(px)
                s_y.append(py)
        sumo_version = libsumo.getVersion()[1]
    finally:
        libsumo.close()
    sim_wall_s = time.perf_counter() - t0

    ngsim_x, ngsim_y = built.to_study_frame(np.frombuffer(s_x), np.frombuffer(s_y))
    frame_offset = int(round(regime.clock_start_s / options.step_length_s))
    tracks = _tracks_from_samples(
        np.frombuffer(s_vehicle, dtype=np.int32),
        np.frombuffer(s_step, dtype=np.int32) + frame_offset,
        ngsim_x,
        ngsim_y,
        info,
        road,
    )
    recording = Recording(source=f"sumo:{regime.name}", road=road, tracks=tracks)
    stats = recording_stats(recording)
    add_position_noise(recording, noise_m, regime_seed(seed, regime_index, 2))
    stats.update(
        regime=regime.name,
        simulated_s=end_s,
        warmup_s=warmup_steps * options.step_length_s,
        recorded_s=record_steps * options.step_length_s,
        teleports=teleports,
        collision_vehicle_steps=collision_steps,
        simulation_wall_s=round(sim_wall_s, 2),
        sumo_version=sumo_version,
    )
    return RegimeResult(regime=regime, layout=layout, recording=recording, stats=stats)


def recording_stats(recording: Recording) -> dict:
    """Vehicles, samples, debounced lane changes left/right and mean speed (m/s) of a recording."""
    left = right = 0
    distance = 0.0
    steps = 0
    for track in recording.tracks:
        n_left, n_right = lane_changes(track.lane_id)
        left += n_left
        right += n_right
        if len(track) > 1:
            distance += float(track.y[-1] - track.y[0])
            steps += len(track) - 1
    return {
        "vehicles": len({t.vehicle_id for t in recording.tracks}),
        "tracks": len(recording.tracks),
        "samples": int(sum(len(t) for t in recording.tracks)),
        "lane_changes_left": left,
        "lane_changes_right": right,
        # Distance over time summed over all vehicles: the space-mean speed in the segment.
        "mean_speed_ms": round(distance / (steps * DT_S), 3) if steps else 0.0,
    }
