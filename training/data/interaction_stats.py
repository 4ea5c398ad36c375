"""Interactions between vehicles: leaders, headways and the gaps a lane change goes into.

Pure numpy on the flat steps of training/data/driving_stats.py (every 10 Hz step of every track of
a set, tracks one after another). A step is a *point* on its recording's road at its frame: its
lane (app.core.road.current_lane of the 0.5 s smoothed x, as driving_stats), the longitudinal
positions of its front and rear bumper, and its forward speed v_y.

Bumpers, the same for every reader. Track.y is not the same point of the vehicle in every reader
(`y_reference`):

- highD (training/data/highd.py) puts y at the centre of the bounding box, whose extent along the
  road is Track.length_m: front = y + length / 2, rear = y - length / 2.
- NGSIM files (training/data/ngsim.py, Local_Y) hold the front centre of the vehicle, and so does the
  SUMO twin written as NGSIM (SUMO's position is the front bumper): front = y, rear = y - length.

Every distance below is between bumpers, so that the two readers measure the same thing.

Neighbours. At one frame of one recording, the vehicle *ahead* of a point in a lane is the point of
that lane, other than itself, with the smallest front position greater than the point's front; the
vehicle *behind* is the one with the largest front position at or below it. The point's own lane
gives its *leader* (ahead) and *follower* (behind); a neighbouring lane gives the *lead* and the
*lag* vehicle a lane change into it meets. Every point is sorted once by (recording, frame, lane,
front) into one key; each query is then one np.searchsorted over all of them (`LaneIndex`).

Gaps (m), bumper to bumper, negative while the two overlap along the road (side by side):

- gap to the leader, and lead gap: rear of the vehicle ahead - front of the point;
- lag gap: rear of the point - front of the vehicle behind.

A neighbour counts only within range_m (the gap at most range_m). Recordings see a stretch of road
(highD about 420 m, the twin's motorway 900 m), so near its ends a vehicle within range may be out of
view: a query counts only if the whole range lies in view. The view of a recording is taken as
[lowest front, highest front] over all its points; ahead, the vehicle in range has its rear at most
range_m past the point's front, so its front at most range_m + the recording's longest vehicle past
it: the query is in view if that lies at or below the highest front. Behind, the front of the
vehicle in range is at least the point's rear - range_m: in view if that lies at or above the
lowest front.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from training.data.highd import DIRECTIONS
from training.data.tracks import Recording

Y_FRONT = "front"
"""Track.y is the front centre of the vehicle (NGSIM's Local_Y; the SUMO twin)."""
Y_CENTRE = "centre"
"""Track.y is the centre of the vehicle (highD's bounding box)."""


def y_reference(recording: Recording) -> str:
    """Which point of its vehicles a Recording's y is, when its reader does not say: Y_CENTRE for
    highD's reader, else Y_FRONT.

    highD's reader names its recordings '<prefix>#upper' / '<prefix>#lower' (training/data/highd.py);
    everything else comes from the NGSIM reader or the twin, whose y is the front centre.
    """
    _, sep, direction = recording.source.rpartition("#")
    return Y_CENTRE if sep and direction in DIRECTIONS.values() else Y_FRONT


@dataclass
class Points:
    """Every step of a set as a point on its road; per-step arrays (N,) in the flat order of
    driving_stats.Steps, per-recording arrays (R,)."""

    recording: np.ndarray  # (N,) int, index of the step's recording
    frame: np.ndarray  # (N,) int, frame number (0.1 s) within the recording
    lane: np.ndarray  # (N,) int, current lane (0 leftmost)
    front: np.ndarray  # (N,) m, longitudinal position of the front bumper
    rear: np.ndarray  # (N,) m, of the rear bumper (front - length)
    speed: np.ndarray  # (N,) m/s, forward speed v_y
    view_lo: np.ndarray  # (R,) m, lowest front position of the recording
    view_hi: np.ndarray  # (R,) m, highest front position
    longest: np.ndarray  # (R,) m, longest vehicle of the recording

    def __len__(self) -> int:
        return int(self.front.shape[0])


def build_points(
    recordings: Sequence[Recording],
    tracks: Sequence[tuple[int, int]],
    lane: np.ndarray,
    speed: np.ndarray,
    references: Sequence[str] | None = None,
) -> Points:
    """The points of the flat steps of `tracks` ((recording index, track index) each, in flat order,
    as driving_stats.Steps.tracks), with their lane (N,) int and forward speed (N,) m/s.

    references: Y_FRONT or Y_CENTRE per recording, the point of the vehicle its y is (as a reader
    declares it); None: y_reference of each recording."""
    n_rec = len(recordings)
    if references is None:
        references = [y_reference(recording) for recording in recordings]
    if len(references) != n_rec or not set(references) <= {Y_FRONT, Y_CENTRE}:
        raise ValueError(f"references must be {Y_FRONT!r} or {Y_CENTRE!r}, one per recording, got {references!r}")
    longest = np.zeros(n_rec)  # m
    centred = [reference == Y_CENTRE for reference in references]
    rec_parts, frame_parts, front_parts, rear_parts = [], [], [], []
    for r, t in tracks:
        tr = recordings[r].tracks[t]
        n = len(tr)
        # m, front bumper - y: the box's half length for highD, 0 where y is the front already
        ahead = 0.5 * tr.length_m if centred[r] else 0.0
        front = np.asarray(tr.y, dtype=np.float64) + ahead
        rec_parts.append(np.full(n, r, dtype=np.int64))
        frame_parts.append(tr.first_frame + np.arange(n, dtype=np.int64))
        front_parts.append(front)
        rear_parts.append(front - tr.length_m)
        longest[r] = max(longest[r], tr.length_m)
    recording = np.concatenate(rec_parts) if rec_parts else np.zeros(0, dtype=np.int64)
    frame = np.concatenate(frame_parts) if frame_parts else np.zeros(0, dtype=np.int64)
    front = np.concatenate(front_parts) if front_parts else np.zeros(0)
    rear = np.concatenate(rear_parts) if rear_parts else np.zeros(0)
    view_lo = np.full(n_rec, np.inf)
    view_hi = np.full(n_rec, -np.inf)
    np.minimum.at(view_lo, recording, front)
    np.maximum.at(view_hi, recording, front)
    return Points(
        recording=recording,
        frame=frame,
        lane=np.asarray(lane, dtype=np.int64),
        front=front,
        rear=rear,
        speed=np.asarray(speed, dtype=np.float64),
        view_lo=view_lo,
        view_hi=view_hi,
        longest=longest,
    )


class LaneIndex:
    """The points sorted once by (recording, frame, lane, front), for neighbour queries.

    Each (recording, frame, lane) is a *group*, numbered densely in sorted order; the sort key is
    group * span + (front - lowest front), span exceeding every front's range, so one float key
    orders groups and then positions, and np.searchsorted finds a position within its group. With
    a million groups and a span of a kilometre the key stays below 1e9 m: float64 resolves 1e-7 m.
    """

    def __init__(self, points: Points) -> None:
        self.points = points
        self._lanes = int(points.lane.max()) + 1 if len(points) else 1
        self._frames = int(points.frame.max()) + 1 if len(points) else 1
        raw = self._raw_group(points.recording, points.frame, points.lane)
        self._groups, dense = np.unique(raw, return_inverse=True)  # (G,) sorted raw ids; (N,)
        self._base = float(points.front.min()) if len(points) else 0.0
        self._span = float(points.front.max() - self._base) + 1.0 if len(points) else 1.0
        key = dense * self._span + (points.front - self._base)
        self.order = np.argsort(key, kind="stable")  # (N,) flat index of each sorted point
        self._key = key[self.order]  # (N,) sorted keys
        self._dense = dense[self.order]  # (N,) group of each sorted point

    def _raw_group(self, recording: np.ndarray, frame: np.ndarray, lane: np.ndarray) -> np.ndarray:
        return (recording.astype(np.int64) * self._frames + frame) * self._lanes + lane

    def around(self, i: np.ndarray, lane: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(ahead, behind): flat indices (K,) of the vehicles nearest ahead of and behind points
        i (K,) in lanes lane (K,) at the points' frames (module docstring), -1 where that lane has
        none. A point is never its own neighbour."""
        p = self.points
        i = np.asarray(i, dtype=np.int64)
        lane = np.asarray(lane, dtype=np.int64)
        n = self._key.shape[0]
        ahead = np.full(i.shape, -1, dtype=np.int64)
        behind = np.full(i.shape, -1, dtype=np.int64)
        if n == 0 or i.size == 0:
            return ahead, behind
        raw = self._raw_group(p.recording[i], p.frame[i], lane)
        g = np.minimum(np.searchsorted(self._groups, raw), self._groups.size - 1)
        # A lane no point is in holds nobody (and its raw id could name another frame's group).
        exists = (self._groups[g] == raw) & (lane >= 0) & (lane < self._lanes)
        # The same arithmetic as the sorted keys: a point queried in its own lane finds its own key.
        key = g * self._span + (p.front[i] - self._base)
        right = np.searchsorted(self._key, key, side="right")  # first sorted point further ahead
        a = np.minimum(right, n - 1)
        ok = exists & (right < n) & (self._dense[a] == g)
        ahead[ok] = self.order[a[ok]]
        b = right - 1
        b = np.where((b >= 0) & (self.order[np.maximum(b, 0)] == i), b - 1, b)  # skip the point itself
        bb = np.maximum(b, 0)
        ok = exists & (b >= 0) & (self._dense[bb] == g)
        behind[ok] = self.order[bb[ok]]
        return ahead, behind

    def in_view_ahead(self, i: np.ndarray, range_m: float) -> np.ndarray:
        """(K,) bool: a vehicle within range_m ahead of points i would be in view (module docstring)."""
        p = self.points
        r = p.recording[i]
        return p.front[i] + range_m + p.longest[r] <= p.view_hi[r]

    def in_view_behind(self, i: np.ndarray, range_m: float) -> np.ndarray:
        """(K,) bool: a vehicle within range_m behind points i would be in view."""
        p = self.points
        r = p.recording[i]
        return p.rear[i] - range_m >= p.view_lo[r]


@dataclass
class Following:
    """Car following: each moving step (F,) with a leader within range, and what was counted."""

    follower: np.ndarray  # (F,) int, flat index of the step
    leader: np.ndarray  # (F,) int, flat index of its leader's step at the same frame
    gap_m: np.ndarray  # (F,) m, rear of the leader - front of the follower
    headway_s: np.ndarray  # (F,) s, front of the leader - front of the follower, over the follower's v_y
    time_gap_s: np.ndarray  # (F,) s, gap_m over the follower's v_y
    speed_diff_mps: np.ndarray  # (F,) m/s, v_y of the leader - v_y of the follower
    moving_in_view: int  # moving steps whose range ahead lies in view: the steps looked at


def following(index: LaneIndex, range_m: float, min_speed_mps: float) -> Following:
    """The leader of every step moving faster than min_speed_mps (v_y) whose range ahead is in view,
    where one is within range_m in its own lane."""
    p = index.points
    i = np.flatnonzero(p.speed > min_speed_mps)
    i = i[index.in_view_ahead(i, range_m)]
    leader, _ = index.around(i, p.lane[i])
    has = leader >= 0
    gap = np.where(has, p.rear[leader] - p.front[i], np.inf)
    near = gap <= range_m
    f, lead, gap = i[near], leader[near], gap[near]
    v = p.speed[f]
    return Following(
        follower=f,
        leader=lead,
        gap_m=gap,
        headway_s=(p.front[lead] - p.front[f]) / v,
        time_gap_s=gap / v,
        speed_diff_mps=p.speed[lead] - v,
        moving_in_view=int(i.size),
    )


def side_gaps(index: LaneIndex, i: np.ndarray, lane: np.ndarray, range_m: float) -> tuple[np.ndarray, np.ndarray]:
    """(lead, lag) gaps (K,) m of points i (K,) in lanes lane (K,): +inf where no vehicle is within
    range_m on that side, NaN where that side's range is not in view (module docstring)."""
    p = index.points
    i = np.asarray(i, dtype=np.int64)
    ahead, behind = index.around(i, lane)
    lead = np.where(ahead >= 0, p.rear[ahead] - p.front[i], np.inf)
    lag = np.where(behind >= 0, p.rear[i] - p.front[behind], np.inf)
    lead = np.where(lead <= range_m, lead, np.inf)
    lag = np.where(lag <= range_m, lag, np.inf)
    lead = np.where(index.in_view_ahead(i, range_m), lead, np.nan)
    lag = np.where(index.in_view_behind(i, range_m), lag, np.nan)
    return lead, lag


def beside_keepers(
    points: Points, keeping: np.ndarray, lane_count: np.ndarray, every_steps: int
) -> tuple[np.ndarray, np.ndarray]:
    """(i, lane): the samples (K,) for the gaps beside lane keepers. Keeping steps (N,) bool on
    frames that are multiples of every_steps (once per every_steps per vehicle), each once per
    adjacent lane that exists (lane_count (N,) lanes of the step's road)."""
    s = np.flatnonzero(keeping & (points.frame % every_steps == 0))
    lane = points.lane[s]
    left, right = s[lane > 0], s[lane < lane_count[s] - 1]
    i = np.concatenate((left, right))
    return i, np.concatenate((points.lane[left] - 1, points.lane[right] + 1))
