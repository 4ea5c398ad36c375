"""Request and response models of the API (pydantic v2), with bounds taken from the contract.

Coordinates are those of the core: x lateral (m, growing to the right, road-aligned frame), y
longitudinal (m, direction of travel), one sample every DT_S s, oldest first; or, with a `road`
(Road), world positions that app/world.py converts. Every request model forbids unknown fields.
A request's tracks and context are one scene (app/scene.py): one road, every history ending at the
same instant.
Responses are built straight from numpy (app/render.py) for speed; these models document them
and the tests check that what is sent validates against them.
"""

from __future__ import annotations

import math
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, create_model

from app.core import reference_line
from app.core.contract import DT_S, HISTORY_STEPS, HORIZON_STEPS, INTENTIONS, MIN_HISTORY_STEPS

MAX_ABS_POSITION_M = 1.0e6
"""Largest |x| or |y| accepted, m. A road-aligned frame 1,000 km long is plenty; far larger finite
numbers (1e300) would overflow in the smoothing filters and come back as NaN predictions."""

MAX_LANE_MARKINGS = 64
TRACK_ID_MAX_CHARS = 128

Position = Annotated[
    float,
    # strict: "1.5" (a string) and true are not numbers; JSON integers are still accepted.
    Field(strict=True, allow_inf_nan=False, ge=-MAX_ABS_POSITION_M, le=MAX_ABS_POSITION_M),
]
TrackId = Annotated[
    str,
    Field(min_length=1, max_length=TRACK_ID_MAX_CHARS, description="Caller's id of the vehicle."),
]
HISTORY_NOTE = (
    f"{MIN_HISTORY_STEPS} to {HISTORY_STEPS} of them ({MIN_HISTORY_STEPS * DT_S:g} to {HISTORY_STEPS * DT_S:g} s), "
    f"one every {DT_S} s, oldest first, the last one now: a vehicle seen for less than {HISTORY_STEPS * DT_S:g} s "
    "sends what it has. A model whose /v1/model `contract` has no `min_history_steps` needs "
    f"{HISTORY_STEPS} (fewer is a 422 naming the field and the model's minimum); the answer's `history_steps` "
    "says how many were used."
)
History = Annotated[
    list[Position],
    Field(
        min_length=MIN_HISTORY_STEPS,
        max_length=HISTORY_STEPS,
        description=f"{MIN_HISTORY_STEPS} to {HISTORY_STEPS} positions in m, one every {DT_S} s, oldest first.",
    ),
]
LaneMarkings = Annotated[
    list[Position],
    Field(
        min_length=2,
        max_length=MAX_LANE_MARKINGS,
        description="Lateral positions of the lane lines in m, strictly increasing (leftmost first).",
    ),
]
ContextHistory = Annotated[
    list[Position],
    Field(
        min_length=1,
        max_length=HISTORY_STEPS,
        description=(
            f"1 to {HISTORY_STEPS} positions in m, one every {DT_S} s, oldest first, the last one at the same "
            "instant as the last position of the request's tracks (now): a vehicle seen for less than "
            f"{HISTORY_STEPS * DT_S:g} s sends what it has."
        ),
    ),
]
WorldPoint = Annotated[tuple[Position, Position], Field(description="[x, y] in m, in the world frame.")]
Horizon = Annotated[list[float], Field(min_length=HORIZON_STEPS, max_length=HORIZON_STEPS)]
IntentionName = Literal[INTENTIONS]  # type: ignore[valid-type]  # the contract's classes, in order


def _example_history() -> tuple[list[float], list[float]]:
    """A car in the middle of lane 2 of I-80 at 15 m/s, drifting right: plausible example values."""
    x = [round(5.49 + 0.004 * k, 3) for k in range(HISTORY_STEPS)]
    y = [round(100.0 + 15.0 * DT_S * k, 3) for k in range(HISTORY_STEPS)]
    return x, y


EXAMPLE_X, EXAMPLE_Y = _example_history()
# The same car seen for the last second only: a short history (a model with contract.min_history_steps).
EXAMPLE_SHORT_X, EXAMPLE_SHORT_Y = EXAMPLE_X[-MIN_HISTORY_STEPS:], EXAMPLE_Y[-MIN_HISTORY_STEPS:]
EXAMPLE_MARKINGS = [0.0, 3.66, 7.32, 10.97, 14.63, 18.29, 21.95, 25.6]


def _example_world() -> tuple[list[list[float]], list[float], list[float]]:
    """The example history on a left-hand curve of 750 m radius: a reference line along the
    road's left edge, a point every 10 m for 300 m, and the history in world coordinates."""
    radius = 750.0

    def world(s: float, d: float) -> list[float]:  # centre of the curve at (0, radius); d to the right
        return [round((radius + d) * math.sin(s / radius), 3), round(radius - (radius + d) * math.cos(s / radius), 3)]

    line = [world(10.0 * k, 0.0) for k in range(31)]
    history = [world(s, d) for d, s in zip(EXAMPLE_X, EXAMPLE_Y, strict=True)]
    return line, [p[0] for p in history], [p[1] for p in history]


EXAMPLE_REFERENCE_LINE, EXAMPLE_WORLD_X, EXAMPLE_WORLD_Y = _example_world()


def _example_context() -> dict[str, Any]:
    """A vehicle 25 m ahead of the example car in its lane, slower (13 m/s), seen for the last second."""
    steps = 10
    y0 = EXAMPLE_Y[-1] + 25.0 - 13.0 * DT_S * (steps - 1)
    return {
        "track_id": "840",
        "x": [round(5.6 - 0.002 * k, 3) for k in range(steps)],
        "y": [round(y0 + 13.0 * DT_S * k, 3) for k in range(steps)],
    }


EXAMPLE_CONTEXT = _example_context()


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


class TrackHistory(_Request):
    """One vehicle's observed history."""

    track_id: TrackId
    x: History = Field(
        description="Lateral positions in m (road-aligned), or world x with a request's road: " + HISTORY_NOTE
    )
    y: History = Field(
        description="Longitudinal positions in m (road-aligned), or world y with a request's road; as many as x."
    )
    lane_markings: LaneMarkings | None = Field(
        default=None,
        description=(
            "The road this track is on; default: the model's road (see /v1/model). Not with a road. With context, "
            "or for a model that sees the surrounding vehicles, the request is one scene: every track's road must "
            "be the same (given or not, the same lines); a request for another road goes apart."
        ),
    )


class ContextTrack(_Request):
    """A vehicle that is only a surrounding: seen by the model beside the tracks, not predicted."""

    track_id: TrackId = Field(
        description="Caller's id of the vehicle, distinct from every track's and context track's."
    )
    x: ContextHistory = Field(description="Lateral positions in m (road-aligned), or world x with a request's road.")
    y: ContextHistory = Field(
        description="Longitudinal positions in m (road-aligned), or world y with a request's road; as many as x."
    )


class Road(_Request):
    """A road in world coordinates: its reference line and its lane markings measured from it."""

    reference_line: list[WorldPoint] = Field(
        min_length=2,
        max_length=reference_line.MAX_POINTS,
        description=(
            "World points [x, y] in m (a right-handed frame, y to the left of x as in ROS: a map's east/north "
            f"or an odometry frame), along the direction of travel, 2 to {reference_line.MAX_POINTS:,}, taken as "
            "straight between them: on curves a point every few metres (10 m apart, they stand 2.5 cm off a "
            "500 m arc). A history position is placed at its arc length along the line (the road-aligned y) and "
            "its signed offset from it, growing to the right of the direction of travel (the road-aligned x); "
            "predicted positions come back in world coordinates. The line must cover every history (for the "
            "futures it is continued straight past its ends). Its road frame reaches "
            f"{reference_line.BAND_MARGIN_M} m beyond the outer lane markings: every history position must lie "
            "within it, and the line must not repeat a point, turn by more than "
            f"{reference_line.MAX_TURN_DEG:g} degrees at one point, bend more tightly than twice the frame's reach "
            "on its inner side, come back within the frame's width of itself, or hold more than "
            f"{reference_line.MAX_POINTS_PER_BAND} points within that width along it."
        ),
        examples=[EXAMPLE_REFERENCE_LINE[:3]],
    )
    lane_markings: LaneMarkings | None = Field(
        default=None,
        description=(
            "Lateral offsets of the lane lines from the reference line in m, growing to the right of the direction "
            "of travel, strictly increasing: the road-aligned x, so [-5.5, -1.83, 1.83, 5.5] for three lanes "
            "around a reference line on the middle lane's centre. Default: the model's road (see /v1/model), "
            "measured from the line."
        ),
    )


class PredictRequest(_Request):
    """A batch of tracks to predict, answered in the same order."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"tracks": [{"track_id": "831", "x": EXAMPLE_X, "y": EXAMPLE_Y, "lane_markings": EXAMPLE_MARKINGS}]},
                {
                    "tracks": [{"track_id": "831", "x": EXAMPLE_WORLD_X, "y": EXAMPLE_WORLD_Y}],
                    "road": {"reference_line": EXAMPLE_REFERENCE_LINE, "lane_markings": EXAMPLE_MARKINGS},
                },
                {
                    "tracks": [{"track_id": "831", "x": EXAMPLE_X, "y": EXAMPLE_Y, "lane_markings": EXAMPLE_MARKINGS}],
                    "context": [EXAMPLE_CONTEXT],
                },
                {"tracks": [{"track_id": "831", "x": EXAMPLE_SHORT_X, "y": EXAMPLE_SHORT_Y}]},
            ]
        },
    )

    tracks: list[TrackHistory] = Field(
        min_length=1, description="At least one track; at most max_tracks_per_request (default 1,024)."
    )
    road: Road | None = Field(
        default=None,
        description=(
            "Optional: the road of every track of this request in world coordinates. With it, each track's x and "
            "y are world positions, per-track lane_markings are refused, and the answer's positions are world "
            "positions; tracks on another road (the opposite carriageway) go in a request of their own. Without "
            "it, the road-aligned contract holds."
        ),
    )
    context: list[ContextTrack] = Field(
        default=[],
        description=(
            "Optional: vehicles that are surroundings only, not predicted (answered with nothing): for a model that "
            "sees the surrounding vehicles (its /v1/model `contract.features` include the neighbour slots), the "
            "leaders and followers around each track. The tracks are each other's surroundings too, so context "
            "is for the vehicles not predicted: seen for less than the model's shortest history "
            f"(`contract.min_history_steps`, else {HISTORY_STEPS} steps), or not of interest. "
            "They lie on the tracks' road (their lane_markings, road.lane_markings, or the model's road), in the "
            "request's coordinates, and end at the same instant as the tracks' histories. At most "
            "max_tracks_per_request (default 1,024), counted apart from the tracks. A model without "
            "surroundings accepts and ignores them, after the same checks."
        ),
    )


class StreamTrack(_Request):
    """One vehicle's position in one sensor frame."""

    track_id: TrackId
    x: Position
    y: Position


class StreamFrame(_Request):
    """One client message on WS /v1/stream: every tracked vehicle's position at time t."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "t": 12.3,
                    "tracks": [{"track_id": "831", "x": 4.1, "y": 120.5}, {"track_id": "832", "x": 8.9, "y": 97.2}],
                    "lane_markings": EXAMPLE_MARKINGS,
                },
                {
                    "t": 0.0,
                    "tracks": [{"track_id": "831", "x": EXAMPLE_WORLD_X[0], "y": EXAMPLE_WORLD_Y[0]}],
                    "road": {"reference_line": EXAMPLE_REFERENCE_LINE, "lane_markings": EXAMPLE_MARKINGS},
                },
            ]
        },
    )

    t: Annotated[float, Field(strict=True, allow_inf_nan=False, description="Sensor time of the frame, s.")]
    tracks: list[StreamTrack] = Field(
        description=(
            "May be empty (no vehicle in sight). The frame's tracks are one scene: for a model that sees the "
            "surrounding vehicles, each is every other's neighbour, those still warming up included from their "
            "first frame on."
        )
    )
    lane_markings: LaneMarkings | None = Field(
        default=None, description="Sent once, kept for the connection until sent again. Not with a road."
    )
    road: Road | None = Field(
        default=None,
        description=(
            "Optional, on the connection's first frame: its road in world coordinates, as in POST /v1/predict, "
            "kept for the whole connection. Every frame's positions are then world positions and every answer's "
            "too. It cannot change (sending the same road again is allowed; another road needs another "
            "connection), and frames with lane_markings are refused (they are the road's)."
        ),
    )


# Responses ------------------------------------------------------------------------------------

IntentionProbabilities = create_model(  # field names are the contract's classes, in its order
    "IntentionProbabilities",
    __doc__="Probability of each intention; they sum to 1.",
    **{name: (float, Field(ge=0.0, le=1.0)) for name in INTENTIONS},
)


SPREAD_NOTE = (
    " Present only when the served model predicts spreads (`/v1/model`: `spread`); each step's "
    "position is then a Gaussian around (x, y) with these standard deviations, and the modes together "
    "a mixture weighted by their probabilities (docs/API.md, 'How sure')."
)


# Per-step spreads, present or absent, never null: typed without None and defaulting to it, so that
# the schema says "an array when present" (the service leaves absent keys out).
SpreadSteps = Annotated[
    list[Annotated[float, Field(gt=0.0)]], Field(min_length=HORIZON_STEPS, max_length=HORIZON_STEPS)
]
CorrelationSteps = Annotated[
    list[Annotated[float, Field(ge=-1.0, le=1.0)]], Field(min_length=HORIZON_STEPS, max_length=HORIZON_STEPS)
]


class _Spreads(BaseModel):
    sigma_x: SpreadSteps = Field(
        default=None,
        description="Standard deviation of x per step, m (road-aligned: lateral), at least 1 mm." + SPREAD_NOTE,
    )
    sigma_y: SpreadSteps = Field(
        default=None,
        description="Standard deviation of y per step, m (road-aligned: longitudinal), at least 1 mm." + SPREAD_NOTE,
    )
    rho_xy: CorrelationSteps = Field(
        default=None,
        description="World coordinates only: correlation of x and y per step, in [-1, 1] (the road's "
        "along / across axes turned into the world's). Road-aligned answers leave it out: there x and y "
        "are independent. At most 0.999 in size, so that the covariance inverts.",
    )


class Trajectory(BaseModel):
    """The most probable intention's trajectory; its spreads, if any, are those of `modes[0]`."""

    t: Horizon = Field(description=f"s after the last observed step: {DT_S}, ..., {HORIZON_STEPS * DT_S:g}.")
    x: Horizon = Field(description="Lateral positions, m (to the millimetre).")
    y: Horizon = Field(description="Longitudinal positions, m (to the millimetre).")


class Mode(_Spreads):
    """One intention's trajectory (times as in `trajectory.t`)."""

    intention: IntentionName
    probability: float = Field(ge=0.0, le=1.0)
    x: Horizon = Field(description="Lateral positions, m (to the millimetre).")
    y: Horizon = Field(description="Longitudinal positions, m (to the millimetre).")


class TrackPrediction(BaseModel):
    track_id: TrackId
    history_steps: int = Field(
        ge=MIN_HISTORY_STEPS,
        le=HISTORY_STEPS,
        description=(
            f"Steps of history (one every {DT_S} s) this prediction was made from: the track's positions over REST, "
            f"on the stream the steps its samples span, at most {HISTORY_STEPS}. Fewer than {HISTORY_STEPS} only "
            "from a model that takes short histories (/v1/model: `contract.min_history_steps`)."
        ),
    )
    intention: IntentionProbabilities  # type: ignore[valid-type]
    trajectory: Trajectory
    modes: list[Mode] = Field(description="All intentions, most probable first.")


def _example_prediction() -> dict[str, Any]:
    t = [round(DT_S * (k + 1), 10) for k in range(HORIZON_STEPS)]
    probabilities = dict(zip(INTENTIONS, (0.91, 0.02, 0.07), strict=True))
    lateral = {"keep": 0.0, "left": -3.66, "right": 3.66}
    modes = []
    for name in sorted(INTENTIONS, key=lambda n: -probabilities[n]):
        x = [round(EXAMPLE_X[-1] + lateral[name] * min(1.0, s / 4.0), 3) for s in t]
        y = [round(EXAMPLE_Y[-1] + 15.0 * s, 3) for s in t]
        modes.append({"intention": name, "probability": probabilities[name], "x": x, "y": y})
    best = modes[0]
    return {
        "track_id": "831",
        "history_steps": HISTORY_STEPS,
        "intention": probabilities,
        "trajectory": {"t": t, "x": best["x"], "y": best["y"]},
        "modes": modes,
    }


EXAMPLE_PREDICTION = _example_prediction()


class ModelRef(BaseModel):
    name: str
    version: str


class PredictResponse(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"model": {"name": "dual_lstm", "version": "1"}, "predictions": [EXAMPLE_PREDICTION]}]
        }
    )

    model: ModelRef
    predictions: list[TrackPrediction] = Field(description="One per requested track, in request order.")


class StreamAnswer(BaseModel):
    """The server's answer to each frame on WS /v1/stream."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{"t": 12.3, "predictions": [EXAMPLE_PREDICTION], "warming_up": ["832"]}]}
    )

    t: float = Field(description="The frame's time, s.")
    predictions: list[TrackPrediction] = Field(
        description=(
            "Tracks of this frame whose samples span the model's shortest history (/v1/model: "
            f"`contract.min_history_steps`, {MIN_HISTORY_STEPS} steps; {HISTORY_STEPS} for a model without it), "
            f"in frame order, each from its last {HISTORY_STEPS} steps at most (`history_steps`)."
        )
    )
    warming_up: list[str] = Field(
        description=(
            "Tracks of this frame seen for less than the model's shortest history (not predicted; neighbours of "
            "the others for a model that sees them)."
        )
    )


class CompactTrackPrediction(BaseModel):
    """A TrackPrediction without `trajectory` (it is `modes[0]`, and its times are the answer's
    `horizon_t`): a compact stream answer's (docs/API.md, "Compact stream answers")."""

    track_id: TrackId
    history_steps: int = Field(ge=MIN_HISTORY_STEPS, le=HISTORY_STEPS, description="As in TrackPrediction.")
    intention: IntentionProbabilities  # type: ignore[valid-type]
    modes: list[Mode] = Field(description="All intentions, most probable first: modes[0] is the trajectory.")


def _compact(prediction: dict[str, Any]) -> dict[str, Any]:
    return {key: value for key, value in prediction.items() if key != "trajectory"}


class CompactStreamAnswer(BaseModel):
    """The answer to each frame on WS /v1/stream?compact=true: the same content as StreamAnswer,
    each number once (a fifth fewer bytes to render, send and parse with spreads, more without)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "t": 12.3,
                    "horizon_t": EXAMPLE_PREDICTION["trajectory"]["t"],
                    "predictions": [_compact(EXAMPLE_PREDICTION)],
                    "warming_up": ["832"],
                }
            ]
        }
    )

    t: float = Field(description="The frame's time, s.")
    horizon_t: Horizon = Field(
        description=f"Every mode's step times, s after the frame: {DT_S}, ..., {HORIZON_STEPS * DT_S:g}."
    )
    predictions: list[CompactTrackPrediction] = Field(description="As StreamAnswer's, without `trajectory`.")
    warming_up: list[str] = Field(description="As StreamAnswer's.")


class ErrorDetail(BaseModel):
    field: str | None
    message: str


class ErrorInfo(BaseModel):
    code: str = Field(description="Stable machine-readable code, e.g. invalid_input, overloaded.")
    message: str
    field: str | None = Field(default=None, description="Path of the bad field, e.g. tracks[3].x.")
    track_id: str | None = None
    details: list[ErrorDetail] | None = None
    retry_after_s: int | None = Field(default=None, description="With 503: when to try again, s.")
    t: float | None = Field(default=None, description="With frame_skipped: the skipped stream frame's time, s.")
    reason: Literal["deadline", "superseded"] | None = Field(
        default=None,
        description=(
            "With frame_skipped: deadline (its inference had not started within stream_deadline_ms of its "
            "arrival), or superseded (a newer frame of the stream had already arrived)."
        ),
    )


class ErrorResponse(BaseModel):
    """Every error, REST or WebSocket, in one envelope."""

    error: ErrorInfo


class Health(BaseModel):
    model_config = ConfigDict(json_schema_extra={"examples": [{"status": "alive"}]})

    status: Literal["alive"]


class Readiness(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"ready": True, "reason": None, "model": {"name": "dual_lstm", "version": "1"}},
                {"ready": False, "reason": "loading model", "model": None},
            ]
        }
    )

    ready: bool
    reason: str | None = Field(description="Why not ready: loading, or the load error.")
    model: ModelRef | None


ERROR_EXAMPLES: dict[int, tuple[str, dict[str, Any]]] = {
    413: (
        "Body over max_body_bytes",
        {"error": {"code": "payload_too_large", "message": "body over 4194304 bytes", "field": None, "track_id": None}},
    ),
    422: (
        "Input breaking the contract; `field` names it",
        {
            "error": {
                "code": "invalid_input",
                "message": "tracks[3].x: this model needs 50 history steps; got 20",
                "field": "tracks[3].x",
                "track_id": "835",
            }
        },
    ),
    503: (
        "Queue full or model not loaded; see Retry-After",
        {
            "error": {
                "code": "overloaded",
                "message": "inference queue full (4096 tracks waiting)",
                "field": None,
                "track_id": None,
                "retry_after_s": 1,
            }
        },
    ),
}


def error_responses(*statuses: int) -> dict[int | str, dict[str, Any]]:
    """OpenAPI `responses=` entries for these error statuses, with the error envelope and an example."""
    out: dict[int | str, dict[str, Any]] = {}
    for status in statuses:
        description, example = ERROR_EXAMPLES[status]
        out[status] = {
            "model": ErrorResponse,
            "description": description,
            "content": {"application/json": {"example": example}},
        }
    return out
