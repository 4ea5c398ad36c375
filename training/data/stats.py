"""Data-set statistics: what went into the windows, saved beside them and printed."""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np

from app.core.contract import DT_S, INTENTIONS, LEFT, RIGHT
from training.data.labels import LaneChangeEvent
from training.data.tracks import Recording
from training.data.windows import WindowSet, vehicle_uids


def _recording_summary(recording: Recording) -> dict:
    tracks = recording.tracks
    if tracks:
        start = min(t.first_frame for t in tracks)
        stop = max(t.first_frame + len(t) for t in tracks)
        duration_s = (stop - start) * DT_S
    else:
        duration_s = 0.0
    return {
        "source": recording.source,
        "road": recording.road.name,
        "lanes": len(recording.road.markings) - 1,
        "vehicles": len({t.vehicle_id for t in tracks}),
        "tracks": len(tracks),
        "duration_s": round(duration_s, 1),
    }


def _window_summary(windows: WindowSet) -> dict:
    return {
        "windows": len(windows),
        "per_class": windows.class_counts(),
        "vehicles": int(np.unique(vehicle_uids(windows)).size),
    }


def dataset_statistics(
    recordings: Sequence[Recording],
    windows: WindowSet | Mapping[str, WindowSet],
    events: Sequence[LaneChangeEvent],
) -> dict:
    """Counts and rates of a data set, JSON-ready.

    windows: one WindowSet, or splits by name (then each split is summarised too). Speeds are
    m/s; mean_speed_mps is distance over time summed over all tracks (a time-mean speed, not
    disturbed by position noise the way averaged step-wise speeds are). duration_s is the time
    spanned by each recording's frames, summed over recordings.
    """
    recordings = list(recordings)
    summaries = [_recording_summary(r) for r in recordings]
    tracks = [t for r in recordings for t in r.tracks if len(t) >= 2]
    distance_m = float(sum(t.y[-1] - t.y[0] for t in tracks))
    time_s = float(sum((len(t) - 1) * DT_S for t in tracks))
    directions = np.array([e.direction for e in events], dtype=np.int64)
    changers = {(e.recording_index, e.vehicle_id) for e in events}
    stats: dict = {
        "recordings": summaries,
        "vehicles": sum(s["vehicles"] for s in summaries),
        "tracks": sum(s["tracks"] for s in summaries),
        "duration_s": round(sum(s["duration_s"] for s in summaries), 1),
        "vehicle_time_s": round(time_s, 1),
        "mean_speed_mps": round(distance_m / time_s, 3) if time_s > 0 else None,
        "lane_changes": {
            "total": len(events),
            "left": int(np.sum(directions == LEFT)),
            "right": int(np.sum(directions == RIGHT)),
            "vehicles": len(changers),
        },
    }
    if isinstance(windows, WindowSet):
        stats.update(_window_summary(windows))
    else:
        parts = {name: _window_summary(part) for name, part in windows.items()}
        stats["windows"] = sum(p["windows"] for p in parts.values())
        stats["per_class"] = {c: sum(p["per_class"][c] for p in parts.values()) for c in INTENTIONS}
        stats["splits"] = parts
    return stats


def format_statistics(stats: dict) -> str:
    """A short human-readable report of dataset_statistics()."""
    speed = stats["mean_speed_mps"]
    lc = stats["lane_changes"]
    lines = [
        f"recordings      {len(stats['recordings'])}",
        *(
            f"  {r['source']}: road {r['road']} ({r['lanes']} lanes), {r['vehicles']} vehicles, "
            f"{r['tracks']} tracks, {r['duration_s'] / 60:.1f} min"
            for r in stats["recordings"]
        ),
        f"vehicles        {stats['vehicles']} ({stats['tracks']} tracks)",
        f"duration        {stats['duration_s'] / 60:.1f} min recorded, "
        f"{stats['vehicle_time_s'] / 3600:.2f} vehicle-hours",
        f"mean speed      {speed:.2f} m/s ({speed * 3.6:.1f} km/h)" if speed is not None else "mean speed  -",
        f"lane changes    {lc['total']} (left {lc['left']}, right {lc['right']}; {lc['vehicles']} vehicles)",
        f"windows         {stats['windows']}  " + "  ".join(f"{c} {stats['per_class'][c]}" for c in INTENTIONS),
    ]
    for name, part in stats.get("splits", {}).items():
        classes = "  ".join(f"{c} {part['per_class'][c]}" for c in INTENTIONS)
        lines.append(f"  {name:<6} {part['windows']:>8} windows, {part['vehicles']:>6} vehicles  {classes}")
    return "\n".join(lines)
