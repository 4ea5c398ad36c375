"""Requests and stream frames from raw JSON to checked arrays, before anything is queued.

Every track is checked here with the core's own functions (road.validate_markings,
road.check_on_road) and the schema's finiteness bounds, so that one bad track is a 422 that names
it and never reaches, let alone poisons, a shared inference batch.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pydantic import ValidationError

from app import world
from app.core import road
from app.errors import InvalidInput, TooManyTracks, from_validation_error
from app.schemas import PredictRequest, StreamFrame


@dataclass(frozen=True)
class TrackBatch:
    """N checked tracks of one request, in request order."""

    track_ids: list[str]
    x: np.ndarray  # (N, HISTORY_STEPS) m, lateral, oldest first, finite, on its road
    y: np.ndarray  # (N, HISTORY_STEPS) m, longitudinal
    markings: list[np.ndarray | None]  # per track: (M,) m validated, or None for the model's road
    road: world.WorldRoad | None = None  # the request's road in world coordinates: x, y above are
    # then its road frame, converted from the world positions, and answers go back to the world


def check_markings(values: list[float], field: str) -> np.ndarray:
    """Lane markings as validated by the core, (M,) m; InvalidInput naming `field` otherwise."""
    try:
        return road.validate_markings(values)
    except road.RoadGeometryError as exc:
        raise InvalidInput(f"{field}: {exc}", field=field) from exc


def parse_predict_request(body: bytes, default_markings: np.ndarray, max_tracks: int) -> TrackBatch:
    """Parses and checks a POST /v1/predict body; raises InvalidInput (422) naming the bad field."""
    try:
        # Straight from bytes: pydantic-core parses and validates in one pass, about four times
        # faster than json.loads followed by validation on 1,024-track bodies.
        request = PredictRequest.model_validate_json(body)
    except ValidationError as exc:
        raise from_validation_error(exc) from exc
    tracks = request.tracks
    if len(tracks) > max_tracks:
        raise TooManyTracks(f"tracks: {len(tracks)} tracks, at most {max_tracks} per request", field="tracks")

    first_index: dict[str, int] = {}
    for i, track in enumerate(tracks):
        if track.track_id in first_index:
            raise InvalidInput(
                f"tracks[{i}].track_id: duplicate track_id {track.track_id!r} "
                f"(first at tracks[{first_index[track.track_id]}])",
                field=f"tracks[{i}].track_id",
                track_id=track.track_id,
            )
        first_index[track.track_id] = i

    if request.road is not None:
        return _world_batch(request, default_markings)

    # Validate each distinct road once; requests normally carry one road for all tracks or none.
    roads: dict[tuple[float, ...], np.ndarray] = {}
    markings: list[np.ndarray | None] = []
    for i, track in enumerate(tracks):
        if track.lane_markings is None:
            markings.append(None)
            continue
        key = tuple(track.lane_markings)
        if key not in roads:
            roads[key] = check_markings(track.lane_markings, f"tracks[{i}].lane_markings")
        markings.append(roads[key])

    x = np.array([track.x for track in tracks], dtype=np.float64)
    y = np.array([track.y for track in tracks], dtype=np.float64)
    track_ids = [t.track_id for t in tracks]
    _check_on_road(x, markings, default_markings, track_ids)
    return TrackBatch(track_ids=track_ids, x=x, y=y, markings=markings)


def _world_batch(request: PredictRequest, default_markings: np.ndarray) -> TrackBatch:
    """The tracks of a request with a road: world histories into the road's frame (app/world.py)."""
    tracks = request.tracks
    for i, track in enumerate(tracks):
        if track.lane_markings is not None:
            raise InvalidInput(
                f"tracks[{i}].lane_markings: not with a road; its lane markings are road.lane_markings",
                field=f"tracks[{i}].lane_markings",
                track_id=track.track_id,
            )
    road_ = world.check_road(request.road, default_markings)
    x = np.array([track.x for track in tracks], dtype=np.float64)
    y = np.array([track.y for track in tracks], dtype=np.float64)
    track_ids = [t.track_id for t in tracks]
    lateral, longitudinal = world.histories_to_road(road_, x, y, default_markings, track_ids)
    return TrackBatch(
        track_ids=track_ids, x=lateral, y=longitudinal, markings=[road_.markings] * len(tracks), road=road_
    )


def _check_on_road(
    x: np.ndarray, markings: list[np.ndarray | None], default_markings: np.ndarray, track_ids: list[str]
) -> None:
    """Every history on its road (core check), naming the first track that is not."""
    first = markings[0]
    if all(m is first for m in markings):  # one road for the whole request, the usual case
        groups: dict[int, list[int] | range] = {id(first): range(len(markings))}
    else:
        groups = {}
        for i, m in enumerate(markings):
            groups.setdefault(id(m), []).append(i)
    for rows in groups.values():
        m = markings[rows[0]]
        m = default_markings if m is None else m
        try:
            # One vectorised check per road: the common, good case (no row copy for a single road).
            road.check_on_road(x if len(rows) == len(x) else x[rows], m)
        except road.RoadGeometryError:
            for i in rows:  # only on failure: find which track it was
                try:
                    road.check_on_road(x[i], m)
                except road.RoadGeometryError as exc:
                    raise InvalidInput(f"tracks[{i}].x: {exc}", field=f"tracks[{i}].x", track_id=track_ids[i]) from exc


def parse_stream_frame(message: str | bytes) -> StreamFrame:
    """Parses one WebSocket frame message; raises InvalidInput naming the bad field."""
    try:
        return StreamFrame.model_validate_json(message)
    except ValidationError as exc:
        raise from_validation_error(exc, root="message") from exc
