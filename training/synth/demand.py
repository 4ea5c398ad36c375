"""Traffic demand of the SUMO twin: a population of drivers and the flows of the three regimes.

Per-driver variation comes from two levels: every vehicle type below is one sampled "driver
profile" (its own reaction time, imperfection, aggressiveness, lane-change eagerness, lateral
speed and place within the lane), and within a profile SUMO draws each vehicle's speedFactor from
a normal distribution (speedDev). Profiles are sampled with a seeded numpy generator, so the same
seed writes the same file.

Two regimes are I-80's (a merge in dense traffic, US rules: passing on either side); the third,
`motorway`, is a free-flowing German motorway shaped like the highD recordings (keep right, no
passing on the right, trucks governed to about 90 km/h). The lateral motion of every profile was
tuned to highD, the only real recordings at hand (5 recordings in ../shared/data/highd: a lane
change's lateral motion lasts 4.0 / 6.2 / 9.2 s at p10 / p50 / p90; a vehicle keeping its lane is
0.24 / 0.60 m (p50 / p90) from the lane centre; heading while moving sideways stays below 6 deg).
"""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from training.synth.network import NetworkLayout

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
    road: str = "i80"  # the network: "i80" (network.NetworkLayout) or "motorway" (network.motorway_layout)
    # US drivers pass on either side; German law forbids passing on the right (SUMO's default).
    overtake_right: bool = True
    # SUMO's car-following model: "Krauss" (dawdling drivers: stop-and-go, I-80) or "IDM".
    car_following: str = "Krauss"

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


def motorway(minutes: float = 20.0) -> Regime:
    """Like highD's free-flowing recordings (26-43 at location A, 120 km/h): 3 lanes, trucks keeping
    right, demand rising from 2,940 to 5,040 veh/h (highD: 1,800-4,200 veh/h per direction in the
    free-flowing recordings 01, 30, 36, 43; 3,500-4,200 in 30, 36, 43), of which 4,033 vehicles
    enter in the default hour: a density of 13 vehicles per km and lane (highD 30, 36,
    43: 10-12; the congested 26: 21-22)."""
    return Regime(
        name="free",
        minutes=minutes,
        warmup_s=150.0,  # 2.5 km at the slowest trucks' 22 m/s: the road is full and mixed
        # Inserted behind the last vehicle of a lane (MOTORWAY_DEPART_POS) the IDM drivers enter
        # at speed, so this is the flow that reaches the segment (4,033 vehicles in the default
        # hour); highD carries 3,500-4,200 veh/h per direction.
        mainline_veh_h=4200.0,
        ramp_veh_h=0.0,
        exit_share=0.0,
        truck_share=0.20,  # highD: 0.15-0.23 per recording
        moto_share=0.0,  # highD's classes are cars and trucks only
        bottleneck_speed_ms=33.33,  # unused: the motorway has no bottleneck
        demand_start=0.7,
        demand_end=1.2,
        clock_start_s=7200.0,  # 18:00, so its frames never share numbers with the I-80 regimes'
        road="motorway",
        overtake_right=False,
        # Krauss's dawdling (sigma) redraws a driver's acceleration every action step: on the
        # motorway its a_y keeps a correlation of 0.28 after 1 s and -0.08 after 3 s, highD's
        # drivers 0.69 and 0.40 (`trajpred compare`), so constant acceleration predicted them
        # better than a model trained on the twin. The IDM holds an acceleration while the gap
        # and the speed difference change smoothly.
        car_following="IDM",
    )


@dataclass(frozen=True)
class PopulationSize:
    """How many sampled driver profiles each vehicle family gets."""

    cars: int = 48
    trucks: int = 8
    motos: int = 4


def _fmt(value: float) -> str:
    return f"{value:.3f}"


# s, the motorway drivers' desired time gap (the IDM's T). Near its desired speed the IDM keeps
# far more than T (its free-road term), so the time gaps measured behind a leader are about twice
# tau: with I-80's 0.8-1.6 s (cars) and 1.3-2.0 s (trucks) the twin's time gap was 1.46 / 2.19 s
# at p10 / p50 against highD's 0.73 / 1.54 s; 0.3-0.9 and 0.9-1.5 give 0.76 / 1.67 s. Taus under
# the 0.5 s action step are safe with the IDM (no collision, no teleport in the default hour); the
# bound in _action_step is Krauss's.
MOTORWAY_CAR_TAU_S = (0.3, 0.9)
MOTORWAY_TRUCK_TAU_S = (0.9, 1.5)
# SL2015 divides the gaps a change needs by lcAssertive: highD's changes go into lead / lag gaps
# down to 2-5 m, the twin's needed 11-16 m. 1.2-2.4 (I-80's 0.8-1.6) shrinks the gaps at a change
# while the rate of changes stays highD's; 1.5-3.0 and 2.0-4.0 raised it to 0.31-0.36 per
# vehicle-km with the denser traffic.
MOTORWAY_CAR_ASSERTIVE = (1.2, 2.4)


def _action_step(rng: np.random.Generator, tau_s: float) -> str:
    # s, how often a driver revises speed and lane (positions still move every 0.1 s step).
    # Human reaction times are 0.5-1 s; deciding every step would be unrealistically alert and
    # cost three to four times the simulation time. Whole steps only, and never above the driver's tau:
    # Krauss is collision-free only while its headway covers the reaction time.
    options = [a for a in (0.5, 0.6, 0.7, 0.8, 0.9, 1.0) if a <= tau_s] or [0.5]
    return f"{rng.choice(options):.1f}"


@dataclass(frozen=True)
class LateralTuning:
    """How drivers move sideways (SL2015 parameters), shared by every family; see `_lateral`."""

    # Lateral speed bound: lcMaxSpeedLatStanding + lcMaxSpeedLatFactor * forward speed (m/s),
    # below maxSpeedLat. SUMO's default (maxSpeedLat + 1.0 * speed) lets a car crawling at
    # 2 m/s slide sideways at 1 m/s, a 27 deg heading that no real driver steers. With 0.05 +
    # 0.1 * speed a heading above 15 deg needs a speed under 0.3 m/s: in a 4 min I-80
    # transitional run the share of lateral motion above 15 deg fell from 25 % to 6 %, the rest
    # being SUMO's unbounded slide of a vehicle stopped at the end of the auxiliary lane (the bound
    # applies only while lane is left ahead). Tighter (0 + 0.05 * speed) jams the merge: ramp
    # vehicles cannot get in. On the motorway (over 20 m/s) it never binds.
    max_speed_lat_standing: float = 0.05
    max_speed_lat_factor: float = 0.1
    # Std (m) of a profile's preferred offset from the lane centre.
    offset_std_m: float = 0.2
    # SL2015's lateral imperfection (lcSigma): a slow random wander about the chosen place.
    sigma_range: tuple[float, float] = (0.2, 0.5)


LATERAL = LateralTuning()


def _lateral(
    rng: np.random.Generator,
    width_m: float,
    lane_width_m: float,
    max_speed_lat: tuple[float, float],
    accel_lat: tuple[float, float],
) -> dict[str, str]:
    """A profile's lateral behaviour: how fast it changes lanes and where in its lane it drives."""
    # Each driver keeps its own place in the lane (latAlignment as a number: metres from the
    # centre), as real drivers do: highD's lane keepers are 0.24 m (p50) / 0.60 m (p90) from the
    # centre; |N(0, 0.3)| has p50 0.20 and p90 0.49, and the wobble of lane keeping adds the rest.
    # Never closer than 0.3 m to a marking, or the lane-change counter would see line touches.
    room = max(0.0, 0.5 * (lane_width_m - width_m) - 0.3)
    offset = float(np.clip(rng.normal(0.0, LATERAL.offset_std_m), -room, room))
    return {
        # m/s and m/s^2: SL2015 accelerates sideways at lcAccelLat up to maxSpeedLat and brakes
        # again before the new lane's centre, so a 3.75 m change at 0.8 m/s and 0.35 m/s^2 takes
        # 2 * 2.3 s ramping + 1.5 s cruising, about 6 s (highD: median 6.2 s).
        "maxSpeedLat": _fmt(rng.uniform(*max_speed_lat)),
        "lcAccelLat": _fmt(rng.uniform(*accel_lat)),
        "lcMaxSpeedLatStanding": _fmt(LATERAL.max_speed_lat_standing),
        "lcMaxSpeedLatFactor": _fmt(LATERAL.max_speed_lat_factor),
        "latAlignment": _fmt(offset),
        "lcSigma": _fmt(rng.uniform(*LATERAL.sigma_range)),
        # Eagerness to hold that place rather than drift for small speed gains (default 1): the
        # old twin's lane keepers wandered up to 1.1-1.4 m (p90) from the centre.
        "lcSublane": _fmt(rng.uniform(2.0, 4.0)),
        # Reluctance to straddle a marking for a speed gain (default 0).
        "lcLaneDiscipline": _fmt(rng.uniform(0.5, 1.0)),
    }


def _car_profile(rng: np.random.Generator, regime: Regime, lane_width_m: float) -> dict[str, str]:
    german = regime.road == "motorway"
    tau = rng.uniform(*(MOTORWAY_CAR_TAU_S if german else (0.8, 1.6)))  # s, desired time headway
    width = float(np.clip(rng.normal(1.8, 0.08), 1.6, 2.0))  # m
    # Ranges are chosen around SUMO's defaults so that the mean driver is an ordinary one and the
    # tails are the timid and the assertive drivers that make real lane-change data varied.
    attrs = {
        "vClass": "passenger",
        "length": _fmt(np.clip(rng.normal(4.7, 0.45), 3.8, 5.8)),  # m
        "width": _fmt(width),
        "minGap": _fmt(rng.uniform(1.5, 3.0)),  # m, bumper gap at standstill
        "accel": _fmt(np.clip(rng.normal(2.6, 0.4), 1.6, 3.6)),  # m/s^2
        "decel": _fmt(np.clip(rng.normal(4.5, 0.5), 3.5, 5.5)),  # m/s^2, comfortable braking
        "sigma": _fmt(rng.uniform(0.2, 0.7)),  # Krauss driver imperfection
        "tau": _fmt(tau),
        "actionStepLength": _action_step(rng, tau),
        "lcStrategic": _fmt(rng.uniform(0.5, 2.0)),
        "lcCooperative": _fmt(rng.uniform(0.5, 1.0)),
        "lcAssertive": _fmt(rng.uniform(0.8, 1.6)),
        # No pushy drivers: with lcPushy > 0, SL2015 makes the pushed neighbour dodge by up to a
        # sublane in one 0.1 s step (ten times more lateral jumps of ~0.9 m) and causes collisions.
        "lcPushy": "0.000",
        "lcImpatience": _fmt(rng.uniform(0.0, 0.8)),
    }
    if german:
        attrs.update(
            # Desired speed = speedFactor * 120 km/h. highD's cars at 120 km/h (recordings 30, 36,
            # 43: mean speed per track) drive 25.4 / 31.5 / 35.6 m/s at p10 / p50 / p90; the
            # profile means N(0.95, 0.08) and the spread within a profile (0.05) give desired
            # speeds of 27.5 / 31.7 / 35.9 m/s, and the slower traffic ahead pulls the low end down.
            speedFactor=f"normc({_fmt(rng.normal(1.02, 0.08))},0.050,0.6,1.4)",
            # highD has 0.23 lane changes per vehicle-km (`trajpred compare`). Without passing
            # on the right, SL2015's Krauss drivers seldom changed (0.16 per vehicle-km with
            # lcSpeedGain 1-3 and lcKeepRight 0.5-1.5) and needed 2-4 each to reach 0.19. The
            # IDM's gentler accelerations leave more drivers stuck behind slower ones: 1-2.5 each
            # give 0.24 per vehicle-km in a 30 min run (2-4: 0.35), trucks still keeping right.
            lcSpeedGain=_fmt(rng.uniform(1.0, 2.5)),
            lcKeepRight=_fmt(rng.uniform(1.0, 2.5)),
            lcAssertive=_fmt(rng.uniform(*MOTORWAY_CAR_ASSERTIVE)),
        )
    else:
        attrs.update(
            speedFactor=f"normc({_fmt(rng.normal(1.05, 0.06))},{_fmt(rng.uniform(0.04, 0.10))},0.6,1.5)",
            lcSpeedGain=_fmt(rng.uniform(0.2, 1.2)),
            lcKeepRight=_fmt(rng.uniform(0.3, 1.5)),
            # US drivers pass on either side: SL2015's default (0.1) makes speed-gain changes to the
            # right ten times less likely than to the left; 0.3-1 is closer to symmetric.
            lcSpeedGainRight=_fmt(rng.uniform(0.3, 1.0)),
        )
    # Cars: 0.6-1.0 m/s and 0.25-0.5 m/s^2 spread the change's duration over highD's 4-9 s.
    attrs.update(_lateral(rng, width, lane_width_m, (0.7, 1.4), (0.2, 0.5)))
    return attrs


def _truck_profile(rng: np.random.Generator, regime: Regime, lane_width_m: float) -> dict[str, str]:
    tau = rng.uniform(*(MOTORWAY_TRUCK_TAU_S if regime.road == "motorway" else (1.3, 2.0)))
    width = 2.5
    attrs = {
        "vClass": "truck",
        "length": _fmt(np.clip(rng.normal(12.0, 3.0), 7.5, 18.0)),
        "width": _fmt(width),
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
        "lcImpatience": _fmt(rng.uniform(0.0, 0.3)),
    }
    if regime.road == "motorway":
        attrs.update(
            # EU trucks are governed to 90 km/h (25 m/s) and limited to 80 km/h in Germany; highD's
            # trucks drive 21.4 / 23.7 / 25.5 m/s (p10 / p50 / p90). The governor is the vehicle's
            # top speed, so a speedFactor above 1 makes every truck drive at its own.
            # Set 1.2 m/s above highD's speeds: Krauss's dawdling (sigma) costs that much.
            maxSpeed=_fmt(np.clip(rng.normal(24.8, 1.5), 22.0, 27.0)),
            speedFactor="1.200",
            # highD's trucks spend 80 % of the time in the right lane and overtake slower trucks
            # in the middle one; the twin's keep to the right (97 %) even with these values.
            lcSpeedGain=_fmt(rng.uniform(0.3, 1.5)),
            lcKeepRight=_fmt(rng.uniform(0.5, 1.5)),
        )
    # Trucks turn slower than cars.
    attrs.update(_lateral(rng, width, lane_width_m, (0.5, 0.8), (0.2, 0.35)))
    return attrs


def _moto_profile(rng: np.random.Generator, regime: Regime, lane_width_m: float) -> dict[str, str]:
    tau = rng.uniform(0.8, 1.2)
    width = 0.9
    attrs = {
        "vClass": "motorcycle",
        "length": _fmt(rng.uniform(2.0, 2.4)),
        "width": _fmt(width),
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
        "lcImpatience": "0.500",
    }
    attrs.update(_lateral(rng, width, lane_width_m, (0.8, 1.2), (0.4, 0.7)))
    return attrs


def _idm(rng: np.random.Generator, family: str) -> dict[str, str]:
    """IDM parameters replacing Krauss's: accel a (m/s^2), decel b (m/s^2, the comfortable braking
    the IDM aims for, not its bound), delta the free-road exponent; no sigma (the IDM does not
    dawdle). Ranges chosen with `trajpred compare` on motorway runs against highD. On the sparse
    motorway before the interaction calibration, cars' a of 0.6-1.6 m/s^2 gave an a_y persistence of
    0.67 / 0.31 at 1 / 3 s (highD 0.69 / 0.40), 0.8-1.8 left |a_y| at half of highD's, 0.4-1.0
    raised the lane changes by 40 %. In the denser traffic since (MOTORWAY_DEPART_POS) 0.6-1.6 held
    only 0.66 / 0.22 and 0.4-1.0 gives 0.70 / 0.29 at highD's rate of changes (default hour)."""
    accel, decel = {"car": ((0.4, 1.0), (1.5, 3.0)), "truck": ((0.3, 0.7), (1.0, 2.0))}.get(
        family, ((1.2, 2.2), (2.0, 3.0))
    )
    return {
        "carFollowModel": "IDM",
        "accel": _fmt(rng.uniform(*accel)),
        "decel": _fmt(rng.uniform(*decel)),
        # delta 8 tightens the gaps near the desired speed a little (gap p50 -4 %) but cuts the
        # a_y persistence at 3 s from 0.19 to 0.12 (15 min runs): kept at the IDM's 4.
        "delta": "4",
        "sigma": "0.000",
    }


FAMILY_MIX = {"car": "drivers_car", "truck": "drivers_truck", "moto": "drivers_moto"}
"""Ids of the per-family vTypeDistributions (the motorway inserts trucks in the right lane)."""


def driver_profiles(
    regime: Regime, seed: int, size: PopulationSize = PopulationSize(), lane_width_m: float = 3.6576
) -> list[tuple[str, float, dict[str, str]]]:
    """Samples the driver profiles: (type id, probability within the mix, vType attributes).

    lane_width_m (m) bounds each profile's offset from the lane centre.
    """
    rng = np.random.default_rng(seed)
    car_share = 1.0 - regime.truck_share - regime.moto_share
    families = (
        ("car", size.cars, car_share, _car_profile),
        ("truck", size.trucks, regime.truck_share, _truck_profile),
        ("moto", size.motos, regime.moto_share, _moto_profile),
    )
    profiles = []
    for family, count, share, sample in families:
        if share <= 0:
            continue
        for k in range(count):
            attrs = sample(rng, regime, lane_width_m)
            attrs.update(laneChangeModel="SL2015", carFollowModel="Krauss")
            if regime.car_following == "IDM":
                attrs.update(_idm(rng, family))
            profiles.append((f"{family}_{k}", share / count, attrs))
    return profiles


SLICE_S = 60.0
"""Flows are written in slices of this many seconds, so that demand can change over a run."""

EXIT_DEPART_LANES = (0, 1, 2)
"""SUMO lanes (0 = rightmost) where vehicles bound for the off-ramp are inserted: the right part
of the road, as drivers about to exit would be; from anywhere they would have to cross up to
five lanes in 800 m, and their weaving alone jams the road."""


MOTORWAY_DEPART_POS = "last"
"""Where motorway vehicles are inserted: behind the last vehicle of their lane. From the edge's
start ('base') an IDM driver needs a gap long enough to enter at speed: of 1,066 vehicles due in
16.5 min SUMO inserted 648, mostly at low speed (21 s lost each), so the road held 7 veh/km/lane
whatever the demand, and followers kept twice highD's gaps."""

MOTORWAY_TYPE_PARAMS = {
    # SUMO's driver-state device: errors in the perceived gap and speed difference, an
    # Ornstein-Uhlenbeck process scaled by 1 - awareness. The IDM alone has no noise; in the
    # denser traffic its platoons cruise at |a_y| p50 0.06 m/s^2 (highD 0.23). Awareness 0.8 with
    # noise 1.0 gives 0.09 in the default hour; 0.75 gave 0.13 but 1.6 x the abandoned manoeuvres
    # (15 min runs), 0.3 gave 0.59 and seven times highD's lane changes.
    "has.driverstate.device": "true",
    "device.driverstate.errorNoiseIntensityCoefficient": "1.0",
    "device.driverstate.initialAwareness": "0.8",
    "device.driverstate.minAwareness": "0.8",
}
"""<param> children of every motorway vType (the I-80 regimes get none)."""


def demand_factor(regime: Regime, t_s: float) -> float:
    """Multiplier of the regime's flows at simulated time t_s: constant through the warm-up, then
    linear from demand_start to demand_end over the recorded minutes."""
    progress = min(max((t_s - regime.warmup_s) / max(regime.minutes * 60.0, 1e-9), 0.0), 1.0)
    return regime.demand_start + (regime.demand_end - regime.demand_start) * progress


def _streams(regime: Regime) -> list[tuple[str, str, str, float]]:
    """(route, vType or distribution, SUMO depart lane, veh/h at factor 1) of every flow."""
    if regime.road == "motorway":
        cars = regime.mainline_veh_h * (1.0 - regime.truck_share)
        # Trucks are inserted in the right lane (SUMO lane 0), where highD's trucks drive; cars
        # on the least occupied lanes, which the 500 m upstream sorts out before the segment
        # ('random' lanes changed nothing measurable).
        return [
            ("motorway", FAMILY_MIX["car"], "free", cars),
            ("motorway", FAMILY_MIX["truck"], "0", regime.mainline_veh_h * regime.truck_share),
        ]
    through = 1.0 - regime.exit_share
    # 'free' spreads through traffic over the least occupied lanes; ramp vehicles start on the
    # ramp's only lane.
    streams = [
        ("main_through", DRIVER_MIX, "free", regime.mainline_veh_h * through),
        ("ramp_through", DRIVER_MIX, "0", regime.ramp_veh_h * through),
        ("ramp_exit", DRIVER_MIX, "0", regime.ramp_veh_h * regime.exit_share),
    ]
    for lane in EXIT_DEPART_LANES:
        share = regime.mainline_veh_h * regime.exit_share / len(EXIT_DEPART_LANES)
        streams.append(("main_exit", DRIVER_MIX, str(lane), share))
    return streams


def write_routes(regime: Regime, path: Path, seed: int, end_s: float, layout: NetworkLayout | None = None) -> Path:
    """Writes vehicle types and flows (departures in [0, end_s) s) for one regime; returns path.

    layout: the network the regime runs on (default: I-80's).
    """
    layout = layout or NetworkLayout()
    root = ET.Element("routes")
    profiles = driver_profiles(regime, seed, lane_width_m=layout.lane_width_m)
    if regime.road == "motorway":
        # One distribution per family, so that each family's flow has its own depart lane.
        for family, mix_id in FAMILY_MIX.items():
            members = [(t, pr, at) for t, pr, at in profiles if t.split("_", 1)[0] == family]
            if members:
                mix = ET.SubElement(root, "vTypeDistribution", id=mix_id)
                for type_id, _, attrs in members:
                    vtype = ET.SubElement(mix, "vType", id=type_id, probability=f"{1.0 / len(members):.6f}", **attrs)
                    for key, value in MOTORWAY_TYPE_PARAMS.items():
                        ET.SubElement(vtype, "param", key=key, value=value)
    else:
        mix = ET.SubElement(root, "vTypeDistribution", id=DRIVER_MIX)
        for type_id, probability, attrs in profiles:
            ET.SubElement(mix, "vType", id=type_id, probability=f"{probability:.6f}", **attrs)
    for route_id, edges in layout.routes.items():
        ET.SubElement(root, "route", id=route_id, edges=" ".join(edges))

    streams = _streams(regime)
    n_slices = max(1, int(np.ceil(end_s / SLICE_S)))
    for k in range(n_slices):
        begin, end = k * SLICE_S, min((k + 1) * SLICE_S, end_s)
        factor = demand_factor(regime, 0.5 * (begin + end))
        for n, (route_id, type_id, depart_lane, veh_h) in enumerate(streams):
            rate = veh_h * factor / 3600.0  # veh/s
            if rate <= 0:
                continue
            ET.SubElement(
                root,
                "flow",
                id=f"{route_id}.{k}.{n}",
                type=type_id,
                route=route_id,
                begin=_fmt(begin),
                end=_fmt(end),
                period=f"exp({rate:.6f})",  # Poisson arrivals: exponential gaps, mean 1 / rate s
                departLane=depart_lane,
                departSpeed="max",
                **({"departPos": MOTORWAY_DEPART_POS} if regime.road == "motorway" else {}),
            )
    ET.indent(root)
    path = Path(path)
    ET.ElementTree(root).write(path, encoding="UTF-8", xml_declaration=True)
    return path
