"""A real ROS 2 graph: a publisher replaying a simulated recording as TrackedObjects, `trajpred ros`
as a process against a real service, and a subscriber checking every PredictedObjects.

Needs the ros extra and `trajpred ros setup`; skipped, saying which is missing, without them. The
graph runs on its own ROS domain with discovery kept on this host (ROS_AUTOMATIC_DISCOVERY_RANGE
LOCALHOST): nothing leaves the loopback.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from app import cli
from ros_bridge import bag, cdr
from ros_bridge.objects import PEDESTRIAN, Shape, TrackedObject

rclpy = pytest.importorskip("rclpy", reason="ROS 2 is not installed: pip install '.[ros]'")
try:
    from autoware_perception_msgs.msg import PredictedObjects, TrackedObjects
except ImportError:
    pytest.skip("Autoware's messages are not built: run trajpred ros setup", allow_module_level=True)

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rclpy.serialization import deserialize_message  # noqa: E402

REPO = Path(__file__).resolve().parents[2]
FRAMES, VEHICLES, WARM_UP = 70, 8, 50
DOMAIN = 40 + os.getpid() % 50
ROS_ENV = {"ROS_DOMAIN_ID": str(DOMAIN), "ROS_AUTOMATIC_DISCOVERY_RANGE": "LOCALHOST"}

pytestmark = [
    pytest.mark.slow,
    # rclpy's parameter parsing imports lark, which imports sre_parse (deprecated since Python 3.11).
    pytest.mark.filterwarnings("ignore:module 'sre_(parse|constants)' is deprecated:DeprecationWarning"),
]


@pytest.fixture(scope="module")
def ros_env():
    saved = {k: os.environ.get(k) for k in ROS_ENV}
    os.environ.update(ROS_ENV)
    yield {**os.environ, **ROS_ENV}
    for key, value in saved.items():
        if value is None:
            os.environ.pop(key, None)
        else:
            os.environ[key] = value


@pytest.fixture(scope="module")
def recording_messages(scene, tmp_path_factory):
    """The scene as TrackedObjects (rclpy messages), each with a pedestrian added; and its road file."""
    out = tmp_path_factory.mktemp("graph") / "tracked.mcap"
    bag.recording_to_bag(scene, str(out))
    pedestrian = TrackedObject(
        object_id=b"\xee" * 16,
        existence_probability=1.0,
        classification=[(PEDESTRIAN, 1.0)],
        pose=np.array([5.0, 3.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        shape=Shape(1, dimensions=np.array([0.6, 0.6, 1.7])),
    )
    msgs = []
    for _, _, data in bag.read_bag(str(out)):
        header, objects = cdr.decode_tracked_objects(data)
        msgs.append(deserialize_message(cdr.encode_tracked_objects(header, [*objects, pedestrian]), TrackedObjects))
    return msgs, out.with_name("tracked.road.yaml")


def test_setup_a_second_time_says_it_is_built(capsys):
    assert cli.main(["ros", "setup"]) == 0
    assert "is built already" in capsys.readouterr().err


def test_the_node_without_a_road_is_one_line(ros_env):
    result = subprocess.run(
        [sys.executable, "-m", "app.cli", "ros", "--service", "http://127.0.0.1:9"],
        cwd=REPO,
        env=ros_env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert result.returncode == 2, result.stderr
    assert (
        result.stderr.strip().splitlines()[-1]
        == "trajpred ros: no road: give --road ROAD.yaml (or the road_file parameter)"
    )


def run_graph(ros_env, service_url: str, road, msgs, log: Path, rate_hz: float = 10.0):
    """`trajpred ros` as a process, msgs published to it at rate_hz; (PredictedObjects received, the
    node's exit status after Ctrl-C, its output)."""
    command = [sys.executable, "-m", "app.cli", "ros", "--service", service_url, "--road", str(road)]
    command += ["--ros-args", "-p", "qos_depth:=100", "-r", "__node:=trajpred_under_test"]
    with log.open("w") as out:
        node_process = subprocess.Popen(command, cwd=REPO, env=ros_env, stdout=out, stderr=subprocess.STDOUT)
    context = rclpy.Context()
    rclpy.init(context=context)
    received: list = []
    try:
        node = rclpy.create_node("graph_test", context=context)
        qos = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE)
        node.create_subscription(PredictedObjects, "/perception/object_recognition/objects", received.append, qos)
        publisher = node.create_publisher(TrackedObjects, "/perception/object_recognition/tracking/objects", qos)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + 60
        while (
            publisher.get_subscription_count() == 0
            or node.count_publishers("/perception/object_recognition/objects") == 0
        ):
            assert time.monotonic() < deadline and node_process.poll() is None, log.read_text()
            executor.spin_once(timeout_sec=0.1)
        next_at = time.monotonic()
        for msg in msgs:  # on a clock, as a tracker publishes (10 Hz)
            while time.monotonic() < next_at:
                executor.spin_once(timeout_sec=max(0.0, next_at - time.monotonic()))
            publisher.publish(msg)
            next_at += 1.0 / rate_hz
        deadline = time.monotonic() + 30
        while len(received) < len(msgs) and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
    finally:
        rclpy.shutdown(context=context)
        node_process.send_signal(signal.SIGINT)
        try:
            code = node_process.wait(timeout=20)
        except subprocess.TimeoutExpired:
            node_process.kill()
            code = None
    return received, code, log.read_text()


def test_a_ros_graph_predicts_every_tracked_objects_message(ros_env, ros_service, recording_messages, tmp_path):
    msgs, road = recording_messages
    received, code, output = run_graph(ros_env, ros_service.url, road, msgs, tmp_path / "node.log")
    assert code == 0 and "Traceback" not in output, output
    assert len(received) == len(msgs), output  # one PredictedObjects per TrackedObjects, none dropped
    skipped = 0
    for k, (given, got) in enumerate(zip(msgs, received, strict=True)):
        assert got.header == given.header  # same stamp and frame, in order
        assert [bytes(o.object_id.uuid) for o in got.objects] == [bytes(o.object_id.uuid) for o in given.objects]
        paths = [len(o.kinematics.predicted_paths) for o in got.objects]
        if k >= WARM_UP - 1 and paths == [0] * (VEHICLES + 1):
            # The service skipped this frame (a newer one had arrived during a hiccup: a live
            # sensor gets its newest frame predicted); the message still goes out, without paths.
            skipped += 1
            continue
        assert paths == [3 if k >= WARM_UP - 1 else 0] * VEHICLES + [0], k  # the pedestrian: no path
    assert skipped <= 0.1 * (len(msgs) - WARM_UP + 1), output
    assert not skipped or "was not predicted" in output, output  # the node says why (throttled: once per 5 s)
    last_given, last = msgs[-1].objects[0], received[-1].objects[0]
    assert last.classification == last_given.classification and last.shape == last_given.shape
    assert last.kinematics.initial_pose_with_covariance == last_given.kinematics.pose_with_covariance
    for path in last.kinematics.predicted_paths:
        assert len(path.path) == 51 and (path.time_step.sec, path.time_step.nanosec) == (0, 100_000_000)
        assert path.path[0].position == last_given.kinematics.pose_with_covariance.pose.position
        xs = [p.position.x for p in path.path]
        assert all(b > a for a, b in zip(xs, xs[1:], strict=False))  # ahead along the road (world +x)
    assert sum(p.confidence for p in last.kinematics.predicted_paths) == pytest.approx(1.0, abs=1e-5)


def test_without_a_service_every_message_still_comes_out_with_no_paths(ros_env, recording_messages, tmp_path):
    msgs, road = recording_messages
    received, code, output = run_graph(ros_env, "http://127.0.0.1:9", road, msgs[:15], tmp_path / "node.log", 20.0)
    assert code == 0 and "Traceback" not in output, output
    assert [m.header for m in received] == [m.header for m in msgs[:15]]
    assert all(len(o.kinematics.predicted_paths) == 0 for m in received for o in m.objects)
    assert [len(m.objects) for m in received] == [VEHICLES + 1] * 15
