"""Driving statistics of recordings, to compare a simulated twin with real traffic.

Pure numpy on Recordings (training/data/tracks.py): 10 Hz tracks, x lateral (m, growing to the
right from the road's left edge), y longitudinal (m, direction of travel). Every statistic is
computed on all tracks of two or more steps, all recordings of a set pooled; a *step* is one
10 Hz sample of one track. Percentiles are numpy's (linear interpolation); a statistic with
nothing to measure is None. The thresholds are StatsConfig's, saved with the results.

Kinematics of every step (StatsConfig.smooth_steps = 5):

- xs, ys (m): x and y smoothed by a centred moving average of 5 samples (0.5 s), the window
  shrinking symmetrically near a track's ends (as labels.centred_moving_average): it divides
  white position noise by sqrt(5) and barely touches a lane change (its peak lateral speed loses
  under 1 %).
- v_x, v_y (m/s): centred differences of xs and ys over one step each side, one-sided at a
  track's first and last step. v_x > 0 moves right; v_y is the forward speed.
- a_x (m/s^2): the same centred difference of v_x smoothed by the same moving average.
- heading (deg) = atan2(|v_x|, v_y): 0 driving straight along the road, 90 sliding sideways
  while standing (above 90 if v_y < 0).
- the current lane: app.core.road.current_lane of xs; its centre is half-way between its lines.

Counts: vehicles (distinct vehicle ids per recording), tracks, steps, vehicle-hours (sum of each
track's (T - 1) * 0.1 s), vehicle-km (sum of each track's y[-1] - y[0]).

1. Lane changes: labels.find_lane_changes with the default LabelConfig (marking crossings of the
   1.1 s smoothed x, each lane settled for 1 s on both sides), one event per marking crossed;
   per vehicle and per vehicle-km.
2. Lateral-motion duration (s) of a lane change: the maximal run of consecutive steps whose
   lateral speed towards the new lane (v_x for a change right, -v_x left) exceeds
   lc_speed_mps = 0.1 m/s and which holds the crossing (the step with the larger such speed of
   the two steps around the crossing). Its length is the time between the 0.1 m/s crossings of
   the speed at its two ends, each interpolated linearly between the steps around it. A run
   that reaches the first or last step of its track is censored (its length is not known) and
   left out; so is an event whose speed at the crossing is not above 0.1 m/s ("no_motion"). A
   double change whose lateral speed never dropped below 0.1 m/s between its crossings gives
   both of its events the same run. p10 / p50 / p90 over events.
3. Peak lateral speed (m/s): the largest lateral speed towards the new lane within that run;
   peak lateral acceleration (m/s^2): the largest |a_x| within it. Percentiles over the same
   events.
4. Heading while moving laterally: over the steps with |v_x| > moving_speed_mps = 0.2 m/s, the
   heading's p50 / p90 / p99 (deg) and the share of them above 15 deg and above 30 deg. Crab
   share: of the steps with v_y > crab_min_speed_mps = 1 m/s (moving forward: below that
   standing vehicles, item 5, would dominate a ratio to v_y), the share with
   |v_x| > 0.3 * v_y (a heading above 16.7 deg).
5. Lateral motion while nearly standing: the steps with v_y < standing_speed_mps = 2 m/s
   (standing and creeping, including a negative v_y); their share of all steps, the share of them
   with |v_x| > 0.2 m/s, and the mean |v_x| (m/s) over all of them.
6. Manoeuvres started and abandoned. An *episode* is a maximal run of steps of one track whose
   lateral speed in one direction exceeds abandon_speed_mps = 0.2 m/s, lasting at least
   abandon_min_s = 1 s (10 steps), in which
   - xs moves at least abandon_min_move_m = 0.5 m in that direction (first to last step), and
   - xs ends at least abandon_min_offset_m = 0.5 m from the centre of the vehicle's *home lane*
     at its first step, on the side of its motion (a vehicle re-centring itself in its lane is no
     manoeuvre), and
   - that side of the home lane is a lane marking, not the road's edge (towards a neighbouring
     lane).
   The home lane is the lane of the latest settled run of labels.py's rule (the 1.1 s smoothed x
   0.5 m inside one lane for 1 s) begun at or before that step, or the current lane before the
   track's first such run: a vehicle that touched the next lane and comes back is returning home,
   which is not a second manoeuvre.
   It is *completed* if a lane change of that track in that direction crosses its marking between
   the episode's first step and abandon_follow_s = 3 s after its last step, and *abandoned*
   otherwise. Not counted: episodes whose track ends less than 3 s after them (outcome unknown:
   "censored"), and episodes starting within keep_crossing_margin_s = 3 s after a crossing of
   the track (a change settling into its new lane). A vehicle that crosses the line and comes
   back before settling for 1 s has no lane change (labels.py) and so abandoned its manoeuvre.
   Reported: abandoned per vehicle-km, and abandoned / (abandoned + lane changes).
7. Lateral jitter within a lane (m): on *keeping* steps (below), x minus its centred moving
   average over jitter_window_steps = 25 steps (2.5 s), raw x: measurement noise and weaving
   both count. Only steps whose whole 2.5 s window lies inside the track and on keeping steps are
   used. Per track with at least jitter_min_steps = 50 (5 s) such steps: the root mean square of
   that residual; p10 / p50 / p90 over those tracks, and the RMS pooled over all their steps.
8. Offset from the lane centre while keeping (m): |xs - centre of the current lane| on keeping
   steps, p50 / p90 over steps. A step is *keeping* unless it lies within 3 s (30 steps) of a
   lane change's crossing step or within keep_run_margin_s = 1 s of its lateral-motion run
   (item 2, censored runs included): slow changes move for longer than 3 s on either side.
9. Speed (m/s): p10 / p50 / p90 and mean of v_y over all steps (a time-weighted distribution).
10. Longitudinal acceleration (m/s^2): a_y, the centred difference of v_y smoothed by the same
    moving average (as a_x), on steps not nearly standing (item 5). |a_y| p50 / p90, and its
    persistence: the Pearson correlation of a_y at a step with a_y accel_lags_s = 1 s and 3 s
    later on the same track (both steps not standing). Drivers who hold an acceleration for
    seconds make constant acceleration a good predictor; a correlation near 0 makes it a bad one.

Interactions (training/data/interaction_stats.py defines leaders, bumper-to-bumper gaps, the range
and the view; every gap is between bumpers, whichever point of the vehicle the reader's y is):

11. Following: over the steps with v_y > follow_min_speed_mps = 5 m/s whose range ahead is in
    view, the share with a leader (the nearest vehicle ahead in the same lane at the same frame)
    within interaction_range_m = 100 m, and over those: the gap to the leader (m), the time
    headway (s, front of the leader - front of the follower, over the follower's v_y), the time gap
    (s, the gap over the follower's v_y: what a car-following model's tau sets) and the speed
    difference v_y(leader) - v_y(follower) (m/s, positive when the leader pulls away); p10 / p50 /
    p90 over steps.
12. Gaps a lane change goes into: at each change's crossing step (item 1), the lead gap and the lag
    gap (m) in its target lane (the lane it crosses into), over the changes whose range on that
    side is in view: the share with no vehicle within 100 m, and p10 / p50 / p90 of the gaps of
    the others. Every change counts, whatever its speed.
13. The same gaps beside lane keepers, the comparison for item 12: keeping steps (item 8) on frames
    that are multiples of gap_sample_s = 1 s (once a second per vehicle), each in both adjacent
    lanes where the road has them.

Speed: everything is computed on one flat array of all steps (moving averages by cumulative
sums, runs by comparing neighbours); only the lane-change detector and the per-event runs loop in
Python; the neighbours of items 11-13 come from one sort of all steps and np.searchsorted, so a
whole data set's statistics take seconds, not minutes (docs/PERFORMANCE.md, "Reading the data").
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np

from app.core import road
from app.core.contract import DT_S, RIGHT
from training.data.interaction_stats import LaneIndex, beside_keepers, build_points, following, side_gaps
from training.data.labels import (
    LabelConfig,
    find_lane_changes,
    settled_lane,  # the detector's own rule, not a copy
)
from training.data.tracks import Recording


@dataclass(frozen=True)
class StatsConfig:
    """Thresholds of the driving statistics; the module docstring defines each."""

    smooth_steps: int = 5  # centred moving average of positions before differencing (0.5 s)
    lc_speed_mps: float = 0.1  # lateral speed towards the new lane bounding a change's motion
    moving_speed_mps: float = 0.2  # |v_x| above which a step moves laterally (heading)
    heading_thresholds_deg: tuple[float, ...] = (15.0, 30.0)
    crab_ratio: float = 0.3  # |v_x| > crab_ratio * v_y is a crab step
    crab_min_speed_mps: float = 1.0  # ... among steps with v_y above this
    standing_speed_mps: float = 2.0  # v_y below this is nearly standing
    standing_lateral_mps: float = 0.2  # |v_x| above this while nearly standing slides sideways
    abandon_speed_mps: float = 0.2
    abandon_min_s: float = 1.0
    abandon_min_move_m: float = 0.5
    abandon_min_offset_m: float = 0.5
    abandon_follow_s: float = 3.0
    keep_crossing_margin_s: float = 3.0  # steps this close to a crossing are not keeping
    keep_run_margin_s: float = 1.0  # nor this close to a change's lateral-motion run
    jitter_window_steps: int = 25  # centred moving average the jitter is measured around (2.5 s)
    jitter_min_steps: int = 50  # keeping steps a track needs to get a jitter value (5 s)
    accel_lags_s: tuple[float, ...] = (1.0, 3.0)  # lags of the acceleration's persistence
    interaction_range_m: float = 100.0  # a leader, lead or lag vehicle counts within this gap
    follow_min_speed_mps: float = 5.0  # v_y above which a step is following (item 11)
    gap_sample_s: float = 1.0  # lane keepers' adjacent gaps sampled this often per vehicle (item 13)
    labels: LabelConfig = field(default_factory=LabelConfig)

    def __post_init__(self) -> None:
        for name in ("smooth_steps", "jitter_window_steps"):
            value = getattr(self, name)
            if value < 1 or value % 2 == 0:
                raise ValueError(f"{name} must be a positive odd number, got {value}")
        if self.interaction_range_m <= 0:
            raise ValueError(f"interaction_range_m must be > 0, got {self.interaction_range_m}")
        if _steps(self.gap_sample_s) < 1:
            raise ValueError(f"gap_sample_s must be at least one step ({DT_S} s), got {self.gap_sample_s}")


def _steps(seconds: float) -> int:
    return int(round(seconds / DT_S))


# ----------------------------------------------------------------------------------------------
# Flat arrays: every step of every track, tracks one after another


@dataclass
class Steps:
    """Every step of every track of a set, concatenated; all arrays (N,)."""

    first: np.ndarray  # int, flat index of the first step of the step's track
    last: np.ndarray  # int, flat index of its last step
    track: np.ndarray  # int, index of the track in Steps.tracks
    x: np.ndarray  # m, as recorded
    xs: np.ndarray  # m, smoothed (moving average of smooth_steps)
    vx: np.ndarray  # m/s
    vy: np.ndarray  # m/s
    ax: np.ndarray  # m/s^2
    ay: np.ndarray  # m/s^2
    lane: np.ndarray  # int, current lane of xs (0 leftmost)
    lane_count: np.ndarray  # int, lanes of the step's road
    centre: np.ndarray  # m, centre of the current lane
    home_lane: np.ndarray  # int, the lane last settled in (item 6), else the current lane
    home_centre: np.ndarray  # m, centre of the home lane
    offsets: np.ndarray  # (tracks + 1,) int, flat index of each track's first step, then N
    tracks: list[tuple[int, int]]  # (recording index, track index) of each track

    def __len__(self) -> int:
        return int(self.x.shape[0])


def moving_average(v: np.ndarray, offsets: np.ndarray, steps: int) -> np.ndarray:
    """Centred moving average (N,) of flat v over `steps` samples (odd) within each track.

    offsets: (tracks + 1,) flat index of each track's first sample, then N. Near a track's ends
    the window shrinks symmetrically, exactly as labels.centred_moving_average does per track.
    """
    v = np.asarray(v, dtype=np.float64)
    n = v.shape[0]
    if n == 0 or steps == 1:
        return v.copy()
    h = steps // 2
    lengths = np.diff(offsets)
    # Relative to each track's first value: a cumulative sum over millions of positions of
    # hundreds of metres would otherwise lose precision.
    base = np.repeat(v[offsets[:-1]], lengths)
    csum = np.concatenate(([0.0], np.cumsum(v - base)))
    out = np.empty(n)
    if n > 2 * h:  # full windows by slicing; the ones that reach past a track's end are redone below
        out[h : n - h] = (csum[2 * h + 1 :] - csum[: n - 2 * h]) / steps
    near = np.concatenate([(offsets[:-1, None] + np.arange(h)).ravel(), (offsets[1:, None] - 1 - np.arange(h)).ravel()])
    near = np.unique(np.clip(near, 0, n - 1))
    track = np.searchsorted(offsets, near, side="right") - 1
    half = np.minimum(np.minimum(near - offsets[track], offsets[track + 1] - 1 - near), h)
    out[near] = (csum[near + half + 1] - csum[near - half]) / (2 * half + 1)
    return out + base


def centred_difference(v: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Time derivative (N,) per second of flat v: centred inside each track, one-sided at its
    ends, 0 for a track of one sample. offsets as in moving_average."""
    n = v.shape[0]
    out = np.zeros(n)
    if n >= 3:
        out[1:-1] = (v[2:] - v[:-2]) / (2 * DT_S)
    lengths = np.diff(offsets)
    first, last = offsets[:-1], offsets[1:] - 1
    out[first[lengths == 1]] = 0.0
    s, e = first[lengths >= 2], last[lengths >= 2]
    out[s] = (v[s + 1] - v[s]) / DT_S
    out[e] = (v[e] - v[e - 1]) / DT_S
    return out


def build_steps(recordings: Sequence[Recording], config: StatsConfig | None = None) -> Steps:
    """The flat kinematics of every track of two or more steps (module docstring)."""
    config = config or StatsConfig()
    keys: list[tuple[int, int]] = []
    x_parts, y_parts = [], []
    roads: list[tuple[np.ndarray, int]] = []  # (markings, steps) of each recording
    for r, recording in enumerate(recordings):
        markings = road.validate_markings(recording.road.markings_array())
        chosen = [(t, tr) for t, tr in enumerate(recording.tracks) if len(tr) >= 2]
        keys.extend((r, t) for t, _ in chosen)
        x_parts.extend(np.asarray(tr.x, dtype=np.float64) for _, tr in chosen)
        y_parts.extend(np.asarray(tr.y, dtype=np.float64) for _, tr in chosen)
        roads.append((markings, sum(len(tr) for _, tr in chosen)))
    lengths = np.array([a.shape[0] for a in x_parts], dtype=np.int64)
    offsets = np.concatenate(([0], np.cumsum(lengths))).astype(np.int64)
    x = np.concatenate(x_parts) if x_parts else np.zeros(0)
    y = np.concatenate(y_parts) if y_parts else np.zeros(0)
    first = np.repeat(offsets[:-1], lengths)
    last = np.repeat(offsets[1:] - 1, lengths)
    xs = moving_average(x, offsets, config.smooth_steps)
    ys = moving_average(y, offsets, config.smooth_steps)
    vx = centred_difference(xs, offsets)
    vy = centred_difference(ys, offsets)
    ax = centred_difference(moving_average(vx, offsets, config.smooth_steps), offsets)
    ay = centred_difference(moving_average(vy, offsets, config.smooth_steps), offsets)
    x_label = moving_average(x, offsets, config.labels.smooth_steps)  # as the lane-change detector
    lane = np.zeros(x.shape[0], dtype=np.int64)
    lane_count = np.zeros(x.shape[0], dtype=np.int64)
    centre = np.zeros(x.shape[0])
    settled = np.zeros(x.shape[0], dtype=np.int64)
    home_centre = np.zeros(x.shape[0])
    start = 0
    for markings, n in roads:  # the tracks are grouped by recording, in order
        part = slice(start, start + n)
        lane[part] = road.current_lane(xs[part], markings)
        lane_count[part] = markings.size - 1
        centre[part] = road.lane_centres(markings)[lane[part]]
        settled[part] = settled_lane(x_label[part], markings, config.labels.margin_m)
        start += n
    home_lane = _home_lane(settled, lane, first, config.labels.min_dwell_steps)
    start = 0
    for markings, n in roads:
        part = slice(start, start + n)
        home_centre[part] = road.lane_centres(markings)[home_lane[part]]
        start += n
    return Steps(
        first=first,
        last=last,
        track=np.repeat(np.arange(lengths.size), lengths),
        x=x,
        xs=xs,
        vx=vx,
        vy=vy,
        ax=ax,
        ay=ay,
        lane=lane,
        lane_count=lane_count,
        centre=centre,
        home_lane=home_lane,
        home_centre=home_centre,
        offsets=offsets,
        tracks=keys,
    )


def _home_lane(settled: np.ndarray, lane: np.ndarray, first: np.ndarray, min_steps: int) -> np.ndarray:
    """(N,) the lane of the latest settled run (min_steps or more steps settled in one lane, as
    labels.py confirms a lane) that started at or before each step in its track; where the track
    has none yet, the current lane."""
    n = settled.shape[0]
    if n == 0:
        return lane.copy()
    i = np.arange(n)
    change = (i == first) | (settled != np.concatenate(([-2], settled[:-1])))
    run_start = np.flatnonzero(change)
    run_length = np.diff(np.concatenate((run_start, [n])))
    confirmed = run_start[(settled[run_start] >= 0) & (run_length >= min_steps)]
    k = np.searchsorted(confirmed, i, side="right") - 1
    latest = confirmed[np.maximum(k, 0)]
    known = (k >= 0) & (latest >= first)
    return np.where(known, settled[latest], lane)


def runs(mask: np.ndarray, first: np.ndarray, last: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(starts, ends): flat indices of the first and last step of each run of True in mask,
    runs broken at track boundaries; both (R,) int, in order."""
    i = np.arange(mask.shape[0])
    mask = np.asarray(mask, dtype=bool)
    before = np.concatenate(([False], mask[:-1])) & (i > first)
    after = np.concatenate((mask[1:], [False])) & (i < last)
    return np.flatnonzero(mask & ~before), np.flatnonzero(mask & ~after)


def _mark_intervals(n: int, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(n,) bool, True on every flat index within some [lo, hi] (inclusive)."""
    diff = np.zeros(n + 1, dtype=np.int64)
    np.add.at(diff, lo, 1)
    np.add.at(diff, hi + 1, -1)
    return np.cumsum(diff[:-1]) > 0


def _any_in(sorted_points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(K,) bool: some of sorted_points lies within [lo, hi] (inclusive), per interval."""
    return np.searchsorted(sorted_points, hi, side="right") > np.searchsorted(sorted_points, lo, side="left")


# ----------------------------------------------------------------------------------------------
# The statistics


def _percentiles(values: np.ndarray, qs: Iterable[int], unit: str) -> dict:
    values = np.asarray(values, dtype=np.float64)
    return {f"p{q}_{unit}": (float(np.percentile(values, q)) if values.size else None) for q in qs}


def _share(part: int | np.integer, whole: int | np.integer) -> float | None:
    return float(part) / float(whole) if whole else None


@dataclass
class LaneChangeMotion:
    """Per lane change (E,): its lateral-motion run (item 2) and peaks (item 3)."""

    crossing: np.ndarray  # int, flat index of the crossing step
    direction: np.ndarray  # int, +1 right, -1 left
    run_start: np.ndarray  # int, flat index of the run's first step; -1: no motion at the crossing
    run_end: np.ndarray  # int, its last step; -1: none
    duration_s: np.ndarray  # float, NaN where censored or no motion
    peak_speed_mps: np.ndarray  # float, NaN where censored or no motion
    peak_accel_mps2: np.ndarray  # float, NaN where censored or no motion


def lane_change_motion(
    steps: Steps, crossing: np.ndarray, direction: np.ndarray, config: StatsConfig
) -> LaneChangeMotion:
    """The lateral-motion run, duration and peaks of each lane change (items 2 and 3)."""
    e = crossing.shape[0]
    run_start = np.full(e, -1, dtype=np.int64)
    run_end = np.full(e, -1, dtype=np.int64)
    duration = np.full(e, np.nan)
    peak_v = np.full(e, np.nan)
    peak_a = np.full(e, np.nan)
    thr = config.lc_speed_mps
    for sign in (1, -1):
        chosen = np.flatnonzero(direction == sign)
        if chosen.size == 0:
            continue
        speed = sign * steps.vx  # (N,) m/s towards the new lane
        starts, ends = runs(speed > thr, steps.first, steps.last)
        for k in chosen:
            c = int(crossing[k])
            anchor = c if speed[c] >= speed[c - 1] else c - 1  # crossing_index >= 1 always
            if speed[anchor] <= thr:
                continue
            j = int(np.searchsorted(starts, anchor, side="right")) - 1
            s0, e0 = int(starts[j]), int(ends[j])
            run_start[k], run_end[k] = s0, e0
            if s0 == steps.first[s0] or e0 == steps.last[e0]:
                continue  # the motion began before the track or ends after it: censored
            t_up = (s0 - 1) + (thr - speed[s0 - 1]) / (speed[s0] - speed[s0 - 1])
            t_down = e0 + (speed[e0] - thr) / (speed[e0] - speed[e0 + 1])
            duration[k] = (t_down - t_up) * DT_S
            peak_v[k] = speed[s0 : e0 + 1].max()
            peak_a[k] = np.abs(steps.ax[s0 : e0 + 1]).max()
    return LaneChangeMotion(crossing, direction, run_start, run_end, duration, peak_v, peak_a)


def keeping_mask(steps: Steps, motion: LaneChangeMotion, config: StatsConfig) -> np.ndarray:
    """(N,) bool: the steps that keep their lane (item 8's definition)."""
    n = len(steps)
    c = motion.crossing
    margin = _steps(config.keep_crossing_margin_s)
    lo = [np.maximum(steps.first[c], c - margin)]
    hi = [np.minimum(steps.last[c], c + margin)]
    found = motion.run_start >= 0
    s0, e0 = motion.run_start[found], motion.run_end[found]
    widen = _steps(config.keep_run_margin_s)
    lo.append(np.maximum(steps.first[s0], s0 - widen))
    hi.append(np.minimum(steps.last[e0], e0 + widen))
    return ~_mark_intervals(n, np.concatenate(lo).astype(np.int64), np.concatenate(hi).astype(np.int64))


def abandoned_manoeuvres(steps: Steps, crossing: np.ndarray, direction: np.ndarray, config: StatsConfig) -> dict:
    """Episodes towards a neighbouring lane and their outcome (item 6), as counts."""
    order = np.argsort(crossing, kind="stable")
    all_crossings = crossing[order]
    follow = _steps(config.abandon_follow_s)
    settle = _steps(config.keep_crossing_margin_s)
    counts = {"episodes": 0, "completed": 0, "abandoned": 0, "censored": 0, "after_crossing": 0}
    for sign in (1, -1):
        speed = sign * steps.vx
        starts, ends = runs(speed > config.abandon_speed_mps, steps.first, steps.last)
        long_enough = ends - starts + 1 >= _steps(config.abandon_min_s)
        s0, e0 = starts[long_enough], ends[long_enough]
        moved = sign * (steps.xs[e0] - steps.xs[s0]) >= config.abandon_min_move_m
        off_centre = sign * (steps.xs[e0] - steps.home_centre[s0]) >= config.abandon_min_offset_m
        lane = steps.home_lane[s0]
        towards_lane = lane < steps.lane_count[s0] - 1 if sign == 1 else lane > 0
        episode = moved & off_centre & towards_lane
        s0, e0 = s0[episode], e0[episode]
        known = e0 + follow <= steps.last[e0]
        settling = _any_in(all_crossings, np.maximum(steps.first[s0], s0 - settle), s0)
        same_way = np.sort(crossing[direction == sign])
        completed = _any_in(same_way, s0, np.minimum(e0 + follow, steps.last[e0]))
        counts["episodes"] += int(s0.size)
        counts["after_crossing"] += int(np.sum(settling))
        counted = ~settling
        counts["censored"] += int(np.sum(counted & ~known & ~completed))
        counts["completed"] += int(np.sum(counted & completed))
        counts["abandoned"] += int(np.sum(counted & known & ~completed))
    return counts


def acceleration_persistence(steps: Steps, moving: np.ndarray, lag_s: float) -> float | None:
    """Pearson correlation of a_y at a step and lag_s later on the same track, over the pairs
    whose two steps are both `moving` (N,) bool (item 10); None with fewer than 2 pairs or when
    a_y does not vary (vehicles holding their speed: no correlation to speak of)."""
    lag = _steps(lag_s)
    i = np.flatnonzero(moving)
    i = i[i + lag <= steps.last[i]]
    i = i[moving[i + lag]]
    now, later = steps.ay[i], steps.ay[i + lag]
    if i.size < 2 or np.std(now) < 1e-9 or np.std(later) < 1e-9:
        return None
    return float(np.corrcoef(now, later)[0, 1])


def lateral_jitter(steps: Steps, keeping: np.ndarray, config: StatsConfig) -> tuple[np.ndarray, float | None]:
    """(per-track RMS (K,) m of x around its moving average on keeping steps, pooled RMS): item 7."""
    n = len(steps)
    w = config.jitter_window_steps
    half = w // 2
    residual = steps.x - moving_average(steps.x, steps.offsets, w)
    i = np.arange(n)
    inside = (i - half >= steps.first) & (i + half <= steps.last)
    # Whole window on keeping steps: no non-keeping step within +-half (window inside the track).
    bad = np.concatenate(([0], np.cumsum(~keeping)))
    lo, hi = np.clip(i - half, 0, n), np.clip(i + half + 1, 0, n)
    valid = inside & (bad[hi] - bad[lo] == 0)
    n_tracks = len(steps.tracks)
    count = np.bincount(steps.track[valid], minlength=n_tracks)
    square = np.bincount(steps.track[valid], weights=residual[valid] ** 2, minlength=n_tracks)
    enough = count >= config.jitter_min_steps
    per_track = np.sqrt(square[enough] / count[enough])
    pooled = float(np.sqrt(square[enough].sum() / count[enough].sum())) if enough.any() else None
    return per_track, pooled


def _gap_summary(lead: np.ndarray, lag: np.ndarray) -> dict:
    """Items 12-13 for lead and lag gaps (K,) m as interaction_stats.side_gaps gives them (+inf: no
    vehicle within range, NaN: not in view)."""
    out: dict = {}
    for side, gaps in (("lead", lead), ("lag", lag)):
        seen = gaps[~np.isnan(gaps)]
        out[f"{side}_in_view"] = int(seen.size)
        out[f"share_no_{side}"] = _share(np.sum(np.isinf(seen)), seen.size)
        out[side] = _percentiles(seen[np.isfinite(seen)], (10, 50, 90), "m")
    return out


@dataclass
class DrivingStats:
    """summary: JSON-ready numbers (module docstring); distributions: the samples behind them
    (for plots), each a 1-D float array."""

    summary: dict
    distributions: dict[str, np.ndarray]


def driving_stats(
    recordings: Sequence[Recording], config: StatsConfig | None = None, references: Sequence[str] | None = None
) -> DrivingStats:
    """All statistics of the module docstring for one set of recordings. references: the point of
    the vehicle each recording's y is, "front" or "centre" (interaction_stats.build_points)."""
    config = config or StatsConfig()
    recordings = list(recordings)
    steps = build_steps(recordings, config)
    n = len(steps)

    # 1. Lane changes, as flat crossing indices.
    crossing, direction, to_lane = [], [], []
    for k, (r, t) in enumerate(steps.tracks):
        markings = recordings[r].road.markings_array()
        for e in find_lane_changes(
            recordings[r].tracks[t], markings, recording_index=r, track_index=t, config=config.labels
        ):
            crossing.append(int(steps.offsets[k]) + e.crossing_index)
            direction.append(1 if e.direction == RIGHT else -1)
            to_lane.append(e.to_lane)
    crossing = np.asarray(crossing, dtype=np.int64)
    direction = np.asarray(direction, dtype=np.int64)
    to_lane = np.asarray(to_lane, dtype=np.int64)

    pieces = [(recordings[r].tracks[t], r) for r, t in steps.tracks]
    vehicles = len({(r, int(tr.vehicle_id)) for tr, r in pieces})
    vehicle_km = float(sum(tr.y[-1] - tr.y[0] for tr, _ in pieces)) / 1000.0
    vehicle_h = float(sum(len(tr) - 1 for tr, _ in pieces)) * DT_S / 3600.0
    n_changes = int(crossing.size)

    # 2-3. The lateral motion of each change.
    motion = lane_change_motion(steps, crossing, direction, config)
    measured = ~np.isnan(motion.duration_s)
    no_motion = motion.run_start < 0

    # 4. Heading while moving laterally; crab steps.
    abs_vx = np.abs(steps.vx)
    moving = abs_vx > config.moving_speed_mps
    heading = np.degrees(np.arctan2(abs_vx[moving], steps.vy[moving]))
    forward = steps.vy > config.crab_min_speed_mps
    crab = forward & (abs_vx > config.crab_ratio * steps.vy)

    # 5. Nearly standing.
    standing = steps.vy < config.standing_speed_mps
    sliding = standing & (abs_vx > config.standing_lateral_mps)

    # 6. Abandoned manoeuvres.
    episodes = abandoned_manoeuvres(steps, crossing, direction, config)

    # 7-8. Keeping a lane.
    keeping = keeping_mask(steps, motion, config)
    jitter, jitter_pooled = lateral_jitter(steps, keeping, config)
    offset = np.abs(steps.xs[keeping] - steps.centre[keeping])

    # 10. Longitudinal acceleration.
    rolling = ~standing
    summary_accel = {
        "steps": int(rolling.sum()),
        **_percentiles(np.abs(steps.ay[rolling]), (50, 90), "mps2"),
        **{f"persistence_{lag:g}s": acceleration_persistence(steps, rolling, lag) for lag in config.accel_lags_s},
    }

    # 11-13. Interactions.
    points = build_points(recordings, steps.tracks, steps.lane, steps.vy, references)
    index = LaneIndex(points)
    reach = config.interaction_range_m
    follow = following(index, reach, config.follow_min_speed_mps)
    change_lead, change_lag = side_gaps(index, crossing, to_lane, reach)
    beside, beside_lane = beside_keepers(points, keeping, steps.lane_count, _steps(config.gap_sample_s))
    keep_lead, keep_lag = side_gaps(index, beside, beside_lane, reach)

    summary = {
        "counts": {
            "recordings": len(recordings),
            "tracks": len(steps.tracks),
            "vehicles": vehicles,
            "steps": n,
            "vehicle_hours": vehicle_h,
            "vehicle_km": vehicle_km,
        },
        "lane_changes": {
            "total": n_changes,
            "left": int(np.sum(direction == -1)),
            "right": int(np.sum(direction == 1)),
            "per_vehicle": _share(n_changes, vehicles),
            "per_vehicle_km": n_changes / vehicle_km if vehicle_km > 0 else None,
        },
        "lane_change_motion": {
            "measured": int(measured.sum()),
            "censored": int(np.sum(~measured & ~no_motion)),
            "no_motion": int(no_motion.sum()),
            "duration": _percentiles(motion.duration_s[measured], (10, 50, 90), "s"),
            "peak_lateral_speed": _percentiles(motion.peak_speed_mps[measured], (10, 50, 90), "mps"),
            "peak_lateral_accel": _percentiles(motion.peak_accel_mps2[measured], (10, 50, 90), "mps2"),
        },
        "heading_moving_laterally": {
            "steps": int(moving.sum()),
            "share_of_steps": _share(moving.sum(), n),
            **_percentiles(heading, (50, 90, 99), "deg"),
            **{
                f"share_above_{limit:g}deg": _share(np.sum(heading > limit), heading.size)
                for limit in config.heading_thresholds_deg
            },
        },
        "crab": {"steps_forward": int(forward.sum()), "share": _share(crab.sum(), forward.sum())},
        "standing": {
            "steps": int(standing.sum()),
            "share_of_steps": _share(standing.sum(), n),
            "share_sliding": _share(sliding.sum(), standing.sum()),
            "mean_abs_vx_mps": float(abs_vx[standing].mean()) if standing.any() else None,
        },
        "abandoned": {
            **episodes,
            "per_vehicle_km": episodes["abandoned"] / vehicle_km if vehicle_km > 0 else None,
            "share": _share(episodes["abandoned"], episodes["abandoned"] + n_changes),
        },
        "jitter": {
            "tracks": int(jitter.size),
            **_percentiles(jitter, (10, 50, 90), "m"),
            "rms_m": jitter_pooled,
        },
        "keep_offset": {
            "steps": int(keeping.sum()),
            **_percentiles(offset, (50, 90), "m"),
        },
        "speed": {
            **_percentiles(steps.vy, (10, 50, 90), "mps"),
            "mean_mps": float(steps.vy.mean()) if n else None,
        },
        "longitudinal_accel": summary_accel,
        "following": {
            "moving_steps": follow.moving_in_view,
            "with_leader": int(follow.follower.size),
            "share_with_leader": _share(follow.follower.size, follow.moving_in_view),
            "gap": _percentiles(follow.gap_m, (10, 50, 90), "m"),
            "headway": _percentiles(follow.headway_s, (10, 50, 90), "s"),
            "time_gap": _percentiles(follow.time_gap_s, (10, 50, 90), "s"),
            "speed_diff": _percentiles(follow.speed_diff_mps, (10, 50, 90), "mps"),
        },
        "lane_change_gaps": {"changes": n_changes, **_gap_summary(change_lead, change_lag)},
        "keep_gaps": {"samples": int(beside.size), **_gap_summary(keep_lead, keep_lag)},
    }
    distributions = {
        "lane_change_duration_s": motion.duration_s[measured],
        "peak_lateral_speed_mps": motion.peak_speed_mps[measured],
        "peak_lateral_accel_mps2": motion.peak_accel_mps2[measured],
        "heading_moving_deg": heading,
        "keep_offset_m": offset,
        "jitter_m": jitter,
        "speed_mps": steps.vy.copy(),
        "gap_to_leader_m": follow.gap_m,
        "time_headway_s": follow.headway_s,
        "speed_diff_mps": follow.speed_diff_mps,
        "change_lead_gap_m": change_lead[np.isfinite(change_lead)],
        "change_lag_gap_m": change_lag[np.isfinite(change_lag)],
        "keep_lead_gap_m": keep_lead[np.isfinite(keep_lead)],
        "keep_lag_gap_m": keep_lag[np.isfinite(keep_lag)],
    }
    return DrivingStats(summary=summary, distributions=distributions)


def config_dict(config: StatsConfig) -> dict:
    """The configuration as saved beside the statistics."""
    return asdict(config)


# ----------------------------------------------------------------------------------------------
# The table

Row = tuple[str, tuple[str, ...], str]
"""One row of the printed table: label, path into a summary, format."""


def _percentile_rows(label: str, path: tuple[str, ...], qs: Iterable[int], unit: str, label_unit: str, fmt: str):
    return [(f"{label} p{q} ({label_unit})", (*path, f"p{q}_{unit}"), fmt) for q in qs]


def table_rows(config: StatsConfig | None = None) -> tuple[Row, ...]:
    """The printed table, every threshold in a label printed from the config the statistics used."""
    c = config or StatsConfig()
    reach = f"{c.interaction_range_m:g} m"
    rows: list[Row] = [
        ("vehicles", ("counts", "vehicles"), "{:,.0f}"),
        ("tracks", ("counts", "tracks"), "{:,.0f}"),
        ("steps (10 Hz)", ("counts", "steps"), "{:,.0f}"),
        ("vehicle-hours", ("counts", "vehicle_hours"), "{:,.1f}"),
        ("vehicle-km", ("counts", "vehicle_km"), "{:,.0f}"),
        ("lane changes", ("lane_changes", "total"), "{:,.0f}"),
        ("  per vehicle", ("lane_changes", "per_vehicle"), "{:.3f}"),
        ("  per vehicle-km", ("lane_changes", "per_vehicle_km"), "{:.3f}"),
        ("change motion measured", ("lane_change_motion", "measured"), "{:,.0f}"),
        *_percentile_rows("  duration", ("lane_change_motion", "duration"), (10, 50, 90), "s", "s", "{:.2f}"),
        *_percentile_rows(
            "  peak v_x", ("lane_change_motion", "peak_lateral_speed"), (10, 50, 90), "mps", "m/s", "{:.2f}"
        ),
        *_percentile_rows(
            "  peak |a_x|", ("lane_change_motion", "peak_lateral_accel"), (10, 50, 90), "mps2", "m/s2", "{:.2f}"
        ),
        (
            f"steps |v_x| > {c.moving_speed_mps:g} m/s (share)",
            ("heading_moving_laterally", "share_of_steps"),
            "{:.2%}",
        ),
        *_percentile_rows("  heading", ("heading_moving_laterally",), (50, 90, 99), "deg", "deg", "{:.2f}"),
        *(
            (f"  share > {limit:g} deg", ("heading_moving_laterally", f"share_above_{limit:g}deg"), "{:.2%}")
            for limit in c.heading_thresholds_deg
        ),
        (
            f"crab |v_x| > {c.crab_ratio:g} v_y (v_y > {c.crab_min_speed_mps:g})",
            ("crab", "share"),
            "{:.3%}",
        ),
        (f"standing v_y < {c.standing_speed_mps:g} m/s (share)", ("standing", "share_of_steps"), "{:.2%}"),
        (f"  of them |v_x| > {c.standing_lateral_mps:g} m/s", ("standing", "share_sliding"), "{:.2%}"),
        ("  mean |v_x| (m/s)", ("standing", "mean_abs_vx_mps"), "{:.3f}"),
        ("abandoned manoeuvres", ("abandoned", "abandoned"), "{:,.0f}"),
        ("  per vehicle-km", ("abandoned", "per_vehicle_km"), "{:.3f}"),
        ("  share of abandoned + changes", ("abandoned", "share"), "{:.2%}"),
        *_percentile_rows("jitter per track", ("jitter",), (10, 50, 90), "m", "m", "{:.3f}"),
        *_percentile_rows("offset from centre", ("keep_offset",), (50, 90), "m", "m", "{:.3f}"),
        *_percentile_rows("speed", ("speed",), (10, 50, 90), "mps", "m/s", "{:.2f}"),
        ("speed mean (m/s)", ("speed", "mean_mps"), "{:.2f}"),
        (
            f"|a_y| p50 (m/s2), v_y >= {c.standing_speed_mps:g} m/s",
            ("longitudinal_accel", "p50_mps2"),
            "{:.3f}",
        ),
        ("|a_y| p90 (m/s2)", ("longitudinal_accel", "p90_mps2"), "{:.3f}"),
        *(
            (f"a_y persistence, {lag:g} s", ("longitudinal_accel", f"persistence_{lag:g}s"), "{:.2f}")
            for lag in c.accel_lags_s
        ),
        (
            f"v_y > {c.follow_min_speed_mps:g} m/s: leader <= {reach} (share)",
            ("following", "share_with_leader"),
            "{:.2%}",
        ),
        *_percentile_rows("  gap to leader", ("following", "gap"), (10, 50, 90), "m", "m", "{:.1f}"),
        *_percentile_rows("  time headway", ("following", "headway"), (10, 50, 90), "s", "s", "{:.2f}"),
        *_percentile_rows("  time gap", ("following", "time_gap"), (10, 50, 90), "s", "s", "{:.2f}"),
        *_percentile_rows("  v_y leader - own", ("following", "speed_diff"), (10, 50, 90), "mps", "m/s", "{:.2f}"),
    ]
    for title, key in (
        ("lane changes, target lane", "lane_change_gaps"),
        (f"keepers, adjacent lanes every {c.gap_sample_s:g} s", "keep_gaps"),
    ):
        rows.append((f"{title}: lead in view", (key, "lead_in_view"), "{:,.0f}"))
        rows.append((f"  no lead <= {reach} (share)", (key, "share_no_lead"), "{:.2%}"))
        rows.extend(_percentile_rows("  lead gap", (key, "lead"), (10, 50, 90), "m", "m", "{:.1f}"))
        rows.append(("  lag in view", (key, "lag_in_view"), "{:,.0f}"))
        rows.append((f"  no lag <= {reach} (share)", (key, "share_no_lag"), "{:.2%}"))
        rows.extend(_percentile_rows("  lag gap", (key, "lag"), (10, 50, 90), "m", "m", "{:.1f}"))
    return tuple(rows)


def _get(summary: Mapping, path: tuple[str, ...]):
    value = summary
    for key in path:
        if not isinstance(value, Mapping) or key not in value:
            return None
        value = value[key]
    return value


def ratios(summary: Mapping, against: Mapping, config: StatsConfig | None = None) -> dict[str, float | None]:
    """summary / against for every row of the table, keyed by the row's dotted path."""
    out: dict[str, float | None] = {}
    for _, path, _ in table_rows(config):
        a, b = _get(summary, path), _get(against, path)
        out[".".join(path)] = float(a) / float(b) if a is not None and b else None
    return out


def format_comparison(summaries: Mapping[str, Mapping], config: StatsConfig | None = None) -> str:
    """The table: one column per set, side by side, and the ratio first / second for two sets.
    config: the one the summaries were computed with (default StatsConfig()), for the labels."""
    rows = table_rows(config)
    names = list(summaries)
    columns = [*names, f"{names[0]}/{names[1]}"] if len(names) == 2 else names
    width = max(12, *(len(c) + 2 for c in columns))
    label_width = max(len(label) for label, _, _ in rows) + 2
    lines = [" " * label_width + "".join(f"{c:>{width}}" for c in columns)]
    for label, path, fmt in rows:
        values = [_get(summaries[name], path) for name in names]
        cells = ["-" if v is None else fmt.format(v) for v in values]
        if len(names) == 2:
            a, b = values
            cells.append(f"{a / b:.2f}" if a is not None and b else "-")
        lines.append(f"{label:<{label_width}}" + "".join(f"{c:>{width}}" for c in cells))
    return "\n".join(lines)
