"""Traffic demand of the SUMO twin: a population of drivers and the flows of the two regimes.

Per-driver variation comes from two levels: every vehicle type below is one sampled "driver
profile" (its own reaction time, imperfection, aggressiveness, lane-change eagerness), and
within a profile SUMO draws each vehicle's speedFactor from a normal distribution (speedDev).
Profiles are sampled with a seeded numpy generator, so the same seed writes the same file.
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from training.synth.network import ROUTES

DRIVER_MIX = "drivers"
"""Id of the vTypeDistribution every flow draws its vehicles from."""

NGSIM_CLASS_OF_TYPE_PREFIX = {"moto": 1, "car": 2, "truck": 3}
"""NGSIM v_Class of each profile family; a profile id is '<family>_<n>'."""


@dataclass(frozen=True)
class Regime:
    """One traffic regime: what is simulated and how much of it is recorded.

    Flows are vehicles per hour over the whole carriageway; the downstream bottleneck's speed
    limit (m/s) sets the capacity that turns excess demand into a queue.
    """

    name: str
    minutes: float  # recorded simulated time
    warmup_s: float  # simulated before recording starts, so the network is full and settled
    mainline_veh_h: float
    ramp_veh_h: float
    exit_share: float  # fraction of every flow that leaves by the off-ramp past the segment
    truck_share: float
    moto_share: float
    bottleneck_speed_ms: float
    demand_start: float = 1.0  # flow multiplier at the first recorded frame (and in the warm-up)
    demand_end: float = 1.0  # flow multiplier at the last recorded frame
    clock_start_s: float = 0.0  # time of day of the first recorded frame, seconds after 16:00

    def as_dict(self) -> dict:
        """The regime as plain JSON-ready values, for the manifest."""
        return asdict(self)


def transitional(minutes: float = 15.0) -> Regime:
    """Like I-80 at 4:00-4:15: demand rising through the merge's capacity, so that free flow
    breaks down into a queue that comes and goes. No downstream bottleneck."""
    return Regime(
        name="transitional",
        minutes=minutes,
        warmup_s=240.0,
        mainline_veh_h=7000.0,
        ramp_veh_h=800.0,
        exit_share=0.05,
        truck_share=0.04,
        moto_share=0.01,
        bottleneck_speed_ms=29.06,  # the speed limit: no bottleneck
        demand_start=0.85,
        demand_end=1.05,
    )


def congested(minutes: float = 30.0) -> Regime:
    """Like I-80 at 5:00-5:30: demand above the bottleneck's capacity, stop-and-go throughout."""
    return Regime(
        name="congested",
        minutes=minutes,
        warmup_s=240.0,
        mainline_veh_h=7800.0,
        ramp_veh_h=800.0,
        exit_share=0.05,
        truck_share=0.03,
        moto_share=0.01,
        bottleneck_speed_ms=5.5,
        clock_start_s=3600.0,  # NGSIM's Global_Time then reads 17:00
    )


@dataclass(frozen=True)
class PopulationSize:
    """How many sampled driver profiles each vehicle family gets."""

    cars: int = 48
    trucks: int = 8
    motos: int = 4


def _fmt(value: float) -> str:
    return f"{value:.3f}"


def _action_step(rng: np.random.Generator, tau_s: float) -> str:
    # s, how often a driver revises speed and lane (positions still move every 0.1 s step).
    # Human reaction times are 0.5-1 s; deciding every step would be unrealistically alert and
    # cost three to four times the simulation time. Whole steps only, and never above the driver's tau:
    # Krauss is collision-free only while its headway covers the reaction time.
    options = [a for a in (0.5, 0.6, 0.7, 0.8, 0.9, 1.0) if a <= tau_s] or [0.5]
    return f"{rng.choice(options):.1f}"


def _car_profile(rng: np.random.Generator) -> dict[str, str]:
    tau = rng.uniform(0.8, 1.6)  # s, desired time headway
    # Ranges are chosen around SUMO's defaults so that the mean driver is an ordinary one and the
    # tails are the timid and the assertive drivers that make real lane-change data varied.
    return {
        "vClass": "passenger",
        "length": _fmt(np.clip(rng.normal(4.7, 0.45), 3.8, 5.8)),  # m
        "width": _fmt(np.clip(rng.normal(1.8, 0.08), 1.6, 2.0)),  # m
        "minGap": _fmt(rng.uniform(1.5, 3.0)),  # m, bumper gap at standstill
        "accel": _fmt(np.clip(rng.normal(2.6, 0.4), 1.6, 3.6)),  # m/s^2
        "decel": _fmt(np.clip(rng.normal(4.5, 0.5), 3.5, 5.5)),  # m/s^2, comfortable braking
        "sigma": _fmt(rng.uniform(0.2, 0.7)),  # Krauss driver imperfection
        "tau": _fmt(tau),
        "actionStepLength": _action_step(rng, tau),
        "speedFactor": f"normc({_fmt(rng.normal(1.05, 0.06))},{_fmt(rng.uniform(0.04, 0.10))},0.6,1.5)",
        "lcStrategic": _fmt(rng.uniform(0.5, 2.0)),
        "lcCooperative": _fmt(rng.uniform(0.5, 1.0)),
        "lcSpeedGain": _fmt(rng.uniform(0.2, 1.2)),
        "lcKeepRight": _fmt(rng.uniform(0.3, 1.5)),
        # US drivers pass on either side: SL2015's default (0.1) makes speed-gain changes to the
        # right ten times less likely than to the left; 0.3-1 is closer to symmetric.
        "lcSpeedGainRight": _fmt(rng.uniform(0.3, 1.0)),
        "lcAssertive": _fmt(rng.uniform(0.8, 1.6)),
        # No pushy drivers: with lcPushy > 0, SL2015 makes the pushed neighbour dodge by up to a
        # sublane in one 0.1 s step (ten times more lateral jumps of ~0.9 m) and causes collisions.
        "lcPushy": "0.000",
        "lcSublane": _fmt(rng.uniform(0.5, 1.5)),
        "lcImpatience": _fmt(rng.uniform(0.0, 0.8)),
        "maxSpeedLat": _fmt(rng.uniform(0.8, 1.3)),  # m/s: a 3.66 m change takes about 3-5 s
        "lcAccelLat": _fmt(rng.uniform(0.8, 1.2)),  # m/s^2
    }


def _truck_profile(rng: np.random.Generator) -> dict[str, str]:
    tau = rng.uniform(1.3, 2.0)
    return {
        "vClass": "truck",
        "length": _fmt(np.clip(rng.normal(12.0, 3.0), 7.5, 18.0)),
        "width": "2.50",
        "minGap": _fmt(rng.uniform(2.5, 4.0)),
        "accel": _fmt(rng.uniform(0.8, 1.3)),
        "decel": _fmt(rng.uniform(3.0, 4.0)),
        "sigma": _fmt(rng.uniform(0.2, 0.5)),
        "tau": _fmt(tau),
        "actionStepLength": _action_step(rng, tau),
        "speedFactor": f"normc({_fmt(rng.normal(0.92, 0.04))},0.05,0.6,1.2)",
        "lcStrategic": _fmt(rng.uniform(0.8, 1.5)),
        "lcCooperative": "1.000",
        "lcSpeedGain": _fmt(rng.uniform(0.2, 1.0)),
        "lcKeepRight": _fmt(rng.uniform(1.0, 2.0)),
        "lcAssertive": _fmt(rng.uniform(0.8, 1.5)),
        "lcPushy": "0.000",
        "lcSublane": "0.500",
        "lcImpatience": _fmt(rng.uniform(0.0, 0.3)),
        "maxSpeedLat": _fmt(rng.uniform(0.6, 0.9)),
        "lcAccelLat": "0.600",
    }


def _moto_profile(rng: np.random.Generator) -> dict[str, str]:
    tau = rng.uniform(0.8, 1.2)
    return {
        "vClass": "motorcycle",
        "length": _fmt(rng.uniform(2.0, 2.4)),
        "width": "0.90",
        "minGap": _fmt(rng.uniform(1.0, 2.0)),
        "accel": _fmt(rng.uniform(3.5, 5.0)),
        "decel": _fmt(rng.uniform(5.0, 6.5)),
        "sigma": _fmt(rng.uniform(0.2, 0.5)),
        "tau": _fmt(tau),
        "actionStepLength": _action_step(rng, tau),
        "speedFactor": f"normc({_fmt(rng.normal(1.12, 0.05))},0.08,0.6,1.6)",
        "lcStrategic": "1.000",
        "lcCooperative": "0.500",
        "lcSpeedGain": _fmt(rng.uniform(2.0, 4.0)),
        "lcKeepRight": _fmt(rng.uniform(0.1, 0.5)),
        "lcAssertive": _fmt(rng.uniform(2.0, 4.0)),
        "lcPushy": "0.000",
        "lcSublane": "1.000",
        "lcImpatience": "0.500",
        "maxSpeedLat": _fmt(rng.uniform(1.2, 1.6)),
        "lcAccelLat": "1.500",
    }


def driver_profiles(
    regime: Regime, seed: int, size: PopulationSize = PopulationSize()
) -> list[tuple[str, float, dict[str, str]]]:
    """Samples the driver profiles: (type id, probability within the mix, vType attributes)."""
    rng = np.random.default_rng(seed)
    car_share = 1.0 - regime.truck_share - regime.moto_share
    families = (
        ("car", size.cars, car_share, _car_profile),
        ("truck", size.trucks, regime.truck_share, _truck_profile),
        ("moto", size.motos, regime.moto_share, _moto_profile),
    )
    profiles = []
    for family, count, share, sample in families:
        for k in range(count):
            attrs = sample(rng)
            # Every profile keeps to the lane centre when not changing lanes (NGSIM drivers do);
            # 'arbitrary' would let motorcycles ride the lane lines and flicker between lanes.
            attrs.update(laneChangeModel="SL2015", carFollowModel="Krauss", latAlignment="center")
            profiles.append((f"{family}_{k}", share / count, attrs))
    return profiles


SLICE_S = 60.0
"""Flows are written in slices of this many seconds, so that demand can change over a run."""

EXIT_DEPART_LANES = (0, 1, 2)
"""SUMO lanes (0 = rightmost) where vehicles bound for the off-ramp are inserted: the right part
of the road, as drivers about to exit would be; from anywhere they would have to cross up to
five lanes in 800 m, and their weaving alone jams the road."""


def demand_factor(regime: Regime, t_s: float) -> float:
    """Multiplier of the regime's flows at simulated time t_s: constant through the warm-up, then
    linear from demand_start to demand_end over the recorded minutes."""
    progress = min(max((t_s - regime.warmup_s) / max(regime.minutes * 60.0, 1e-9), 0.0), 1.0)
    return regime.demand_start + (regime.demand_end - regime.demand_start) * progress


def write_routes(regime: Regime, path: Path, seed: int, end_s: float) -> Path:
    """Writes vehicle types and flows (departures in [0, end_s) s) for one regime; returns path."""
    root = ET.Element("routes")
    mix = ET.SubElement(root, "vTypeDistribution", id=DRIVER_MIX)
    for type_id, probability, attrs in driver_profiles(regime, seed):
        ET.SubElement(mix, "vType", id=type_id, probability=f"{probability:.6f}", **attrs)
    for route_id, edges in ROUTES.items():
        ET.SubElement(root, "route", id=route_id, edges=" ".join(edges))

    through = 1.0 - regime.exit_share
    # (route, SUMO depart lane, veh/h at factor 1). 'free' spreads through traffic over the least
    # occupied lanes; ramp vehicles start on the ramp's only lane.
    streams: list[tuple[str, str, float]] = [
        ("main_through", "free", regime.mainline_veh_h * through),
        ("ramp_through", "0", regime.ramp_veh_h * through),
        ("ramp_exit", "0", regime.ramp_veh_h * regime.exit_share),
    ]
    for lane in EXIT_DEPART_LANES:
        share = regime.mainline_veh_h * regime.exit_share / len(EXIT_DEPART_LANES)
        streams.append(("main_exit", str(lane), share))

    n_slices = max(1, int(np.ceil(end_s / SLICE_S)))
    for k in range(n_slices):
        begin, end = k * SLICE_S, min((k + 1) * SLICE_S, end_s)
        factor = demand_factor(regime, 0.5 * (begin + end))
        for n, (route_id, depart_lane, veh_h) in enumerate(streams):
            rate = veh_h * factor / 3600.0  # veh/s
            if rate <= 0:
                continue
            ET.SubElement(
                root,
                "flow",
                id=f"{route_id}.{k}.{n}",
                type=DRIVER_MIX,
                route=route_id,
                begin=_fmt(begin),
                end=_fmt(end),
                period=f"exp({rate:.6f})",  # Poisson arrivals: exponential gaps, mean 1 / rate s
                departLane=depart_lane,
                departSpeed="max",
            )
    ET.indent(root)
    path = Path(path)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)
    return path
