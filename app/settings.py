"""Service settings: read from the environment (prefix TRAJPRED_), injected into routes.

Importing this module reads nothing; `get_settings()` builds the settings once, on first use, and
routes receive them through FastAPI's dependency injection so tests can pass their own.

Each setting is described once, by its field here: `trajpred serve`'s options are made from the
fields (app/cli_serve.py), and so is the settings table of docs/API.md (`python -m app.settings
--markdown` prints it; tests/test_settings_docs.py holds the two equal). A field whose default is
computed when the settings are made (a default_factory) says in DEFAULT_TEXT what the default is.
"""

from __future__ import annotations

import json
import re
import sys
from functools import lru_cache
from pathlib import Path
from typing import Annotated, Any, Literal, get_args, get_origin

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

DEFAULT_TEXT = "default_text"
"""The json_schema_extra key of a field whose default is computed: what the default is, in words."""


class Settings(BaseSettings):
    """Everything the service can be configured with; each field is also env var TRAJPRED_<NAME>."""

    model_config = SettingsConfigDict(env_prefix="TRAJPRED_", extra="forbid")

    # Which model
    model_dir: Path | None = Field(
        default=None,
        description="An explicit model directory (with manifest.json) to serve; overrides the model store lookup.",
    )
    model_store: Path = Field(
        default_factory=default_model_store,
        description="The model repository, laid out as NAME/VERSION/; its newest version is served.",
        json_schema_extra={DEFAULT_TEXT: "./model_store in a checkout, else the store beside the package"},
    )
    model_name: str | None = Field(
        default=None, description="The model's name in the store; needed only if the store holds several."
    )
    model_version: str | None = Field(
        default=None, description="The model's version in the store; unset: the newest (natural sort: 10 after 9)."
    )

    # Parallelism comes from worker threads, each calling the sessions with one intra-op thread:
    # ONNX Runtime's LSTM kernel gains nothing from a second intra-op thread, while calls from
    # separate threads run side by side on separate cores (docs/PERFORMANCE.md, "The numbers behind
    # the defaults", as for every choice below).
    intra_op_threads: int = Field(default=1, ge=1, description="ONNX Runtime intra-op threads per session call.")
    inter_op_threads: int = Field(default=1, ge=1, description="ONNX Runtime inter-op threads per session call.")
    workers: int = Field(default=2, ge=1, description="Inference worker threads of each server process.")
    # Server processes on one port (app/processes.py): one process's event loop, parsing and
    # rendering share one GIL, which keeps a process to about one core's worth of Python however
    # many cores the host has; each process has its own GIL, sessions and batcher. The default
    # counts the cores this process may use (affinity, cgroup quota: app/cpus.py), not the host's.
    processes: int = Field(
        # Looked up when called (tests replace it); capped, so a host of more cores still starts.
        default_factory=lambda: min(usable_cores(), MAX_PROCESSES),
        ge=1,
        le=MAX_PROCESSES,
        description="Server processes sharing the port; 1: a single process, no fork.",
        json_schema_extra={DEFAULT_TEXT: f"one per core this process may use, at most {MAX_PROCESSES}"},
    )

    # Micro-batching
    # Per track, an inference call costs about the same over a range of batch sizes and more beyond
    # it, so calls at the lower end of that range cost nothing and spread a burst over every worker;
    # the default was the best of the sizes tried side by side.
    max_batch_tracks: int = Field(
        default=16,
        ge=1,
        description="Most tracks in one inference call; a larger request is split into calls the workers share.",
    )
    # 0 by default, as Triton's max queue delay: any wait is added whole to a lone request's
    # latency, and under load batches form anyway from what queues up while the workers are busy.
    max_wait_ms: float = Field(
        default=0.0,
        ge=0.0,
        le=1000.0,
        description="Longest a queued track waits for its batch to fill, ms; 0: take what is queued.",
    )
    queue_limit_tracks: int = Field(
        default=4096, ge=1, description="Tracks waiting for inference beyond which requests get 503."
    )
    # A bound on waiting rather than only on tracks: how long a full queue takes to drain depends
    # on the machine, and a driving stack at 10 Hz cannot use an answer several of its frames late.
    # The default is two and a half such frames.
    max_queue_wait_ms: float = Field(
        default=250.0,
        ge=0.0,
        description=(
            "New work gets 503 while what is queued would take longer than this at the measured drain rate, ms; "
            "0: no bound."
        ),
    )
    # A lone small request needs no batch, and handing it to a worker and back is a large share of
    # its time. The bound keeps how long it blocks the event loop within what parsing a large
    # request body costs the loop anyway; under load requests are never alone and go to the workers.
    inline_max_tracks: int = Field(
        default=4,
        ge=0,
        description=(
            "A request of at most this many tracks, alone in flight while the workers are idle, runs on the "
            "event loop (two thread hand-offs saved); 0: never."
        ),
    )
    retry_after_s: int = Field(default=1, ge=0, description="Retry-After sent with 503 answers, s.")
    # Admission before the body is read (app/admission.py): the bound caps the memory of waiting
    # bodies at this many times max_body_bytes, and leaves room for four times the 32 concurrent
    # clients the benchmark drives.
    max_in_flight_requests: int = Field(
        default=128,
        ge=1,
        description=(
            "POST /v1/predict requests in flight, over all server processes, beyond which a new one gets 503 "
            "before its body is read."
        ),
    )

    # Request limits
    max_tracks_per_request: int = Field(default=1024, ge=1, description="Most tracks in one POST /v1/predict.")
    max_body_bytes: int = Field(
        default=4 * 1024 * 1024, ge=1, description="Largest request body, bytes; a larger one gets 413."
    )
    max_ws_message_bytes: int = Field(
        default=1024 * 1024, ge=1, description="Largest WebSocket message answered normally, bytes."
    )
    max_tracks_per_stream: int = Field(
        default=1024, ge=1, description="Tracks one WebSocket connection may follow at once."
    )
    # A 10 Hz sensor's frame is worth something until its next one; a frame that cannot be answered
    # within this of its arrival is answered frame_skipped rather than late (app/stream.py).
    stream_deadline_ms: float = Field(
        default=100.0,
        ge=0.0,
        description=(
            "A stream frame whose inference has not started this long after its arrival is answered "
            "frame_skipped (reason deadline) instead, ms; 0: no deadline."
        ),
    )
    stream_track_timeout_s: float = Field(
        default=1.0, gt=0.0, description="A stream track unseen for longer than this (frame time, s) is dropped."
    )

    # Server
    host: str = Field(default="127.0.0.1", description="Address to listen on.")
    port: int = Field(default=8000, ge=0, le=65535, description="TCP port; 0: any free port.")
    log_level: Literal["critical", "error", "warning", "info", "debug"] = Field(
        default="info", description="Log level of the service and of uvicorn; debug also logs every request."
    )

    # Access (app/security.py). SecretStr: the key never shows in a repr, a log line or an error.
    api_key: SecretStr | None = Field(
        default=None,
        description=(
            "If set, every /v1 route and the stream require this key (X-API-Key or Authorization: Bearer; the "
            "stream also takes ?api_key=), and a wrong or missing one gets 401; /healthz, /readyz, /metrics "
            "and the API docs stay open. Empty means unset. Prefer the environment: a command line is visible to ps."
        ),
    )
    # NoDecode: read "https://a,https://b" as given rather than as JSON (see _split_origins).
    cors_origins: Annotated[list[str], NoDecode] = Field(
        default_factory=list,
        description="Origins allowed by CORS, comma-separated (or a JSON list); unset, there is no CORS at all.",
        json_schema_extra={DEFAULT_TEXT: "unset"},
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


# ----------------------------------------------------------------------------------------------
# Describing the settings: the command line (app/cli_serve.py) and docs/API.md


def env_name(name: str) -> str:
    """The environment variable of a setting: TRAJPRED_<NAME>."""
    return Settings.model_config["env_prefix"] + name.upper()


def option_name(name: str) -> str:
    """The `trajpred serve` option of a setting: --name-with-dashes."""
    return "--" + name.replace("_", "-")


def _mib(value: int) -> str:
    return f"{value} ({value // (1024 * 1024)} MiB)" if value % (1024 * 1024) == 0 else str(value)


def default_text(name: str) -> str:
    """A setting's default in words: its value, "unset", or what a computed default is."""
    field = Settings.model_fields[name]
    extra = field.json_schema_extra if isinstance(field.json_schema_extra, dict) else {}
    if DEFAULT_TEXT in extra:
        return str(extra[DEFAULT_TEXT])
    if field.default_factory is not None:
        raise TypeError(f"Settings.{name}: a computed default needs json_schema_extra[{DEFAULT_TEXT!r}]")
    value = field.default
    if value is None:
        return "unset"
    if isinstance(value, bool):
        return str(value).lower()
    if isinstance(value, float):
        return f"{value:g}"
    if isinstance(value, int) and name.endswith("_bytes"):
        return _mib(value)
    return str(value)


def meaning(name: str) -> str:
    """What a setting does: its description, and the values a choice may take."""
    field = Settings.model_fields[name]
    text = field.description or ""
    if get_origin(field.annotation) is Literal:
        text += " One of " + ", ".join(str(choice) for choice in get_args(field.annotation)) + "."
    return text


def markdown_table() -> str:
    """The settings table of docs/API.md: one row per field of Settings, in their order."""
    rows = ["| variable, option | default | meaning |", "|---|---|---|"]
    for name in Settings.model_fields:
        rows.append(f"| `{env_name(name)}`, `{option_name(name)}` | {default_text(name)} | {meaning(name)} |")
    return "\n".join(rows) + "\n"


if __name__ == "__main__":
    if sys.argv[1:] != ["--markdown"]:
        sys.exit("usage: python -m app.settings --markdown   (prints the settings table of docs/API.md)")
    sys.stdout.write(markdown_table())
