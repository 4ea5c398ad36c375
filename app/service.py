"""The HTTP and WebSocket service: thin routes over the predictor, the batcher and the stream state.

`create_app(settings, predictor)` builds the app; its lifespan loads the model in the background
(so /healthz and /readyz answer while it loads), starts the inference workers and stops them on
shutdown. Routes only move bytes: parsing and checks live in app/validation.py, batching in
app/batcher.py, JSON rendering in app/render.py, errors and their HTTP mapping in app/errors.py.
"""

from __future__ import annotations

import asyncio
import logging
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from functools import partial
from importlib.metadata import PackageNotFoundError, version
from typing import Annotated, Any, Protocol

import numpy as np
from fastapi import APIRouter, Depends, FastAPI, Request, WebSocket, WebSocketDisconnect
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, Response
from pydantic.json_schema import models_json_schema
from pydantic_core import to_json
from starlette.exceptions import HTTPException
from starlette.requests import ClientDisconnect, HTTPConnection
from starlette.routing import Match, Route
from starlette.types import Scope

from app import render, security, world
from app.admission import AdmissionMiddleware, RequestsInFlight
from app.batcher import Batcher
from app.core.contract import (
    HISTORY_STEPS,
    MIN_HISTORY_STEPS,
    contract_mismatches,
    min_history_steps,
    uses_surroundings,
)
from app.core.manifest import Manifest
from app.errors import InvalidInput, ModelNotReady, PayloadTooLarge, ServiceError, handle_service_error
from app.lanes import Lane
from app.metrics import Metrics, MetricsMiddleware
from app.predictor import Predictions, Predictor
from app.processes import ProcessGroup
from app.scene import Scene
from app.schemas import (
    EXAMPLE_CONTEXT,
    EXAMPLE_MARKINGS,
    EXAMPLE_SHORT_X,
    EXAMPLE_SHORT_Y,
    EXAMPLE_X,
    EXAMPLE_Y,
    CompactStreamAnswer,
    ErrorResponse,
    Health,
    PredictRequest,
    PredictResponse,
    Readiness,
    StreamAnswer,
    StreamFrame,
    error_responses,
)
from app.settings import Settings, get_settings
from app.stream import StreamSession, StreamState
from app.stream_connection import serve_connection
from app.validation import parse_predict_request

logger = logging.getLogger("trajpred.service")

WS_CLOSE_TRY_AGAIN_LATER = 1013  # RFC 6455 registry: the server cannot take the connection now
WS_CLOSE_POLICY_VIOLATION = 1008  # RFC 6455: a message (here the handshake's query) breaks the protocol


class PredictorLike(Protocol):
    """What the service needs of a predictor (app.predictor.Predictor, or a test double).

    scene_neighbours is called only for a model whose manifest's features see the surrounding
    vehicles (contract.uses_surroundings); a double of any other model may leave it out."""

    manifest: Manifest
    default_markings: np.ndarray

    @property
    def name(self) -> str: ...

    @property
    def version(self) -> str: ...

    def predict(
        self,
        x: np.ndarray,
        y: np.ndarray,
        markings: np.ndarray | None = None,
        neighbours: np.ndarray | None = None,
    ) -> Predictions: ...

    def scene_neighbours(self, scene: Scene) -> np.ndarray | None: ...


class Runtime:
    """What the routes share: settings, metrics, and once loaded the predictor and its batcher.

    group: the host's server processes this one is one of (app/processes.py), None if alone."""

    def __init__(self, settings: Settings, predictor: PredictorLike | None = None, group: ProcessGroup | None = None):
        self.settings = settings
        self.group = group
        self.metrics = Metrics() if group is None else Metrics(group.metrics_dir, group.count)
        self.requests_in_flight = RequestsInFlight(group)  # counted by AdmissionMiddleware
        self.predictor: PredictorLike | None = None
        self.batcher: Batcher | None = None
        # The served model sees the surrounding vehicles: requests are then scenes on one road, and
        # the stream keeps its warming-up tracks as context. Set with the predictor.
        self.uses_surroundings = False
        # The fewest history steps the served model takes (contract.min_history_steps): REST refuses
        # shorter histories, the stream predicts a track from this many frames on. Set with the predictor.
        self.min_history_steps = HISTORY_STEPS
        self.not_ready_reason: str | None = "loading model"
        self._given = predictor
        self._load_task: asyncio.Task | None = None

    @property
    def ready(self) -> bool:
        return self.batcher is not None

    @property
    def default_markings(self) -> np.ndarray:
        """(M,) m, the served model's road."""
        assert self.predictor is not None
        return self.predictor.default_markings

    @property
    def model_ref(self) -> dict[str, str]:
        assert self.predictor is not None
        return {"name": self.predictor.name, "version": self.predictor.version}

    def require_ready(self) -> None:
        """Raises ModelNotReady (503) unless a model is being served."""
        if not self.ready:
            raise ModelNotReady(f"model not ready: {self.not_ready_reason}", retry_after_s=self.settings.retry_after_s)

    async def start(self) -> None:
        """Serves the given predictor at once, or loads the configured model in the background."""
        if self._given is not None:
            self._serve(self._given)
        else:
            self._load_task = asyncio.create_task(self._load())

    async def stop(self) -> None:
        if self._load_task is not None and not self._load_task.done():
            self._load_task.cancel()
        if self.batcher is not None:
            batcher, self.batcher = self.batcher, None
            self.not_ready_reason = "shutting down"
            self.metrics.model_ready.set(0)
            if self.group is not None:
                self.group.set_ready(False)
            await asyncio.to_thread(batcher.close)

    async def _load(self) -> None:
        s = self.settings
        model_dir = None
        try:
            model_dir = s.resolve_model_dir()
            predictor = await asyncio.to_thread(Predictor, model_dir, s.intra_op_threads, s.inter_op_threads)
        except Exception as exc:
            # Whatever breaks (no store, bad manifest, a corrupt ONNX file), the service stays up
            # and unready, and says why in one line on the log and on /readyz.
            where = f" from {model_dir}" if model_dir is not None else ""
            self._refuse(f"cannot load model{where}: {type(exc).__name__}: {exc}")
            logger.debug("model load traceback", exc_info=True)
            return
        self._serve(predictor)

    def _serve(self, predictor: PredictorLike) -> None:
        problems = contract_mismatches(predictor.manifest.contract)
        if problems:
            self._refuse(f"model {predictor.name}/{predictor.version} breaks the contract: {'; '.join(problems)}")
            return
        s = self.settings
        scene_model = uses_surroundings(predictor.manifest.contract["features"])
        batcher = Batcher(
            predictor.predict,
            # Only a model that asks for them: the surroundings are not computed for any other.
            neighbours=predictor.scene_neighbours if scene_model else None,
            workers=s.workers,
            max_batch_tracks=s.max_batch_tracks,
            max_wait_s=s.max_wait_ms / 1000.0,
            queue_limit_tracks=s.queue_limit_tracks,
            max_queue_wait_s=s.max_queue_wait_ms / 1000.0 if s.max_queue_wait_ms > 0 else None,
            inline_max_tracks=s.inline_max_tracks,
            retry_after_s=s.retry_after_s,
            metrics=self.metrics,
            host_streams=self.group,  # stream frames come first across the host's processes
        )
        batcher.start()
        self.predictor, self.batcher, self.not_ready_reason = predictor, batcher, None
        self.uses_surroundings = scene_model
        self.min_history_steps = min_history_steps(predictor.manifest.contract["features"])
        self.metrics.model_ready.set(1)
        self.metrics.model_info.labels(predictor.name, predictor.version).set(1)
        if self.group is not None:
            self.group.set_ready(True)
        logger.info("serving model %s/%s with %d inference workers", predictor.name, predictor.version, s.workers)

    def _refuse(self, reason: str) -> None:
        one_line = " ".join(reason.split())  # one line, whatever the exception said
        logger.error("not ready: %s", one_line)
        # Clients (/readyz, 503 bodies) get the reason without the server's file layout.
        self.not_ready_reason = security.redact_paths(one_line)


# Dependencies --------------------------------------------------------------------------------


async def get_runtime(connection: HTTPConnection) -> Runtime:
    return connection.app.state.runtime


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]


async def get_app_settings(runtime: RuntimeDep) -> Settings:
    """The settings this app was created with (by default get_settings(), from the environment).

    Async on purpose: FastAPI runs plain-def dependencies in a thread pool, a hop per request."""
    return runtime.settings


SettingsDep = Annotated[Settings, Depends(get_app_settings)]


async def get_ready_runtime(runtime: RuntimeDep) -> Runtime:
    runtime.require_ready()
    return runtime


ReadyRuntimeDep = Annotated[Runtime, Depends(get_ready_runtime)]


# A refused body is still read, and dropped, before the 413 goes out: a client that writes its
# whole body before it reads (Python's urllib, which also asks for the connection to be closed
# after the answer) would otherwise find the connection reset, since closing a socket with unread
# data in it makes the kernel send a reset, which discards the 413 the client has not read yet.
DRAIN_MAX_BYTES = 64 * 1024 * 1024
"""Largest refused body drained, in all: 16 times the default limit, room for a mistaken upload of
a large file. Dropping it piece by piece costs no memory and well under a second on loopback (22 MB:
30 ms). A larger declared body is refused at once; a client that cannot read early loses that
answer."""

DRAIN_MAX_S = 5.0
"""Longest a refused body is drained, s: how long a slow or stalled sender may hold a request in
flight (and one of max_in_flight_requests) for nothing."""


def _may_drain(request: Request) -> bool:
    """False while the client waits for `100 Continue` before it sends the body: reading would
    invite the body, and the 413 alone tells the client not to send it."""
    return request.headers.get("expect", "").lower() != "100-continue"


async def _drain(chunks: AsyncIterator[bytes], size: int) -> None:
    """Reads and drops the rest of a refused body, size bytes of which are read already, up to
    DRAIN_MAX_BYTES of it in all and for at most DRAIN_MAX_S."""
    try:
        async with asyncio.timeout(DRAIN_MAX_S):
            async for chunk in chunks:
                size += len(chunk)
                if size > DRAIN_MAX_BYTES:
                    return
    except (TimeoutError, ClientDisconnect):
        return


async def read_body(request: Request, limit_bytes: int) -> bytes:
    """The request body, refused with 413 before parsing once it is over limit_bytes.

    The declared Content-Length is checked before reading anything; a chunked body is counted
    as it arrives, so an undeclared large body is cut off too. The rest of a refused body is
    drained before the answer (see DRAIN_MAX_BYTES, _may_drain).
    """
    chunks = request.stream()
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > limit_bytes:
        if int(declared) <= DRAIN_MAX_BYTES and _may_drain(request):
            await _drain(chunks, 0)
        raise PayloadTooLarge(f"body of {declared} bytes, at most {limit_bytes} (max_body_bytes)")
    parts, size = [], 0
    async for chunk in chunks:
        size += len(chunk)
        if size > limit_bytes:
            if _may_drain(request):
                await _drain(chunks, size)
            raise PayloadTooLarge(f"body over {limit_bytes} bytes (max_body_bytes)")
        parts.append(chunk)
    return b"".join(parts)


# Routes --------------------------------------------------------------------------------------

router = APIRouter()


@router.get("/healthz", tags=["health"], summary="Alive")
async def healthz() -> Health:
    """Answers as long as the process serves HTTP, model or not."""
    return Health(status="alive")


@router.get(
    "/readyz",
    tags=["health"],
    summary="Ready to predict",
    response_model=Readiness,
    responses={503: {"model": Readiness, "description": "Loading, or the model could not be served"}},
)
async def readyz(runtime: RuntimeDep) -> Response:
    """200 once both networks are loaded and their manifest matches the code's contract (with
    several server processes: in every one of them, since any may take the next request)."""
    ready, reason = runtime.ready, runtime.not_ready_reason
    group = runtime.group
    if ready and group is not None and group.ready_count() < group.count:
        ready, reason = False, f"{group.count - group.ready_count()} of {group.count} server processes not ready"
    body = {"ready": ready, "reason": reason, "model": runtime.model_ref if runtime.ready else None}
    return JSONResponse(body, status_code=200 if ready else 503)


@router.get(
    "/v1/model",
    tags=["model"],
    summary="The served model's manifest",
    response_model=Manifest,
    responses=error_responses(503),
)
async def model_manifest(runtime: ReadyRuntimeDep) -> Response:
    """Name, version, contract, road, what it was trained on, metrics, export parity, and `spread`
    when the model predicts per-step spreads (sigma_x, sigma_y in every answer)."""
    assert runtime.predictor is not None
    return Response(runtime.predictor.manifest.model_dump_json(exclude_none=True), media_type="application/json")


@router.get("/metrics", tags=["health"], summary="Prometheus metrics", response_class=Response)
async def metrics(runtime: RuntimeDep) -> Response:
    """Requests by route and status, latency per stage, batch sizes, open streams and their tracks."""
    body, content_type = runtime.metrics.render()
    return Response(body, media_type=content_type)


PREDICT_BODY_DOC = {
    "requestBody": {
        "required": True,
        "content": {
            "application/json": {
                "schema": {"$ref": "#/components/schemas/PredictRequest"},
                "examples": {
                    "one_track": {
                        "summary": "One track on an explicit road",
                        "value": {
                            "tracks": [
                                {"track_id": "831", "x": EXAMPLE_X, "y": EXAMPLE_Y, "lane_markings": EXAMPLE_MARKINGS}
                            ]
                        },
                    },
                    "model_road": {
                        "summary": "Two tracks on the model's road (no lane_markings)",
                        "value": {
                            "tracks": [
                                {"track_id": "831", "x": EXAMPLE_X, "y": EXAMPLE_Y},
                                {"track_id": "832", "x": [x + 3.66 for x in EXAMPLE_X], "y": EXAMPLE_Y},
                            ]
                        },
                    },
                    "short_history": {
                        "summary": "A vehicle seen for 1 s: 10 positions (a model with contract.min_history_steps)",
                        "value": {"tracks": [{"track_id": "831", "x": EXAMPLE_SHORT_X, "y": EXAMPLE_SHORT_Y}]},
                    },
                    "with_context": {
                        "summary": "One track and a vehicle ahead of it seen for 1 s (context, not predicted)",
                        "value": {
                            "tracks": [
                                {"track_id": "831", "x": EXAMPLE_X, "y": EXAMPLE_Y, "lane_markings": EXAMPLE_MARKINGS}
                            ],
                            "context": [EXAMPLE_CONTEXT],
                        },
                    },
                },
            }
        },
    }
}


@router.post(
    "/v1/predict",
    tags=["predict"],
    summary="Predict intentions and 5 s trajectories of a batch of tracks",
    response_model=PredictResponse,
    responses=error_responses(413, 422, 503),
    openapi_extra=PREDICT_BODY_DOC,
)
async def predict(request: Request) -> Response:
    """Each track: intention probabilities, the most probable intention's trajectory and all
    three modes, in request order. The body is parsed here rather than by FastAPI, straight from
    bytes (see app/validation.py); its schema is PredictRequest."""
    # No Depends here, unlike the other routes: resolving the runtime and settings dependencies
    # cost about 0.1 ms per request, more than parsing a one-track body. The runtime is the one
    # get_runtime would give (this app's), its settings the ones get_app_settings would.
    runtime: Runtime = request.app.state.runtime
    runtime.require_ready()
    assert runtime.batcher is not None
    settings = runtime.settings
    body = await read_body(request, settings.max_body_bytes)
    with runtime.metrics.stage("validate"):
        scene = parse_predict_request(
            body,
            runtime.default_markings,
            settings.max_tracks_per_request,
            runtime.uses_surroundings,
            runtime.min_history_steps,
        )
    # Predicted in the road's frame; with a road, answered in the world's.
    to_world = None if scene.road is None else partial(world.predictions_to_world, scene.road)
    finish = render.PredictResponseRenderer(runtime.model_ref, scene.track_ids, scene.history_steps, convert=to_world)
    content = await runtime.batcher.submit(
        scene,
        finish,
        # Only a request small enough to be inlined asks: alone() costs a turn of the event loop.
        alone=runtime.batcher.may_run_inline(len(scene)) and await runtime.requests_in_flight.alone(),
    )
    return Response(content, media_type="application/json")


@router.websocket("/v1/stream")
async def stream(websocket: WebSocket, settings: SettingsDep, runtime: RuntimeDep) -> None:
    """One message per sensor frame in (StreamFrame), one answer per frame out (StreamAnswer)."""
    await websocket.accept()
    if not runtime.ready:
        error = ModelNotReady(f"model not ready: {runtime.not_ready_reason}", retry_after_s=settings.retry_after_s)
        await websocket.send_text(to_json(error.body()).decode())
        await websocket.close(code=WS_CLOSE_TRY_AGAIN_LATER)
        return
    assert runtime.batcher is not None
    state = StreamState(
        runtime.default_markings,
        settings.max_tracks_per_stream,
        settings.stream_track_timeout_s,
        with_context=runtime.uses_surroundings,
        min_steps=runtime.min_history_steps,
    )
    try:
        compact = _query_flag(websocket, "compact")
        every_frame = _query_flag(websocket, "every_frame")  # an offline replay: nothing skipped
    except InvalidInput as exc:
        await websocket.send_text(to_json(exc.body()).decode())
        await websocket.close(code=WS_CLOSE_POLICY_VIOLATION)
        return
    session = StreamSession(
        state,
        # A replay is not a sensor: its frames wait with REST work, behind the live streams.
        partial(runtime.batcher.submit, lane=Lane.REST if every_frame else Lane.STREAM),
        settings.max_ws_message_bytes,
        deadline_s=settings.stream_deadline_ms / 1000.0
        if settings.stream_deadline_ms > 0 and not every_frame
        else None,
        compact=compact,
        skip_superseded=not every_frame,
    )
    metrics = runtime.metrics
    metrics.open_streams.inc()
    try:
        await serve_connection(websocket, session, metrics)
    except WebSocketDisconnect:
        pass
    except asyncio.CancelledError:
        # uvicorn cancels the handlers still running when its graceful shutdown times out: here a
        # stream whose client stopped reading, so that its answer cannot be sent. Re-raised, the
        # cancellation would be logged as an application error with a traceback; the handler ends
        # here instead, which is all the cancellation asked for, and says so in one line.
        logger.warning("stream ended by the shutdown while its client was not reading its answers")
    finally:
        metrics.open_streams.dec()


def _query_flag(websocket: WebSocket, name: str) -> bool:
    """A true / false query parameter of the connection (absent: false); InvalidInput names it."""
    value = websocket.query_params.get(name)
    if value is None or value.lower() in ("false", "0"):
        return False
    if value.lower() in ("true", "1"):
        return True
    raise InvalidInput(f"{name}: query parameter must be true or false, got {value!r}", field=name)


class PlainRoute(Route):
    """A Starlette route that, like FastAPI's, names itself in the scope (metrics label by it)."""

    def matches(self, scope: Scope) -> tuple[Match, Scope]:
        match, child_scope = super().matches(scope)
        if match != Match.NONE:
            child_scope["route"] = self
        return match, child_scope


# The app -------------------------------------------------------------------------------------

DESCRIPTION = f"""
Intention-aware trajectory prediction of surrounding vehicles (dual LSTM).

Coordinates: x lateral (m, growing to the right, road-aligned frame), y longitudinal (m, direction
of travel), at 10 Hz, oldest first. Errors always come as `ErrorResponse`.

**History length**: a track's history is {MIN_HISTORY_STEPS} to {HISTORY_STEPS} steps, ending now, for a model
that takes short histories (`/v1/model`: `contract.min_history_steps`); any other model needs
{HISTORY_STEPS}, and a shorter history is a 422 naming the field and the model's minimum. Every
prediction says how many steps it was made from (`history_steps`).

**World coordinates**: with a `Road` (the request's `road`, or a stream connection's first frame's),
positions in and out are world positions (m, y to the left of x as in ROS) on a curved road: the
service places them along the road's reference line and back. See `Road` for what it must be.

**Scenes**: the tracks of one request, and those of one stream frame, are one scene: one road,
histories ending at the same instant. A model that sees the surrounding vehicles (`/v1/model`:
`contract.features` with the neighbour slots) gives each track its leaders and followers in its own
lane and the lanes beside it among the scene's other vehicles: the other tracks, a request's
`context` (vehicles not predicted, seen for 1 to 50 steps), a stream's tracks still warming up.
Other models accept `context` and ignore it.

**WebSocket `/v1/stream`**: send one `StreamFrame` per sensor frame; each frame is answered, in
order, with a `StreamAnswer` (predictions for the tracks seen for the model's shortest history,
its `min_history_steps` frames or {HISTORY_STEPS}, from up to their last {HISTORY_STEPS} steps; the others
listed as `warming_up`). A frame refused as a whole (malformed JSON, wrong types, `t` not later than the
previous frame, bad lane markings, over `max_ws_message_bytes`) is answered with one
`ErrorResponse` instead, and the connection stays open. A track refused alone (off the road, more
than `max_tracks_per_stream`) gets an `ErrorResponse` naming its `track_id` before the frame's
answer. Tracks unseen for `stream_track_timeout_s` of frame time are dropped.
Streams are served ahead of REST. A frame whose inference has not started within `stream_deadline_ms`
of its arrival, or behind which a newer frame of the connection is already waiting, is taken into
the histories and answered with an `ErrorResponse` of code `frame_skipped` (its `t` and `reason`)
instead of predictions (`/v1/stream?every_frame=true`: never, for a client replaying a recording ahead of
its answers). `/v1/stream?compact=true` answers each frame with a `CompactStreamAnswer`
(the step times once, no `trajectory` beside `modes[0]`).
"""

DOCUMENTED_MODELS = (PredictRequest, StreamFrame, StreamAnswer, CompactStreamAnswer, ErrorResponse)
"""Schemas put into the OpenAPI components although no FastAPI-parsed parameter refers to them."""


def _package_version() -> str:
    try:
        return version("trajpred")
    except PackageNotFoundError:
        return "0+unknown"


def _add_component_schemas(app: FastAPI) -> None:
    generate = app.openapi

    def openapi() -> dict[str, Any]:
        if app.openapi_schema is None:
            schema = generate()
            _, defs = models_json_schema(
                [(m, "validation") for m in DOCUMENTED_MODELS], ref_template="#/components/schemas/{model}"
            )
            components = schema.setdefault("components", {}).setdefault("schemas", {})
            for name, definition in defs.get("$defs", {}).items():
                components.setdefault(name, definition)
        return app.openapi_schema

    app.openapi = openapi  # type: ignore[method-assign]


def create_app(
    settings: Settings | None = None, predictor: PredictorLike | None = None, group: ProcessGroup | None = None
) -> FastAPI:
    """The service. settings: default from the environment; predictor: serve this one instead of
    loading settings' model (tests inject doubles here); group: the server processes of the host
    this one is one of (app/processes.py), None for a process serving alone."""
    settings = settings if settings is not None else get_settings()
    runtime = Runtime(settings, predictor, group)

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        await runtime.start()
        try:
            yield
        finally:
            await runtime.stop()

    app = FastAPI(
        title="trajpred",
        version=_package_version(),
        description=DESCRIPTION,
        lifespan=lifespan,
        # FastAPI's OpenTelemetry hooks checked the (unconfigured) providers and the environment
        # on every request: about a tenth of the event loop's time per one-track request. The
        # service has its own Prometheus metrics (/metrics).
        telemetry={"tracing": False, "metrics": False, "logs": False, "operation_spans": False},
    )
    app.state.runtime = runtime
    for exc_type in (ServiceError, HTTPException, RequestValidationError, Exception):
        app.add_exception_handler(exc_type, handle_service_error)
    app.add_middleware(
        AdmissionMiddleware,
        max_in_flight=settings.max_in_flight_requests,
        refusal=lambda: runtime.batcher.refusal() if runtime.batcher is not None else None,
        retry_after_s=settings.retry_after_s,
        in_flight=runtime.requests_in_flight,
    )  # innermost: a request without a valid key never takes a place in flight
    api_key = settings.api_key.get_secret_value() if settings.api_key is not None else None
    security.install(app, api_key, settings.cors_origins)  # before metrics, so metrics count refusals
    app.add_middleware(MetricsMiddleware, metrics=runtime.metrics)
    app.include_router(router)
    # The hot route also as a plain Starlette route, matched first: the same endpoint without
    # FastAPI's per-request handling (dependency solving, its context managers), which took about
    # a tenth of the event loop's time per one-track request. The APIRoute above stays for the
    # OpenAPI document and is never reached for POST.
    app.router.routes.insert(0, PlainRoute("/v1/predict", predict, methods=["POST"]))
    _add_component_schemas(app)
    return app
