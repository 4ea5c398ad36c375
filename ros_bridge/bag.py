"""`trajpred bag`: recordings as TrackedObjects bags, and TrackedObjects bags predicted into PredictedObjects.

rosbags only (pure Python, no ROS install): the types are registered from the project's .msg text
(messages.typestore), the messages are the CDR bytes of cdr.py, so the bags hold exactly what the
node reads and writes. An output path ending in .mcap is one MCAP file (what Foxglove opens and
`ros2 bag play` takes); any other path is a rosbag2 directory (metadata.yaml and an MCAP file).

From a recording (an NGSIM-format file, a highD recording: training.data's readers), every 0.1 s
frame becomes one TrackedObjects at that stamp in the map frame, with every vehicle in sight:

- positions from the road frame to the world: with --road, a recording's (x, y) is the offset from
  the road file's reference line and the arc length along it; without, the road is straight along
  the world x axis (world x = the recording's y, world y = minus its x, so that "right" stays
  right), and that road is written beside the bag (`NAME.road.yaml`) for `trajpred ros` and
  `trajpred bag --in`;
- the pose is the box centre (NGSIM's front-bumper positions moved back half a length along the
  heading), the heading that of the motion (the road's where the vehicle stands still); twist and
  acceleration in the vehicle's own frame (forward speed and acceleration, yaw rate), with nominal
  covariances: simulated or recorded positions carry none;
- the shape a bounding box of the vehicle's length and a width and height by class (NGSIM class 1
  motorcycle, 2 car, 3 truck), the classification that class with probability 1, the object id a
  UUID made from the recording and the vehicle.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import shutil
import tempfile
import urllib.request
import uuid
from collections import deque
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from app.core.contract import DT_S
from app.core.reference_line import ReferenceLine, band_of
from ros_bridge import cdr
from ros_bridge.convert import Outcome, predicted_objects, stream_frame
from ros_bridge.messages import PREDICTED_OBJECTS, PREDICTED_TOPIC, TRACKED_OBJECTS, TRACKED_TOPIC, typestore
from ros_bridge.objects import AVAILABLE, CAR, MOTORCYCLE, TRUCK, Header, Shape, TrackedObject
from ros_bridge.road import DEFAULT_FRAME, RoadFile, load_road, write_road
from ros_bridge.stream import StreamClient, StreamDown

LABEL_BY_CLASS = {1: MOTORCYCLE, 2: CAR, 3: TRUCK}
WIDTH_BY_CLASS_M = {1: 0.8, 2: 1.8, 3: 2.5}
HEIGHT_BY_CLASS_M = {1: 1.5, 2: 1.5, 3: 3.5}
"""Recordings carry no widths or heights: typical ones by NGSIM vehicle class."""

STRAIGHT_MARGIN_M = 50.0
"""A straight road reaches this far before the first position and after the last, m."""

STANDING_MPS = 0.5
"""Below this speed a vehicle's heading is the road's rather than its jittery motion's."""

POSE_VARIANCE = (0.04, 0.04, 0.01, 1e-4, 1e-4, 0.0025)  # x y z m^2, roll pitch yaw rad^2: nominal
TWIST_VARIANCE = (0.09, 0.04, 0.01, 1e-4, 1e-4, 0.0025)
ACCEL_VARIANCE = (0.25, 0.25, 0.01, 1e-4, 1e-4, 0.01)

IN_FLIGHT = 4
"""Frames the bag tool keeps in flight on the stream: enough to hide the round trip."""

UUID_NAMESPACE = uuid.UUID("7d0c5a52-8f40-4c4e-9a55-3f1f2c61a5d2")


def _diagonal(values) -> np.ndarray:
    return np.diag(np.asarray(values, dtype=np.float64)).reshape(36)


@dataclass
class _VehicleTrack:
    """One recorded vehicle in the world, a row per step."""

    object_id: bytes
    first_frame: int
    label: int
    shape: Shape
    pose: np.ndarray  # (T, 7)
    twist: np.ndarray  # (T, 6)
    acceleration: np.ndarray  # (T, 6)


def recording_to_bag(
    path: str,
    out: str,
    index: int = 0,
    road_file: str | None = None,
    topic: str = TRACKED_TOPIC,
    start_s: float = 0.0,
    duration_s: float | None = None,
) -> dict:
    """Writes the index-th recording path names as TrackedObjects at 10 Hz into the bag out;
    returns a summary (messages, objects, the road file the positions are on)."""
    from training.data.sources import read_with_readers

    found = read_with_readers([path])
    if not 0 <= index < len(found):
        names = ", ".join(f"{i}: {r.source}" for i, (r, _) in enumerate(found))
        raise ValueError(f"--recording {index}: {path} holds {len(found)} recording(s): {names}")
    recording, reader = found[index]
    if not recording.tracks:
        raise ValueError(f"{recording.source}: no vehicle to write")
    markings = [float(m) for m in recording.road.markings]
    if road_file is not None:
        road = load_road(road_file, default_markings=markings)
        line, s_offset, road_out = road.line, 0.0, None
    else:
        y_min = min(float(t.y.min()) for t in recording.tracks) - STRAIGHT_MARGIN_M
        y_max = max(float(t.y.max()) for t in recording.tracks) + STRAIGHT_MARGIN_M
        points = np.array([[y_min, 0.0], [y_max, 0.0]])
        line, s_offset = ReferenceLine(points, *band_of(np.asarray(markings))), -y_min
        road_out = _beside(out, ".road.yaml")
    tracks = [_world_track(recording.source, t, line, s_offset, reader.reference) for t in recording.tracks]
    first = min(t.first_frame for t in tracks) + int(round(start_s / DT_S))
    end = max(t.first_frame + len(t.pose) for t in tracks)
    if duration_s is not None:
        end = min(end, first + int(round(duration_s / DT_S)))
    if first >= end:
        raise ValueError(f"{recording.source}: nothing to write from {start_s} s (the recording is shorter)")
    store = typestore()
    messages = objects = 0
    with _bag_writer(out) as writer:
        connection = writer.add_connection(topic, TRACKED_OBJECTS, typestore=store)
        for frame in range(first, end):
            header = Header.at(frame * DT_S, DEFAULT_FRAME)
            in_sight = [_tracked(t, frame - t.first_frame) for t in tracks if 0 <= frame - t.first_frame < len(t.pose)]
            writer.write(
                connection, header.sec * 1_000_000_000 + header.nanosec, cdr.encode_tracked_objects(header, in_sight)
            )
            messages += 1
            objects += len(in_sight)
    if road_out is not None:  # once the bag is written: the road its positions are on
        write_road(road_out, points, markings)
    return {
        "recording": recording.source,
        "messages": messages,
        "objects": objects,
        "vehicles": len(tracks),
        "road": road_file or os.fspath(road_out),
        "out": os.fspath(out),
    }


def _world_track(source: str, track, line: ReferenceLine, s_offset: float, reference: str) -> _VehicleTrack:
    """A recorded track (road frame) as poses, twists and accelerations in the world."""
    s = np.asarray(track.y, dtype=np.float64) + s_offset
    d = np.asarray(track.x, dtype=np.float64)
    wx, wy = line.to_world(s, d)
    along, _ = line.world_axes(s, d)
    road_yaw = np.arctan2(along[..., 1], along[..., 0])
    vx, vy = np.gradient(wx, DT_S), np.gradient(wy, DT_S)  # a Track has 2 steps at least
    speed = np.hypot(vx, vy)
    yaw = np.where(speed >= STANDING_MPS, np.arctan2(vy, vx), road_yaw)
    yaw = np.unwrap(yaw)
    if reference == "front":  # the box centre, half a length behind the front bumper
        wx = wx - 0.5 * track.length_m * np.cos(yaw)
        wy = wy - 0.5 * track.length_m * np.sin(yaw)
    n = len(wx)
    pose = np.zeros((n, 7))
    pose[:, 0], pose[:, 1] = wx, wy
    pose[:, 5], pose[:, 6] = np.sin(0.5 * yaw), np.cos(0.5 * yaw)
    twist = np.zeros((n, 6))
    twist[:, 0] = speed
    acceleration = np.zeros((n, 6))
    twist[:, 5] = np.gradient(yaw, DT_S)
    acceleration[:, 0] = np.gradient(speed, DT_S)
    v_class = int(track.v_class)
    dims = np.array([track.length_m, WIDTH_BY_CLASS_M.get(v_class, 1.8), HEIGHT_BY_CLASS_M.get(v_class, 1.5)])
    return _VehicleTrack(
        object_id=uuid.uuid5(UUID_NAMESPACE, f"{source}/{track.key}").bytes,
        first_frame=int(track.first_frame),
        label=LABEL_BY_CLASS.get(v_class, CAR),
        shape=Shape(dimensions=dims),
        pose=pose,
        twist=twist,
        acceleration=acceleration,
    )


_POSE_COV, _TWIST_COV, _ACCEL_COV = _diagonal(POSE_VARIANCE), _diagonal(TWIST_VARIANCE), _diagonal(ACCEL_VARIANCE)


def _tracked(track: _VehicleTrack, step: int) -> TrackedObject:
    return TrackedObject(
        object_id=track.object_id,
        existence_probability=1.0,
        classification=[(track.label, 1.0)],
        pose=track.pose[step],
        pose_covariance=_POSE_COV,
        twist=track.twist[step],
        twist_covariance=_TWIST_COV,
        acceleration=track.acceleration[step],
        acceleration_covariance=_ACCEL_COV,
        orientation_availability=AVAILABLE,
        is_stationary=bool(track.twist[step, 0] < 0.1),
        shape=track.shape,
    )


@dataclass
class BagSummary:
    """What `trajpred bag --in` did."""

    messages: int = 0
    outcome: Outcome = field(default_factory=Outcome)
    refused_frames: int = 0
    refusals: list[str] = field(default_factory=list)  # a few of the service's messages


def predict_bag(
    in_path: str,
    out: str,
    service_url: str,
    road: RoadFile,
    topic: str | None = None,
    predicted_topic: str = PREDICTED_TOPIC,
    api_key: str | None = None,
) -> BagSummary:
    """Sends every TrackedObjects of the bag in_path (on topic, or its one TrackedObjects topic)
    through the service's stream and writes one PredictedObjects per message into the bag out, at
    the same time, in the same order."""
    from rosbags.rosbag2 import Reader

    check_service(service_url, api_key)
    with Reader(in_path) as reader:
        connections = [c for c in reader.connections if c.msgtype == TRACKED_OBJECTS]
        if topic is not None:
            connections = [c for c in connections if c.topic == topic]
        topics = sorted({c.topic for c in connections})
        if len(topics) != 1:
            raise ValueError(
                f"{in_path}: {'no' if not topics else 'several'} TrackedObjects topic(s) "
                f"{', '.join(topics)}{'' if topic is None else f' (asked for {topic})'}: name one with --topic"
            )
        with _bag_writer(out) as writer:
            out_connection = writer.add_connection(predicted_topic, PREDICTED_OBJECTS, typestore=typestore())
            messages = ((timestamp, data) for _, timestamp, data in reader.messages(connections=connections))
            return asyncio.run(_predict(messages, writer, out_connection, service_url, road, api_key))


async def _predict(messages, writer, connection, service_url: str, road: RoadFile, api_key: str | None) -> BagSummary:
    # A bag is replayed ahead of its answers (IN_FLIGHT frames): every one of them is wanted.
    client = StreamClient(service_url, road.stream_road(), api_key, every_frame=True)
    summary = BagSummary()
    pending: deque = deque()

    async def write_oldest() -> None:
        timestamp, header, objects, frame, task = pending.popleft()
        try:
            reply = await task
        except StreamDown:
            reply = None
        if reply is not None and reply.error is not None:
            summary.refused_frames += 1
            if len(summary.refusals) < 5:
                summary.refusals.append(str(reply.error.get("message")))
        out, outcome = predicted_objects(
            objects, frame, reply.answer if reply else None, reply.track_errors if reply else ()
        )
        if len(summary.refusals) < 5:
            summary.refusals.extend(outcome.refusals[: 5 - len(summary.refusals)])
        writer.write(connection, timestamp, cdr.encode_predicted_objects(header, out))
        summary.messages += 1
        for name in ("predicted", "warming_up", "refused", "unanswered", "others"):
            setattr(summary.outcome, name, getattr(summary.outcome, name) + getattr(outcome, name))

    try:
        for timestamp, data in messages:
            header, objects = cdr.decode_tracked_objects(data)
            frame = stream_frame(header, objects)
            pending.append((timestamp, header, objects, frame, asyncio.create_task(client.submit(frame.message))))
            if len(pending) >= IN_FLIGHT:
                await write_oldest()
        while pending:
            await write_oldest()
    finally:
        for *_, task in pending:
            task.cancel()
        await client.close()
    return summary


def check_service(service_url: str, api_key: str | None) -> None:
    """OSError naming the URL unless the service answers /readyz with 200."""
    from ros_bridge.stream import stream_url

    stream_url(service_url)  # a ValueError for a URL that is not http(s)
    headers = {"X-API-Key": api_key} if api_key else {}
    url = service_url.rstrip("/") + "/readyz"
    try:
        with urllib.request.urlopen(urllib.request.Request(url, headers=headers), timeout=5) as r:
            json.load(r)
    except OSError as exc:  # URLError and HTTPError (503 while loading) are OSErrors
        raise OSError(f"the service at {service_url} is not ready: {exc}") from exc


def read_bag(path: str, topic: str | None = None) -> Iterator[tuple[str, int, bytes]]:
    """(msgtype, timestamp ns, CDR bytes) of every message of the bag at path (on topic, if given)."""
    from rosbags.rosbag2 import Reader

    with Reader(path) as reader:
        connections = [c for c in reader.connections if topic is None or c.topic == topic]
        for connection, timestamp, data in reader.messages(connections=connections):
            yield connection.msgtype, timestamp, data


@contextmanager
def _bag_writer(out: str | os.PathLike):
    """A rosbags Writer of MCAP storage for out: one .mcap file if out ends in .mcap (written in a
    temporary directory beside it, then moved), else a rosbag2 directory. Refuses to overwrite."""
    from rosbags.rosbag2 import StoragePlugin, Writer

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"{out} exists already: not overwriting it")
    single = out.suffix == ".mcap"
    work = Path(tempfile.mkdtemp(prefix=".trajpred-bag-", dir=out.parent)) if single else None
    bag_dir = work / out.stem if single else out
    writer = Writer(bag_dir, version=9, storage_plugin=StoragePlugin.MCAP)
    writer.open()
    try:
        yield writer
        writer.close()
        if single:
            os.replace(bag_dir / f"{bag_dir.name}.mcap", out)
    except BaseException:
        with contextlib.suppress(Exception):  # cleaning up after the failure being raised
            writer.abort()
        raise
    finally:
        if work is not None:
            shutil.rmtree(work, ignore_errors=True)


def _beside(out: str | os.PathLike, suffix: str) -> Path:
    """out's path with its extension replaced by suffix (tracked.mcap -> tracked.road.yaml)."""
    out = Path(out)
    return out.with_name((out.stem if out.suffix else out.name) + suffix)


def summary_line(summary: BagSummary) -> str:
    o = summary.outcome
    line = (
        f"{summary.messages} PredictedObjects written: {o.predicted} vehicle predictions, {o.warming_up} warming up, "
        f"{o.refused} refused, {o.unanswered} unanswered, {o.others} other objects passed through; "
        f"{summary.refused_frames} frames refused"
    )
    if summary.refusals:
        line += f" (e.g. {summary.refusals[0]})"
    return line
