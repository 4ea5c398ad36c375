"""Lane-change events from lane-marking crossings of the lateral position.

The recorded Lane_ID is never used: it is missing in simulated data, jumps at a different instant
than the position in NGSIM, and would tie the labels to one data source. Events come from the
lateral position and the lane markings alone, through app.core.road, so that the labels agree
with the lanes the service computes.

The rule (offline, so it may look ahead):

1. Smooth x with a centred moving average of LabelConfig.smooth_steps samples (1.1 s). A centred
   filter has no lag, and it leaves the zero crossing of a lane change that is symmetric about
   the line where it was; it divides the variance of white position noise by 11 (0.2 m of noise
   becomes about 0.06 m).
2. A step is *settled* in lane j when the smoothed x lies in lane j at least margin_m (0.5 m) away
   from both of its lines (the road's outer edges do not count, a vehicle cannot cross them).
   A *settled run* is min_dwell_s (1.0 s) or more of consecutive steps settled in one lane.
3. The sequence of lanes of the settled runs is the vehicle's lane history. Each time it changes,
   from lane a to lane b, the vehicle crossed every marking between them; one event is made per
   marking, so a double change without a second of settling in between is two events.
4. The crossing of a marking is the last time, between the end of the run in lane a and the start
   of the run in lane b, at which the smoothed x passes from the old side of that line to the new
   one: the moment after which it stays on the new side. Its time is interpolated linearly between
   the two steps around it.

5. The manoeuvre starts where the smoothed lateral speed towards the new lane last rose to
   LabelConfig.start_speed_mps (0.2 m/s) before the crossing: the speed is the centred difference
   of the smoothed x over speed_span_steps (1 s), and the event's lead_s is the time from that
   step to the crossing. Before it the vehicle drives as in its lane, and nothing in its own
   motion announces the change (training/data/windows.py uses it to cut the change labels).

Why this hysteresis: noise of 0.1-0.3 m around a line crosses it many times; it can neither reach
0.5 m into the other lane (after smoothing, several standard deviations away) nor stay there for a
second. A vehicle that touches the other lane and comes back is an aborted change, not an event
(SAE J2944 counts completed changes). A track that starts or ends during a change yields no event
for it, since the lane on one side was never settled: those are not known to be changes.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np

from app.core import road
from app.core.contract import DT_S, LEFT, RIGHT
from training.data.tracks import Recording, Track


@dataclass(frozen=True)
class LabelConfig:
    """Parameters of the crossing detector; see the module docstring for the rule."""

    smooth_steps: int = 11  # samples of the centred moving average (odd; 1.1 s at 10 Hz)
    margin_m: float = 0.5  # how far inside a lane the smoothed x must be to count as settled
    min_dwell_s: float = 1.0  # how long it must stay settled to confirm the lane
    start_speed_mps: float = 0.2  # lateral speed towards the new lane at which the manoeuvre starts
    speed_span_steps: int = 10  # the speed is the smoothed x's change over this many steps (1 s)

    def __post_init__(self) -> None:
        if self.smooth_steps < 1 or self.smooth_steps % 2 == 0:
            raise ValueError(f"smooth_steps must be a positive odd number, got {self.smooth_steps}")
        if self.margin_m < 0:
            raise ValueError(f"margin_m must be >= 0, got {self.margin_m}")
        if self.min_dwell_s < 0:
            raise ValueError(f"min_dwell_s must be >= 0, got {self.min_dwell_s}")
        if self.start_speed_mps <= 0:
            raise ValueError(f"start_speed_mps must be > 0, got {self.start_speed_mps}")
        if self.speed_span_steps < 2 or self.speed_span_steps % 2:
            raise ValueError(f"speed_span_steps must be an even number >= 2, got {self.speed_span_steps}")

    @property
    def min_dwell_steps(self) -> int:
        """Steps a settled run needs (at least one)."""
        return max(1, int(round(self.min_dwell_s / DT_S)))


@dataclass(frozen=True)
class LaneChangeEvent:
    """One crossing of one lane marking by one track."""

    recording_index: int  # index of the recording in the list the events were found in
    track_index: int  # index of the track in recording.tracks
    track_key: str  # Track.key, e.g. '831' or '831.1'
    vehicle_id: int
    crossing_index: int  # index into the track of the first step on the new side of the line
    crossing_time_s: float  # s since the track's first step, interpolated between two steps
    direction: int  # LEFT (towards smaller x) or RIGHT, from app.core.contract
    from_lane: int  # lane index (0 leftmost) before the crossing
    to_lane: int  # lane index after it, from_lane -+ 1
    lead_s: float = float("inf")  # s from the manoeuvre's start to the crossing (rule 5); inf: unknown

    @property
    def marking_index(self) -> int:
        """Index into the road's markings of the line crossed."""
        return max(self.from_lane, self.to_lane)


def centred_moving_average(x: np.ndarray, steps: int) -> np.ndarray:
    """Centred moving average of x (T,) over `steps` samples (odd); same shape, float64.

    Near the ends the window shrinks symmetrically (to one sample at the very first and last
    step), so that every output stays centred on its own sample and a ramp keeps its timing.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    if n == 0 or steps == 1:
        return x.copy()
    i = np.arange(n)
    half = np.minimum(np.minimum(i, n - 1 - i), steps // 2)
    csum = np.concatenate(([0.0], np.cumsum(x)))
    return (csum[i + half + 1] - csum[i - half]) / (2 * half + 1)


def manoeuvre_lead_s(
    xs: np.ndarray, crossing_index: int, crossing_time_s: float, direction: int, config: LabelConfig
) -> float:
    """Rule 5: s from the manoeuvre's start to the crossing, for smoothed lateral positions xs (T,) m.

    The start is the first step of the run of steps, ending at the crossing, whose lateral speed
    towards the new lane is at least config.start_speed_mps; inf if that run reaches back beyond
    what the track can tell (its first half speed span).
    """
    half = config.speed_span_steps // 2
    n = xs.shape[0]
    towards = 1.0 if direction == RIGHT else -1.0
    i = np.arange(half, min(crossing_index, n - half))  # steps with a centred speed
    if i.size == 0:
        return float("inf")
    speed = towards * (xs[i + half] - xs[i - half]) / (2 * half * DT_S)  # m/s towards the new lane
    slow = np.flatnonzero(speed < config.start_speed_mps)
    if slow.size == 0:
        return float("inf")
    start = int(i[slow[-1]]) + 1  # first step of the final fast run
    return max(crossing_time_s - start * DT_S, 0.0)


def settled_lane(xs: np.ndarray, markings: np.ndarray, margin_m: float) -> np.ndarray:
    """(T,) lane index where xs is settled (margin_m inside its lane), -1 elsewhere."""
    lane = road.current_lane(xs, markings)
    left_gap = xs - markings[lane]
    right_gap = markings[lane + 1] - xs
    # The outer edges of the road are not lines one crosses into another lane.
    left_gap = np.where(lane == 0, np.inf, left_gap)
    right_gap = np.where(lane == markings.size - 2, np.inf, right_gap)
    return np.where((left_gap >= margin_m) & (right_gap >= margin_m), lane, -1)


def _settled_runs(settled: np.ndarray, min_steps: int) -> list[tuple[int, int, int]]:
    """Runs (lane, first index, last index) of one settled lane lasting min_steps or more."""
    n = settled.shape[0]
    if n == 0:
        return []
    starts = np.flatnonzero(np.concatenate(([True], settled[1:] != settled[:-1])))
    ends = np.concatenate((starts[1:] - 1, [n - 1]))
    keep = (settled[starts] >= 0) & (ends - starts + 1 >= min_steps)
    return [(int(settled[s]), int(s), int(e)) for s, e in zip(starts[keep], ends[keep], strict=True)]


def find_lane_changes(
    track: Track,
    markings,
    *,
    recording_index: int = 0,
    track_index: int = 0,
    config: LabelConfig | None = None,
) -> list[LaneChangeEvent]:
    """Lane changes of one track, in time order (rule in the module docstring).

    markings: (M,) m, the road's lane lines, sorted. Returns one event per marking crossed.
    """
    config = config or LabelConfig()
    markings = road.validate_markings(markings)
    xs = centred_moving_average(track.x, config.smooth_steps)
    runs = _settled_runs(settled_lane(xs, markings, config.margin_m), config.min_dwell_steps)
    # Consecutive runs in one lane (an excursion towards a line that came back) merge into one
    # stay: (lane, first index of its first run, last index of its last run).
    stays: list[list[int]] = []
    for lane, start, end in runs:
        if stays and stays[-1][0] == lane:
            stays[-1][2] = end
        else:
            stays.append([lane, start, end])
    events: list[LaneChangeEvent] = []
    for (lane_a, _, end_a), (lane_b, start_b, _) in zip(stays[:-1], stays[1:], strict=True):
        step = 1 if lane_b > lane_a else -1
        direction = RIGHT if step == 1 else LEFT
        search_from = end_a
        for from_lane in range(lane_a, lane_b, step):
            to_lane = from_lane + step
            line = markings[max(from_lane, to_lane)]
            segment = xs[search_from : start_b + 1]
            # Same convention as road.current_lane: a position exactly on a line is right of it.
            new_side = segment >= line if step == 1 else segment < line
            entered = np.flatnonzero(~new_side[:-1] & new_side[1:])
            # The run in lane_b starts on the new side and the run in lane_a ended on the old one,
            # so at least one entry exists; the last one is the crossing that stuck.
            i = search_from + int(entered[-1]) + 1
            frac = (line - xs[i - 1]) / (xs[i] - xs[i - 1])
            crossing_time_s = float((i - 1 + frac) * DT_S)
            events.append(
                LaneChangeEvent(
                    recording_index=recording_index,
                    track_index=track_index,
                    track_key=track.key,
                    vehicle_id=int(track.vehicle_id),
                    crossing_index=i,
                    crossing_time_s=crossing_time_s,
                    direction=direction,
                    from_lane=from_lane,
                    to_lane=to_lane,
                    lead_s=manoeuvre_lead_s(xs, i, crossing_time_s, direction, config),
                )
            )
            # The next line of a double change is crossed at or after this step; xs[i - 1] is on
            # the old side of both lines.
            search_from = i - 1
    return events


def find_all_lane_changes(recordings: Iterable[Recording], config: LabelConfig | None = None) -> list[LaneChangeEvent]:
    """Lane changes of every track of every recording, ordered by recording, track and time."""
    events: list[LaneChangeEvent] = []
    for r, recording in enumerate(recordings):
        markings = road.validate_markings(recording.road.markings_array())
        for t, track in enumerate(recording.tracks):
            events.extend(find_lane_changes(track, markings, recording_index=r, track_index=t, config=config))
    return events
