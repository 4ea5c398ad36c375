"""Fixtures of the ROS bridge tests: a real service process, and a small simulated recording."""

from __future__ import annotations

import pytest


@pytest.fixture(scope="session")
def ros_service(untrained_model_dir, tmp_path_factory):
    """A real `trajpred serve` on the untrained model (I-80's road, 50-frame warm-up), one process.

    Its stream deadline is 2 s rather than 100 ms: these tests check that every message is
    predicted and converted, and on a loaded CI machine a frame of the graph's could miss 100 ms
    and be answered frame_skipped (what a live node should get from a busy service: its message
    then goes out without paths, tests/ros/test_ros_convert.py), which is not what they test."""
    from tests.service.real_server import serving

    log = tmp_path_factory.mktemp("ros_service") / "serve.log"
    with serving(untrained_model_dir, log, "--stream-deadline-ms", "2000", processes=1) as server:
        yield server


@pytest.fixture(scope="session")
def scene(tmp_path_factory) -> str:
    """8 vehicles for 7 s on I-80's 7 lanes (the untrained model's road), NGSIM format, simulated."""
    from replay.synthetic import write_scene

    return write_scene(tmp_path_factory.mktemp("ros_scene") / "scene-i80.txt", "i80", 8, 7.0, seed=3)
