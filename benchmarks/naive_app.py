"""The naive baseline: what a first version of the service would be.

A minimal FastAPI app with the same POST /v1/predict and WS /v1/stream contract as the service,
running the PyTorch modules eagerly, one track per call, no batching: FastAPI parses and
validates the body into pydantic models, a plain `def` route (FastAPI runs it in its thread
pool) predicts each track in turn, and the response model validates and serialises the answer.
The steps around the networks are app.predictor.PredictionPipeline's, and the stream windows
app.stream.StreamState's, and it rounds them as app.render does (ANSWER_DECIMALS), so its answers
are the service's (up to PyTorch vs ONNX Runtime, 1e-4, and the rounding that may tip a value a
millimetre) and of the same size. One exception, being naive: it predicts every track alone, its
surroundings unknown, so a model that sees the surroundings answers a scene's tracks (a request of
several, a stream frame) as the service answers single-track requests (with its lone networks, if
it has them), not as the service answers the scene.

Not a straw man: access logging is off (as in `trajpred serve`), inference runs under
torch.inference_mode on one intra-op thread (as the service's ONNX Runtime sessions: on 2 shared
cores PyTorch's default of two spinning OpenMP threads made one-track requests 2-3x slower),
uvicorn picks the same event loop and HTTP parser as for the service.

    python -m benchmarks.naive_app --model-dir model_store/dual_lstm/3 --port 8001
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np
from fastapi import FastAPI, HTTPException, WebSocket, WebSocketDisconnect
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError

from app.core import road
from app.core.contract import INTENTIONS
from app.core.manifest import Manifest, load_manifest
from app.errors import ServiceError, from_validation_error
from app.predictor import PredictionPipeline, Predictions
from app.render import ANSWER_DECIMALS
from app.schemas import PredictRequest, PredictResponse, StreamAnswer, StreamFrame
from app.stream import StreamState

MAX_TRACKS_PER_STREAM = 1024  # as the service's defaults (app/settings.py)
STREAM_TRACK_TIMEOUT_S = 1.0


def torch_pipeline(model_dir: Path) -> tuple[PredictionPipeline, Manifest]:
    """(the pipeline on the model's PyTorch modules, and on its lone networks' if it has them; its
    manifest)."""
    import torch

    from training.export import load_pytorch_networks

    torch.set_num_threads(1)

    manifest = load_manifest(model_dir)
    networks = load_pytorch_networks(model_dir)

    def as_function(module: torch.nn.Module):
        def run(features: np.ndarray) -> np.ndarray:
            with torch.inference_mode():
                return module(torch.from_numpy(features)).numpy()

        return run

    pipeline = PredictionPipeline(
        as_function(networks["intention"]),
        as_function(networks["trajectory"]),
        np.asarray(manifest.road.markings, dtype=np.float64),
        tuple(manifest.contract["features"]),  # the model's inputs (a short-history model has more)
        torch_pipeline(model_dir / manifest.lone_networks)[0] if manifest.lone_networks else None,
    )
    return pipeline, manifest


def track_prediction(track_id: str, p: Predictions, history_steps: int) -> dict[str, Any]:
    """One TrackPrediction from the Predictions of one track (modes most probable first), made from
    history_steps steps of history."""
    probabilities = p.probabilities[0]
    order = sorted(range(len(INTENTIONS)), key=lambda k: -probabilities[k])
    modes = [
        {
            "intention": INTENTIONS[k],
            "probability": float(probabilities[k]),
            "x": p.mode_x[0, k].round(ANSWER_DECIMALS).tolist(),
            "y": p.mode_y[0, k].round(ANSWER_DECIMALS).tolist(),
        }
        for k in order
    ]
    return {
        "track_id": track_id,
        "history_steps": history_steps,
        "intention": {name: float(probabilities[k]) for k, name in enumerate(INTENTIONS)},
        "trajectory": {"t": p.time_s.round(ANSWER_DECIMALS).tolist(), "x": modes[0]["x"], "y": modes[0]["y"]},
        "modes": modes,
    }


def create_naive_app(model_dir: Path) -> FastAPI:
    pipeline, manifest = torch_pipeline(model_dir)
    model_ref = {"name": manifest.name, "version": manifest.version}
    app = FastAPI(title="trajpred naive baseline")

    def predict_one(track_id: str, x: np.ndarray, y: np.ndarray, markings: np.ndarray | None) -> dict[str, Any]:
        """x, y: (1, HISTORY_STEPS) m, one track: one call of each network (a row per distinct mode)."""
        return track_prediction(track_id, pipeline.predict(x, y, markings), int(np.isfinite(x).sum()))

    @app.get("/readyz")
    def readyz() -> dict[str, Any]:
        return {"ready": True, "reason": None, "model": model_ref}

    @app.get("/v1/model")
    def model() -> dict[str, Any]:
        return manifest

    @app.post("/v1/predict", response_model=PredictResponse)
    def predict(request: PredictRequest) -> dict[str, Any]:
        predictions = []
        for i, track in enumerate(request.tracks):
            try:
                markings = None if track.lane_markings is None else road.validate_markings(track.lane_markings)
                road.check_on_road(np.asarray(track.x), pipeline.default_markings if markings is None else markings)
            except road.RoadGeometryError as exc:
                raise HTTPException(422, f"tracks[{i}]: {exc}") from exc
            predictions.append(predict_one(track.track_id, np.array([track.x]), np.array([track.y]), markings))
        return {"model": model_ref, "predictions": predictions}

    @app.websocket("/v1/stream")
    async def stream(websocket: WebSocket) -> None:
        await websocket.accept()
        state = StreamState(pipeline.default_markings, MAX_TRACKS_PER_STREAM, STREAM_TRACK_TIMEOUT_S)
        try:
            while True:
                message = await websocket.receive_text()
                try:
                    update = state.apply(StreamFrame.model_validate_json(message))
                except ValidationError as exc:
                    await websocket.send_json(from_validation_error(exc, root="message").body())
                    continue
                except ServiceError as exc:  # out of order, bad lane markings, duplicate ids
                    await websocket.send_json(exc.body())
                    continue
                for error in update.rejected:
                    await websocket.send_json(error.body())

                def predict_ready(update=update) -> list[dict[str, Any]]:
                    return [
                        predict_one(tid, update.x[i : i + 1], update.y[i : i + 1], state.road)
                        for i, tid in enumerate(update.ready)
                    ]

                predictions = await run_in_threadpool(predict_ready)
                answer = StreamAnswer(t=update.t, predictions=predictions, warming_up=update.warming_up)
                await websocket.send_text(answer.model_dump_json())
        except WebSocketDisconnect:
            pass

    return app


def main(argv: list[str] | None = None) -> int:
    import uvicorn

    parser = argparse.ArgumentParser(description="the naive baseline of `trajpred bench`")
    parser.add_argument("--model-dir", type=Path, required=True)
    parser.add_argument("--host", default="127.0.0.1")
    parser.add_argument("--port", type=int, default=8001)
    args = parser.parse_args(argv)
    app = create_naive_app(args.model_dir)
    uvicorn.run(app, host=args.host, port=args.port, log_level="warning", access_log=False)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
