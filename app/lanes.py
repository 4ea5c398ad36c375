"""Where work waits in the batcher, and what a frame's deadline is (app/batcher.py).

Stream frames and REST requests wait in separate lanes, streams served first; across the host's
server processes each publishes its stream work (HostStreams, app.processes.ProcessGroup); a
stream frame may carry a Deadline, after which it is answered with the deadline's error.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

from app.errors import ServiceError


class Lane(enum.IntEnum):
    """Where a submission waits; a lower value is served first."""

    STREAM = 0  # WS /v1/stream frames
    REST = 1  # POST /v1/predict


class HostStreams(Protocol):
    """Stream work on the whole host (app.processes.ProcessGroup): each process publishes its own
    tracks of stream frames queued or being predicted, and reads the other processes' sum."""

    def set_stream_tracks(self, tracks: int) -> None: ...

    def stream_tracks_elsewhere(self) -> int: ...


@dataclass(frozen=True)
class Deadline:
    """When a job's answer is due, and what answers it if it cannot be: a stream frame's
    (app.errors.FrameSkipped), or REST work's held behind frames (app.errors.Overloaded).

    at_s: time.monotonic() s; missed: the error the caller gets once a worker finds the job still
    queued, none of it started, after at_s."""

    at_s: float
    missed: Callable[[], ServiceError]
