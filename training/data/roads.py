"""The roads of the NGSIM freeway data sets, as lane markings the core understands.

Markings are lateral positions in metres from the left edge of the road (NGSIM's Local_X origin),
growing to the right, leftmost line first; lane i of app.core.road lies between markings[i] and
markings[i + 1], so NGSIM's Lane_ID k is band k - 1. Both study areas have 12 ft lanes; the
recordings do not publish per-lane widths, and 12 ft is what their documentation and the paper
(3.66 m) state.

I-80 (Emeryville, eastbound): lanes 1-6 are the freeway (1 is the high-occupancy lane), lane 7 is
the on-ramp from Powell Street merging into the right side. 7 bands of 12 ft, 0 to 84 ft.

US-101 (Hollywood, southbound): lanes 1-5 are the freeway, lane 6 the auxiliary lane between the
Ventura Boulevard on-ramp and the Cahuenga Boulevard off-ramp, lane 7 that on-ramp and lane 8 that
off-ramp. The two ramps lie to the right of the auxiliary lane at different stretches of the road
(the on-ramp upstream, the off-ramp downstream), so they share one lateral band: the markings are
widened by one 12 ft lane to 7 bands, 0 to 84 ft. Vehicles on either ramp are thus on the road,
and a merge from the on-ramp or an exit onto the off-ramp is a crossing of the marking at 72 ft,
like any lane change. Lane_ID 8 then lies in band 7 (index 6), not band 8: code that needs lanes
takes them from x and these markings (as training.data.labels does), never from Lane_ID.

The SUMO twin's motorway (training/synth/network.py, `motorway_layout`) is no NGSIM road: a German
motorway carriageway shaped like highD's, 3 lanes of 3.75 m, 0 to 11.25 m. Its files are written
in the NGSIM format and named '...motorway...', which is how `guess_road` knows them.
"""

from __future__ import annotations

import os
import re

from app.core.road import validate_markings
from training.data.tracks import Road

FT_TO_M = 0.3048
"""Metres per international foot, the unit of every NGSIM length."""

LANE_WIDTH_M = 12 * FT_TO_M  # 3.6576 m


def _even_lanes(n_lanes: int) -> tuple[float, ...]:
    """Markings (n_lanes + 1,) m of n_lanes lanes of 12 ft from the left edge at 0 m."""
    # Rounded to the micrometre so that 3 * 3.6576 prints as 10.9728, not 10.972800000000001.
    return tuple(round(i * LANE_WIDTH_M, 6) for i in range(n_lanes + 1))


I80 = Road("i80", markings=_even_lanes(7))
"""I-80: 6 freeway lanes and the on-ramp / auxiliary lane on the right (Lane_ID 7), 12 ft each."""

US101 = Road("us101", markings=_even_lanes(7))
"""US-101: 5 freeway lanes, the auxiliary lane (6) and one band shared by the ramps (7 and 8)."""

MOTORWAY_LANE_WIDTH_M = 3.75
"""A German motorway lane (training/synth/network.py builds the twin's with the same width)."""

TWIN_MOTORWAY = Road("twin_motorway", markings=(0.0, 3.75, 7.5, 11.25))
"""The SUMO twin's highD-like motorway: 3 lanes of 3.75 m, lane 1 (leftmost) the fast lane."""

ROADS: dict[str, Road] = {"i80": I80, "us101": US101}
"""The NGSIM roads, by normalised name."""

TWIN_ROADS: dict[str, Road] = {"twinmotorway": TWIN_MOTORWAY}
"""Roads that only the SUMO twin drives (its I-80 is the NGSIM one), by normalised name."""

for _road in (*ROADS.values(), *TWIN_ROADS.values()):
    validate_markings(_road.markings)  # a typo above should fail at import, not in training


def _normalise(name: str) -> str:
    """'I-80', 'i80', 'US 101' -> 'i80', 'i80', 'us101': the spellings found in NGSIM exports."""
    return re.sub(r"[^0-9a-z]", "", name.lower())


def road_named(name: str) -> Road:
    """The known road called name (case, dashes, underscores and spaces ignored: 'I-80' is 'i80')."""
    known = {**ROADS, **TWIN_ROADS}
    road = known.get(_normalise(name))
    if road is None:
        raise ValueError(f"unknown road {name!r}; known roads: {', '.join(r.name for r in known.values())}")
    return road


def guess_road(path: str | os.PathLike) -> Road:
    """The twin's motorway if the file's name contains 'motorway', US-101 if it contains '101', else
    I-80 (the paper's road)."""
    # The name only, not the directories: '/data/run101/i80-0400.txt' is an I-80 file.
    name = os.path.basename(os.fspath(path)).lower()
    if "motorway" in name:
        return TWIN_MOTORWAY
    return US101 if "101" in name else I80
