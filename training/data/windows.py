"""Training windows: 5 s of history, the 5 s that followed, and the intention label.

A window is HISTORY_STEPS observed steps of one track followed by its HORIZON_STEPS future steps,
all inside one Track (tracks have no gaps, so a window never spans one). Windows end every
stride_steps steps (10, one a second, as the paper's training windows), counted from each track's
first complete window.

The intention label (keep / left / right) of a window ending at t_last (its last observed step,
s since the track's start):

    A window carries a lane change's direction when the change's marking crossing lies within
    the label lead after t_last, crossing time in (t_last, t_last + lead], and the lane the
    observer computes at t_last is still the change's from_lane. Every other window is keep.
    The lead is the event's own manoeuvre lead (training/data/labels.py, rule 5: from where its
    lateral speed towards the new lane reached 0.2 m/s), at most anticipation_s; with
    label_from_manoeuvre_start off it is anticipation_s for every event.

Why anticipation_s = 3.0 s by default: the lateral move of a lane change lasts about 4-5 s on
average in NGSIM studies (SL2015 changes in the SUMO twin last about 4 s) and crosses the line
near its middle, so the drift that announces a change starts some 2-2.5 s before the crossing;
3 s leaves room for slower changes. Why the manoeuvre's own lead as well: with a fixed 3 s, the
windows of the last second before a change starts were labelled as changes although they hold no
cue (in the SUMO twin the lateral motion starts about 2.2 s before the crossing); the first model
trained so learnt to raise false alarms on keep windows that look like them (macro-F1 0.56). A
window that ends earlier holds no lateral cue yet:
labelling it a change would teach the network to guess from noise and fill the change classes
with keep-like inputs. The paper recognises changes "seconds before" the crossing (its Fig. 6),
and the widely copied conv-social-pooling labels use a similar +-4 s. After the crossing the
vehicle is in its new lane, and heading for that lane's centre is what keep means (target lane =
current lane).

Why the lane gate: the observer's lane is app.core.road.current_lane of the app.core smoothed
last position, exactly what the service computes, and the target lane of a change is its
neighbour. Within a few tenths of a second of the crossing the smoothed last position can already
be over the line (or still short of it) while the centred offline estimate of the crossing says
otherwise. A window labelled left whose observed lane is already the new one would get a target
two lanes away; so such windows are keep, and, symmetrically, windows ending up to
crossing_grace_s (0.5 s) after the crossing whose observed lane is still the old one carry the
change. Either way target_lane is the lane the vehicle actually goes to.

time_to_crossing_s, event_id and event_direction name the event that set a change label; for
keep windows they name the next crossing within the future horizon, or NaN, -1 and -1 if there is
none. (So a keep window can have an event_direction: the change it precedes by more than
anticipation_s.)
"""

from __future__ import annotations

import functools
import json
import os
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from app.core import road
from app.core.contract import CONTRACT_VERSION, DT_S, HISTORY_STEPS, HORIZON_STEPS, INTENTIONS, KEEP
from app.core.features import current_lane_of, smooth_tracks
from app.core.surroundings import N_SURROUNDING, causal_speed, point_surroundings
from training.data.labels import LabelConfig, LaneChangeEvent, find_all_lane_changes
from training.data.tracks import Recording

FORMAT_VERSION = 2
"""Layout of the saved .npz; bump when fields change (2: surroundings)."""

SPLITS: tuple[str, ...] = ("train", "val", "test")

_EPS_S = 1e-9  # seconds; keeps closed bounds closed against rounding of step * DT_S
_SMOOTH_CHUNK = 8192  # windows smoothed per call: bounds the (chunk, T) temporaries


@dataclass(frozen=True)
class WindowConfig:
    """How windows are cut and labelled; saved into every WindowSet's meta."""

    stride_steps: int = 10  # steps between consecutive window ends (1 s, as in the paper)
    anticipation_s: float = 3.0  # a window ending this long before a crossing carries it (see above)
    label_from_manoeuvre_start: bool = True  # and only once the manoeuvre has started (see above)
    crossing_grace_s: float = 0.5  # after the crossing, while the observed lane is still the old one
    event_lead_s: float = 5.0  # event windows start this long before each crossing
    history_steps: int = HISTORY_STEPS
    horizon_steps: int = HORIZON_STEPS
    labels: LabelConfig = field(default_factory=LabelConfig)

    def __post_init__(self) -> None:
        if self.stride_steps < 1:
            raise ValueError(f"stride_steps must be >= 1, got {self.stride_steps}")
        if self.anticipation_s <= 0:
            raise ValueError(f"anticipation_s must be > 0, got {self.anticipation_s}")
        if self.crossing_grace_s < 0:
            raise ValueError(f"crossing_grace_s must be >= 0, got {self.crossing_grace_s}")
        if self.event_lead_s <= 0:
            raise ValueError(f"event_lead_s must be > 0, got {self.event_lead_s}")
        if self.history_steps < 3 or self.horizon_steps < 1:
            raise ValueError("need history_steps >= 3 (for the smoothing fit) and horizon_steps >= 1")


# The per-window arrays of a WindowSet, in save order; all have N rows.
_ARRAY_FIELDS: tuple[str, ...] = (
    "x_hist",
    "y_hist",
    "x_fut",
    "y_fut",
    "intention",
    "current_lane",
    "target_lane",
    "time_to_crossing_s",
    "event_id",
    "event_direction",
    "vehicle_key",
    "vehicle_id",
    "recording_index",
    "track_index",
    "end_frame",
    "road_index",
    "surroundings",
)


@dataclass(repr=False)
class WindowSet:
    """N labelled windows as parallel numpy arrays (one row per window)."""

    x_hist: np.ndarray  # (N, H) float64 m, lateral position of the observed steps, oldest first
    y_hist: np.ndarray  # (N, H) float64 m, longitudinal position
    x_fut: np.ndarray  # (N, F) float64 m, lateral position of the F steps after the last observed
    y_fut: np.ndarray  # (N, F) float64 m
    intention: np.ndarray  # (N,) int64, KEEP / LEFT / RIGHT (rule in the module docstring)
    current_lane: np.ndarray  # (N,) int64, observer's lane at the last observed step (0 leftmost)
    target_lane: np.ndarray  # (N,) int64, road.target_lane(current_lane, intention, markings)
    time_to_crossing_s: np.ndarray  # (N,) float64 s from the last observed step; NaN if none
    event_id: np.ndarray  # (N,) int64 index into the events list used to build; -1 if none
    event_direction: np.ndarray  # (N,) int64 LEFT / RIGHT of that event, -1 if none
    vehicle_key: np.ndarray  # (N,) str, Track.key ('831', or '831.1' for a piece after a gap)
    vehicle_id: np.ndarray  # (N,) int64
    recording_index: np.ndarray  # (N,) int64 index into sources
    track_index: np.ndarray  # (N,) int64 index into that recording's tracks
    end_frame: np.ndarray  # (N,) int64 frame number of the last observed step
    road_index: np.ndarray  # (N,) int64 index into roads
    # (N, H, N_SURROUNDING) float32, the vehicles around each observed step (app.core.surroundings):
    # every other vehicle of the recording seen at that frame
    surroundings: np.ndarray
    roads: list[np.ndarray] = field(default_factory=list)  # lane markings (M,) m of each road
    sources: list[str] = field(default_factory=list)  # file of each recording
    meta: dict = field(default_factory=dict)  # how the set was made (configs, contract version)

    def __len__(self) -> int:
        return int(self.intention.shape[0])

    def __repr__(self) -> str:
        classes = ", ".join(f"{name} {count}" for name, count in self.class_counts().items())
        return f"WindowSet({len(self)} windows: {classes}; {len(self.sources)} recordings)"

    def markings(self, i: int) -> np.ndarray:
        """Lane markings (M,) m of window i's road."""
        return self.roads[int(self.road_index[i])]

    def subset(self, mask_or_indices) -> WindowSet:
        """The windows picked by a boolean mask (N,) or an integer index array, in that order."""
        sel = np.asarray(mask_or_indices)
        if sel.dtype == bool and sel.shape != (len(self),):
            raise ValueError(f"boolean mask has shape {sel.shape}, expected ({len(self)},)")
        if sel.dtype != bool:
            sel = sel.astype(np.int64, copy=False)
        arrays = {name: getattr(self, name)[sel] for name in _ARRAY_FIELDS}
        return WindowSet(**arrays, roads=list(self.roads), sources=list(self.sources), meta=dict(self.meta))

    @classmethod
    def concatenate(cls, parts: Sequence[WindowSet]) -> WindowSet:
        """One set holding every window of parts, in order.

        Roads are merged by value. If every part has the same sources (pieces of one build, e.g.
        splits) recording indices are kept; otherwise each part's recordings count as distinct
        and its indices are shifted past the previous parts'.
        """
        parts = list(parts)
        if not parts:
            raise ValueError("concatenate needs at least one WindowSet")
        roads: list[np.ndarray] = []
        road_maps = [np.array([_road_index(roads, m) for m in part.roads], dtype=np.int64) for part in parts]
        same_sources = all(p.sources == parts[0].sources for p in parts)
        sources = list(parts[0].sources) if same_sources else [s for p in parts for s in p.sources]
        offsets = np.zeros(len(parts), dtype=np.int64)
        if not same_sources:
            offsets[1:] = np.cumsum([len(p.sources) for p in parts[:-1]])
        arrays = {}
        for name in _ARRAY_FIELDS:
            columns = []
            for k, part in enumerate(parts):
                column = getattr(part, name)
                if name == "road_index":
                    column = road_maps[k][column] if len(column) else column
                elif name == "recording_index":
                    column = column + offsets[k]
                columns.append(column)
            arrays[name] = np.concatenate(columns)
        meta = dict(parts[0].meta) if all(p.meta == parts[0].meta for p in parts) else {}
        return cls(**arrays, roads=roads, sources=sources, meta=meta)

    def class_counts(self) -> dict[str, int]:
        """Windows per intention class, keyed by the contract's class names."""
        counts = np.bincount(self.intention, minlength=len(INTENTIONS))
        return {name: int(counts[i]) for i, name in enumerate(INTENTIONS)}

    def save(self, path: str | os.PathLike) -> Path:
        """Writes the set to one .npz file, atomically (a temporary file, then os.replace)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        payload = {name: getattr(self, name) for name in _ARRAY_FIELDS}
        payload["vehicle_key"] = np.asarray(self.vehicle_key, dtype=np.str_)
        for i, markings in enumerate(self.roads):
            payload[f"road_{i}"] = np.asarray(markings, dtype=np.float64)
        header = {
            "format_version": FORMAT_VERSION,
            "n_roads": len(self.roads),
            "sources": list(self.sources),
            "meta": self.meta,
        }
        payload["header"] = np.asarray(json.dumps(header))
        fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
        try:
            with os.fdopen(fd, "wb") as handle:
                # Uncompressed: positions compress poorly and zlib would cost seconds per split.
                np.savez(handle, **payload)
            os.chmod(tmp, 0o644)  # mkstemp makes it private; the result is an ordinary data file
            os.replace(tmp, path)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> WindowSet:
        """Reads a set written by save()."""
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            if header.get("format_version") != FORMAT_VERSION:
                raise ValueError(
                    f"{path}: window file format {header.get('format_version')!r}, this code reads {FORMAT_VERSION}"
                )
            arrays = {name: data[name] for name in _ARRAY_FIELDS}
            roads = [data[f"road_{i}"] for i in range(header["n_roads"])]
        return cls(**arrays, roads=roads, sources=header["sources"], meta=header["meta"])

    @classmethod
    def empty(cls, history_steps: int = HISTORY_STEPS, horizon_steps: int = HORIZON_STEPS) -> WindowSet:
        """A set with no windows (arrays of zero rows)."""
        arrays = {name: np.zeros(0, dtype=np.int64) for name in _ARRAY_FIELDS}
        arrays.update(
            x_hist=np.zeros((0, history_steps)),
            y_hist=np.zeros((0, history_steps)),
            x_fut=np.zeros((0, horizon_steps)),
            y_fut=np.zeros((0, horizon_steps)),
            time_to_crossing_s=np.zeros(0),
            vehicle_key=np.zeros(0, dtype=np.str_),
            surroundings=np.zeros((0, history_steps, N_SURROUNDING), dtype=np.float32),
        )
        return cls(**arrays)


# ----------------------------------------------------------------------------------------------
# Building


@dataclass
class _Flat:
    """Every track of every recording laid end to end, so windows are cut by fancy indexing."""

    x: np.ndarray  # (total steps,) m
    y: np.ndarray  # (total steps,) m
    offset: np.ndarray  # (G,) index in x of each track's first step
    length: np.ndarray  # (G,) steps
    recording: np.ndarray  # (G,) recording index
    track: np.ndarray  # (G,) track index within the recording
    first_frame: np.ndarray  # (G,)
    vehicle_id: np.ndarray  # (G,)
    key: np.ndarray  # (G,) str
    road: np.ndarray  # (G,) index into roads
    roads: list[np.ndarray]
    sources: list[str]
    gid: dict[tuple[int, int], int]  # (recording, track) -> global track id

    @functools.cached_property
    def surroundings(self) -> np.ndarray:
        """(total steps, N_SURROUNDING) float32: the vehicles around every step of every track,
        among all vehicles of its recording seen at the same frame (the core's rule, as the
        service applies it to one scene)."""
        track_of_step = np.repeat(np.arange(self.length.size), self.length)
        step_in_track = np.arange(self.x.size) - self.offset[track_of_step]
        lane = np.empty(self.x.size, dtype=np.int64)
        lane_count = np.empty(self.x.size, dtype=np.int64)
        for r, road_markings in enumerate(self.roads):
            rows = np.flatnonzero(self.road[track_of_step] == r)
            lane[rows] = road.current_lane(self.x[rows], road_markings)
            lane_count[rows] = road_markings.size - 1
        # Recordings' frames are distinct instants: a recording's vehicles never meet another's.
        instant = (self.recording[track_of_step] << 32) + self.first_frame[track_of_step] + step_in_track
        speed = causal_speed(self.y, step_in_track + 1)
        return point_surroundings(instant, lane, self.y, speed, lane_count)


def _road_index(roads: list[np.ndarray], markings: np.ndarray) -> int:
    """Index of lane markings in roads, compared by value; appended to roads if new."""
    for j, known in enumerate(roads):
        if np.array_equal(known, markings):
            return j
    roads.append(markings)
    return len(roads) - 1


def _flatten(recordings: Sequence[Recording]) -> _Flat:
    roads: list[np.ndarray] = []
    road_of_recording = [
        _road_index(roads, road.validate_markings(recording.road.markings_array())) for recording in recordings
    ]
    refs = [(r, t, track) for r, rec in enumerate(recordings) for t, track in enumerate(rec.tracks)]
    lengths = np.array([len(track) for _, _, track in refs], dtype=np.int64)
    offsets = np.zeros(len(refs), dtype=np.int64)
    if len(refs):
        offsets[1:] = np.cumsum(lengths[:-1])
    cat = np.concatenate
    return _Flat(
        x=cat([np.asarray(tr.x, dtype=np.float64) for _, _, tr in refs]) if refs else np.zeros(0),
        y=cat([np.asarray(tr.y, dtype=np.float64) for _, _, tr in refs]) if refs else np.zeros(0),
        offset=offsets,
        length=lengths,
        recording=np.array([r for r, _, _ in refs], dtype=np.int64),
        track=np.array([t for _, t, _ in refs], dtype=np.int64),
        first_frame=np.array([tr.first_frame for _, _, tr in refs], dtype=np.int64),
        vehicle_id=np.array([tr.vehicle_id for _, _, tr in refs], dtype=np.int64),
        key=np.array([tr.key for _, _, tr in refs], dtype=np.str_),
        road=np.array([road_of_recording[r] for r, _, _ in refs], dtype=np.int64),
        roads=roads,
        sources=[rec.source for rec in recordings],
        gid={(r, t): g for g, (r, t, _) in enumerate(refs)},
    )


def _observed_lane(x_hist: np.ndarray, y_hist: np.ndarray, road_index: np.ndarray, roads) -> np.ndarray:
    """(N,) lane of the last observed step, computed exactly as the service does."""
    lane = np.zeros(x_hist.shape[0], dtype=np.int64)
    for r, markings in enumerate(roads):
        rows = np.flatnonzero(road_index == r)
        for start in range(0, rows.size, _SMOOTH_CHUNK):
            chunk = rows[start : start + _SMOOTH_CHUNK]
            lane[chunk] = current_lane_of(smooth_tracks(x_hist[chunk], y_hist[chunk]), markings)
    return lane


def _track_of(flat: _Flat, e: int, event: LaneChangeEvent) -> int:
    """Global track id of an event's track; a clear error for events of other recordings."""
    g = flat.gid.get((event.recording_index, event.track_index))
    if g is None:
        raise ValueError(
            f"event {e} names recording {event.recording_index} track {event.track_index}, "
            "which the recordings given do not have"
        )
    return g


def _label(
    gid: np.ndarray,
    end_step: np.ndarray,
    observed_lane: np.ndarray,
    events: Sequence[LaneChangeEvent],
    flat: _Flat,
    config: WindowConfig,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(intention, event_id, time_to_crossing_s), each (N,), by the rule of the module docstring.

    Windows must be sorted by (gid, end_step); each event touches only its own track's slice.
    """
    n = gid.shape[0]
    intention = np.full(n, KEEP, dtype=np.int64)
    event_id = np.full(n, -1, dtype=np.int64)
    ttc = np.full(n, np.nan)
    horizon_s = config.horizon_steps * DT_S
    t_last = end_step * DT_S  # (N,) s since each track's start
    located = [(_track_of(flat, e, event), -event.crossing_time_s, e) for e, event in enumerate(events)]
    # Latest crossing first, so that where two events qualify the earlier one, written last, wins.
    located.sort()
    lo = np.searchsorted(gid, [g for g, _, _ in located], side="left")
    hi = np.searchsorted(gid, [g for g, _, _ in located], side="right")
    for pass_labels in (False, True):
        for (_, _, e), a, b in zip(located, lo, hi, strict=True):
            if a == b:
                continue
            event = events[e]
            dt = event.crossing_time_s - t_last[a:b]  # s from each window's last step to the crossing
            if pass_labels:
                lead_s = config.anticipation_s
                if config.label_from_manoeuvre_start:
                    lead_s = min(lead_s, event.lead_s)
                hit = (
                    (dt > -config.crossing_grace_s) & (dt <= lead_s + _EPS_S) & (observed_lane[a:b] == event.from_lane)
                )
                intention[a:b][hit] = event.direction
            else:
                hit = (dt > 0) & (dt <= horizon_s + _EPS_S)
            event_id[a:b][hit] = e
            ttc[a:b][hit] = dt[hit]
    return intention, event_id, ttc


def _assemble(
    flat: _Flat,
    gid: np.ndarray,
    end_step: np.ndarray,
    events: Sequence[LaneChangeEvent],
    config: WindowConfig,
    kind: str,
) -> tuple[WindowSet, np.ndarray]:
    """Cuts, filters and labels the windows (gid, end_step); returns them and the rows kept."""
    H, F = config.history_steps, config.horizon_steps
    order = np.lexsort((end_step, gid))
    gid, end_step = gid[order], end_step[order]
    base = flat.offset[gid] + end_step  # (N,) flat index of each window's last observed step
    hist_idx = base[:, None] + np.arange(-H + 1, 1)  # (N, H)
    fut_idx = base[:, None] + np.arange(1, F + 1)  # (N, F)
    x_hist, y_hist = flat.x[hist_idx], flat.y[hist_idx]
    x_fut, y_fut = flat.x[fut_idx], flat.y[fut_idx]
    surroundings = flat.surroundings[hist_idx]  # (N, H, N_SURROUNDING)
    road_index = flat.road[gid]
    # The service rejects tracks off the road (road.check_on_road); such windows cannot be served
    # and would only teach clipped lanes, so they are dropped, by the core's rule (road.off_road):
    # a window is off the road if any of its positions is, so if its leftmost or rightmost one is.
    extremes = np.stack(
        (np.minimum(x_hist.min(axis=1), x_fut.min(axis=1)), np.maximum(x_hist.max(axis=1), x_fut.max(axis=1))),
        axis=1,
    )  # (N, 2) m
    on_road = np.ones(len(gid), dtype=bool)
    for r, markings in enumerate(flat.roads):
        rows = road_index == r
        on_road[rows] = ~road.off_road(extremes[rows], markings).any(axis=1)
    keep_rows = order[on_road]
    if not on_road.all():  # copying (N, H) arrays is the cost; skip it when nothing is dropped
        gid, end_step, road_index = gid[on_road], end_step[on_road], road_index[on_road]
        x_hist, y_hist, x_fut, y_fut = x_hist[on_road], y_hist[on_road], x_fut[on_road], y_fut[on_road]
        surroundings = surroundings[on_road]
    lane = _observed_lane(x_hist, y_hist, road_index, flat.roads)
    intention, event_id, ttc = _label(gid, end_step, lane, events, flat, config)
    directions = np.array([event.direction for event in events] + [-1], dtype=np.int64)
    target = np.zeros_like(lane)
    for r, markings in enumerate(flat.roads):
        rows = road_index == r
        target[rows] = road.target_lane(lane[rows], intention[rows], markings)
    meta = {
        "kind": kind,
        "contract_version": CONTRACT_VERSION,
        "window_config": asdict(config),
        "windows_off_road_dropped": int((~on_road).sum()),
    }
    windows = WindowSet(
        x_hist=x_hist,
        y_hist=y_hist,
        x_fut=x_fut,
        y_fut=y_fut,
        intention=intention,
        current_lane=lane,
        target_lane=target,
        time_to_crossing_s=ttc,
        event_id=event_id,
        event_direction=directions[event_id],  # event_id -1 picks the trailing -1
        vehicle_key=flat.key[gid],
        vehicle_id=flat.vehicle_id[gid],
        recording_index=flat.recording[gid],
        track_index=flat.track[gid],
        end_frame=flat.first_frame[gid] + end_step,
        road_index=road_index,
        surroundings=surroundings,
        roads=flat.roads,
        sources=flat.sources,
        meta=meta,
    )
    return windows, keep_rows


def build_windows(
    recordings: Iterable[Recording],
    config: WindowConfig | None = None,
    events: Sequence[LaneChangeEvent] | None = None,
) -> WindowSet:
    """Every complete window of every track, one each stride_steps, labelled.

    events: the lane changes of these recordings (find_all_lane_changes); found with
    config.labels when not given. event_id indexes into this list.
    """
    recordings = list(recordings)
    config = config or WindowConfig()
    if events is None:
        events = find_all_lane_changes(recordings, config.labels)
    flat = _flatten(recordings)
    H, F, S = config.history_steps, config.horizon_steps, config.stride_steps
    # Windows per track: last observed index i from H - 1 while i + F <= length - 1.
    counts = np.maximum(0, (flat.length - F - H) // S + 1)
    counts[flat.length < H + F] = 0
    gid = np.repeat(np.arange(flat.length.size), counts)
    first_row = np.cumsum(counts) - counts  # (G,) row of each track's first window
    k = np.arange(gid.size) - np.repeat(first_row, counts)  # window number within its track
    end_step = H - 1 + k * S
    windows, _ = _assemble(flat, gid, end_step, events, config, kind="stride")
    return windows


def build_event_windows(
    recordings: Iterable[Recording],
    events: Sequence[LaneChangeEvent],
    config: WindowConfig | None = None,
) -> WindowSet:
    """Windows ending at every step in the event_lead_s (5 s) before each crossing, for the
    anticipation metric (how long before the crossing a change is recognised).

    A window ends at t_last with crossing time in (t_last, t_last + event_lead_s]; windows without
    a full history or future inside the track are left out, so an event near a track's end or
    start has fewer. Labels follow the same rule as build_windows (so those ending more than
    anticipation_s before the crossing are keep), but event_id, event_direction and
    time_to_crossing_s always name the event the window was cut for: the anticipation metric reads
    the change to recognise from event_direction, not from intention. A window near two crossings
    appears once for each.
    """
    recordings = list(recordings)
    config = config or WindowConfig()
    flat = _flatten(recordings)
    H, F = config.history_steps, config.horizon_steps
    lead_steps = int(np.ceil(config.event_lead_s / DT_S)) + 1
    gids, ends, owners = [], [], []
    for e, event in enumerate(events):
        g = _track_of(flat, e, event)
        steps = np.arange(event.crossing_index - lead_steps, event.crossing_index + 1)
        dt = event.crossing_time_s - steps * DT_S
        ok = (dt > 0) & (dt <= config.event_lead_s + _EPS_S) & (steps >= H - 1)
        ok &= steps + F <= flat.length[g] - 1
        gids.append(np.full(int(ok.sum()), g, dtype=np.int64))
        ends.append(steps[ok])
        owners.append(np.full(int(ok.sum()), e, dtype=np.int64))
    if not gids or not sum(len(g) for g in gids):
        empty = WindowSet.empty(H, F)
        empty.roads, empty.sources = flat.roads, flat.sources
        return empty
    gid, end_step, owner = np.concatenate(gids), np.concatenate(ends), np.concatenate(owners)
    windows, rows = _assemble(flat, gid, end_step, events, config, kind="event")
    crossing_s = np.array([event.crossing_time_s for event in events])
    windows.event_id = owner[rows]
    windows.event_direction = np.array([event.direction for event in events], dtype=np.int64)[owner[rows]]
    windows.time_to_crossing_s = crossing_s[owner[rows]] - end_step[rows] * DT_S
    return windows


# ----------------------------------------------------------------------------------------------
# Splitting


def vehicle_uids(windows: WindowSet) -> np.ndarray:
    """(N,) int64 identity of each window's vehicle: recording index and vehicle id together.

    All pieces of a vehicle split at gaps share it, so a split by it never shares a vehicle.
    """
    vid = windows.vehicle_id.astype(np.int64)
    if vid.size and (vid.min() < 0 or vid.max() >= 2**32):
        raise ValueError("vehicle ids must lie in [0, 2**32) to form vehicle identities")
    return (windows.recording_index.astype(np.int64) << 32) | vid


def split_by_vehicle(
    windows: WindowSet, fractions: Sequence[float] = (0.7, 0.1, 0.2), seed: int = 0
) -> dict[str, WindowSet]:
    """Windows split into train / val / test by vehicle, so no vehicle is in two splits.

    Vehicles (recording index + vehicle id) are sorted, shuffled by a generator seeded with seed,
    and cut at the cumulative fractions: the same windows and seed always give the same splits,
    whatever the windows' order. Fractions count vehicles, not windows.
    """
    fractions = np.asarray(fractions, dtype=np.float64)
    if fractions.shape != (len(SPLITS),) or np.any(fractions < 0) or abs(fractions.sum() - 1) > 1e-6:
        raise ValueError(f"fractions must be {len(SPLITS)} non-negative numbers summing to 1")
    uids = vehicle_uids(windows)
    vehicles = np.unique(uids)
    shuffled = vehicles[np.random.default_rng(seed).permutation(vehicles.size)]
    cuts = np.round(np.cumsum(fractions) * vehicles.size).astype(np.int64)
    cuts[-1] = vehicles.size
    bounds = np.concatenate(([0], cuts))
    return {name: windows.subset(np.isin(uids, shuffled[bounds[i] : bounds[i + 1]])) for i, name in enumerate(SPLITS)}


def split_like(windows: WindowSet, splits: Mapping[str, WindowSet]) -> dict[str, WindowSet]:
    """Windows put in the split that holds their vehicle (e.g. event windows after the stride
    windows were split); windows whose vehicle is in no split are left out."""
    uids = vehicle_uids(windows)
    return {name: windows.subset(np.isin(uids, vehicle_uids(part))) for name, part in splits.items()}
