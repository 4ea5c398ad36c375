"""Service settings: read from the environment (prefix TRAJPRED_), injected into routes.

Importing this module reads nothing; `get_settings()` builds the settings once, on first use, and
routes receive them through FastAPI's dependency injection so tests can pass their own.
`trajpred serve` takes the same settings as command-line options (app/cli_serve.py).
"""

from __future__ import annotations

import json
import re
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import Field, SecretStr, field_validator, model_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict

from app.core.manifest import MANIFEST_FILE
from app.cpus import usable_cores

REPO_MODEL_STORE = Path(__file__).resolve().parent.parent / "model_store"
"""The repository's model store, `model_store/<name>/<version>/`, found relative to the package."""


def default_model_store() -> Path:
    """./model_store when run from a checkout (a plain `pip install .` puts the package in
    site-packages, away from the store), else the store beside the package (editable installs)."""
    here = Path.cwd() / "model_store"
    return here if here.is_dir() else REPO_MODEL_STORE


class ModelStoreError(LookupError):
    """No model directory can be chosen from the settings and the model store."""


MAX_PROCESSES = 64
"""Most server processes one service runs (and the default's cap on a host of more cores)."""


class Settings(BaseSettings):
    """Everything the service can be configured with; each field is also env var TRAJPRED_<NAME>."""

    model_config = SettingsConfigDict(env_prefix="TRAJPRED_", extra="forbid")

    # Which model
    model_dir: Path | None = Field(
        default=None,
        description="Explicit model directory (with manifest.json); overrides the model store lookup.",
    )
    model_store: Path = Field(
        default_factory=default_model_store, description="Model repository laid out as <name>/<version>/."
    )
    model_name: str | None = Field(
        default=None, description="Model name in the store; needed only if the store holds several."
    )
    model_version: str | None = Field(
        default=None, description="Model version in the store; default: the newest (natural sort)."
    )

    # ONNX Runtime and inference threads: one intra-op thread per session and one session call per
    # worker thread is what uses both cores of the 2-core target: a second intra-op thread did not
    # speed up ORT's LSTM kernel here, two sessions called at once run side by side at nearly full
    # speed (docs/PERFORMANCE.md, "Where the time goes").
    intra_op_threads: int = Field(default=1, ge=1, description="ONNX Runtime intra-op threads per call.")
    inter_op_threads: int = Field(default=1, ge=1, description="ONNX Runtime inter-op threads.")
    workers: int = Field(default=2, ge=1, description="Inference worker threads (of each server process).")
    # Server processes on one port (app/processes.py): each has its own GIL, event loop, ONNX
    # Runtime sessions and batcher, so the event loop's Python no longer caps the host at the 1.3
    # cores one process used of two (docs/PERFORMANCE.md). The default counts the cores this
    # process may use (affinity, cgroup quota: app/cpus.py), not the host's. 1: one process, no fork.
    processes: int = Field(
        # Looked up when called (tests replace it); capped, so a host of more cores still starts.
        default_factory=lambda: min(usable_cores(), MAX_PROCESSES),
        ge=1,
        le=MAX_PROCESSES,
        description=(
            f"Server processes sharing the port; default: one per core this process may use, at most {MAX_PROCESSES}."
        ),
    )

    # Micro-batching
    # 16: per track, ONNX Runtime is as fast from 8 to 32 tracks a call (0.25 ms with the three
    # modes) and slower at 64, so smaller calls cost nothing and spread a burst over both workers.
    # 8, 16 and 32 side by side (benchmark scenarios, three alternations each, medians; single runs
    # spread by up to 15 %): 32 clients 1,906 / 1,952 / 1,904 req/s, 64-track requests 4,032 /
    # 4,506 / 4,032 tracks/s; 16 used 15 MB less resident memory than 32. A 64-track request is
    # split into four calls, which both workers share.
    max_batch_tracks: int = Field(default=16, ge=1, description="Most tracks in one inference call.")
    # 0 by default, as Triton's max queue delay: a lone request is not held back, and batches still
    # form under load from what queues up while the workers are busy. Measured here: a 1 ms wait
    # added 1 ms to the 4 ms median of one-track requests from a sequential client.
    max_wait_ms: float = Field(
        default=0.0, ge=0.0, le=1000.0, description="Longest a queued track waits for its batch to fill, ms."
    )
    queue_limit_tracks: int = Field(
        default=4096, ge=1, description="Tracks waiting for inference beyond which requests get 503."
    )
    # A bound on waiting rather than only on tracks: 4,096 queued tracks are 1-2 s of work on two
    # cores, an answer too late for a 10 Hz driving stack; 250 ms is two and a half of its frames.
    max_queue_wait_ms: float = Field(
        default=250.0,
        ge=0.0,
        description="Refuse (503) new work while what is queued would take longer than this, ms; 0: no bound.",
    )
    # A request this small, alone in flight while the workers are idle, is computed on the event
    # loop: no batch to form, and the hand-offs to a worker and back cost about 0.3 ms of a 1.4 ms
    # one-track request here. 4 tracks block the loop for about 0.6 ms, no longer than parsing a
    # 64-track body does; under load requests are never alone and go to the workers.
    inline_max_tracks: int = Field(
        default=4,
        ge=0,
        description="Tracks of a lone request (none other in flight, workers idle) run on the event loop; 0: never.",
    )
    retry_after_s: int = Field(default=1, ge=0, description="Retry-After sent with 503 answers, s.")
    # Admission before the body is read (app/admission.py). 128 is four times the 32 concurrent
    # clients the benchmark drives, and bounds what waits to 128 bodies of at most max_body_bytes.
    max_in_flight_requests: int = Field(
        default=128, ge=1, description="POST /v1/predict requests in flight beyond which new ones get 503 unread."
    )

    # Request limits
    max_tracks_per_request: int = Field(default=1024, ge=1, description="Tracks in one POST /v1/predict.")
    max_body_bytes: int = Field(default=4 * 1024 * 1024, ge=1, description="Largest request body, bytes.")
    max_ws_message_bytes: int = Field(
        default=1024 * 1024, ge=1, description="Largest WebSocket message answered normally, bytes."
    )
    max_tracks_per_stream: int = Field(
        default=1024, ge=1, description="Tracks one WebSocket connection may follow at once."
    )
    stream_track_timeout_s: float = Field(
        default=1.0, gt=0.0, description="A stream track unseen for longer than this (frame time, s) is dropped."
    )

    # Server
    host: str = Field(default="127.0.0.1", description="Address to listen on.")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port (0: any free port).")
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field(
        default="info", description="Log level of the service and of uvicorn."
    )

    # Access (app/security.py). SecretStr: the key never shows in a repr, a log line or an error.
    api_key: SecretStr | None = Field(
        default=None, description="If set, every /v1 route and the stream require this key; empty means unset."
    )
    # NoDecode: read "https://a,https://b" as given rather than as JSON (see _split_origins).
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list, description="Origins allowed by CORS, comma-separated; empty (default): no CORS."
    )

    @field_validator("api_key", mode="before")
    @classmethod
    def _empty_key_is_unset(cls, value: Any) -> Any:
        # TRAJPRED_API_KEY= (set but empty) must not turn on a check that "" would pass.
        return None if value == "" else value

    @field_validator("cors_origins", mode="before")
    @classmethod
    def _split_origins(cls, value: Any) -> Any:
        # The environment and the command line give one string: a JSON list or comma-separated.
        if isinstance(value, str):
            text = value.strip()
            if text.startswith("["):
                return json.loads(text)
            return [part.strip() for part in text.split(",") if part.strip()]
        return value

    @model_validator(mode="after")
    def _queue_holds_largest_submission(self) -> Settings:
        # A request is admitted whole or not at all, so a queue smaller than the largest request
        # (or stream frame) would answer 503 to it forever.
        largest = max(self.max_tracks_per_request, self.max_tracks_per_stream)
        if self.queue_limit_tracks < largest:
            raise ValueError(
                f"queue_limit_tracks ({self.queue_limit_tracks}) must be at least max_tracks_per_request "
                f"and max_tracks_per_stream ({largest}), or the largest submission is never admitted"
            )
        return self

    def resolve_model_dir(self) -> Path:
        """The model directory to serve: model_dir if set, else the store's newest version.

        Raises ModelStoreError naming what is missing; does not check the manifest itself.
        """
        if self.model_dir is not None:
            return self.model_dir
        store = self.model_store
        if not store.is_dir():
            raise ModelStoreError(f"model store {store} does not exist (set TRAJPRED_MODEL_DIR)")
        if self.model_name is not None:
            name_dir = store / self.model_name
        else:
            names = _visible_dirs(store)
            if not names:
                raise ModelStoreError(f"model store {store} holds no model (set TRAJPRED_MODEL_DIR)")
            if len(names) > 1:
                listed = ", ".join(sorted(d.name for d in names))
                raise ModelStoreError(f"model store {store} holds several models ({listed}): set TRAJPRED_MODEL_NAME")
            name_dir = names[0]
        if self.model_version is not None:
            return name_dir / self.model_version
        versions = [d for d in _visible_dirs(name_dir) if (d / MANIFEST_FILE).is_file()]
        if not versions:
            raise ModelStoreError(f"{name_dir} holds no model version with a {MANIFEST_FILE}")
        return max(versions, key=lambda d: _natural_key(d.name))


def _visible_dirs(parent: Path) -> list[Path]:
    # Export stages into hidden siblings (".<version>.xxxx") and renames them into place: never
    # pick one of those half-written directories.
    if not parent.is_dir():
        return []
    return [d for d in parent.iterdir() if d.is_dir() and not d.name.startswith(".")]


def _natural_key(name: str) -> tuple:
    """Sort key under which "v10" > "v9" and "2024-05-10" > "2024-05-09"."""
    return tuple((0, int(part), "") if part.isdigit() else (1, 0, part) for part in re.split(r"(\d+)", name))


@lru_cache
def get_settings() -> Settings:
    """The process's settings from the environment, built once; a FastAPI dependency."""
    return Settings()
