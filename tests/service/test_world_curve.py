"""The shipped model on a curved road given in world coordinates: a lane-keeping vehicle's
prediction follows the curve, where constant velocity in the world leaves the lane.

Deterministic and not timed: the shipped networks (the newest in model_store/, as `trajpred serve`
picks it) on fixed tracks, in process. Skipped where there is none (a checkout without model_store/).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from world_scene import LANE_M, arc_line, arc_world, road_track

from app.core.contract import DT_S, HORIZON_STEPS
from app.predictor import Predictor
from app.settings import ModelStoreError, Settings

STORE = Path(__file__).resolve().parents[2] / "model_store"
MAX_DEVIATION_M = 0.5  # the goal: within half a metre of the lane's centre at 5 s
HALF_LANE_M = LANE_M / 2


@pytest.fixture(scope="module")
def shipped() -> Predictor:
    try:
        return Predictor(Settings(model_store=STORE).resolve_model_dir())
    except ModelStoreError as exc:
        pytest.skip(f"no shipped model: {exc}")


@pytest.mark.parametrize("left", [True, False], ids=["left-hand curve", "right-hand curve"])
@pytest.mark.parametrize("radius", [500.0, 1000.0])
@pytest.mark.parametrize(("lane", "speed"), [(1, 22.0), (4, 30.0)])
def test_a_lane_keeper_on_a_curve_is_predicted_along_its_lane(make_client, shipped, left, radius, lane, speed):
    client = make_client(served=shipped)
    markings = shipped.default_markings.tolist()  # I-80's lanes, measured from the line: its left edge
    offset = 0.3  # m right of the lane's centre, steady
    d, s = road_track(lane, speed, 80.0, offset_m=offset)
    x, y = arc_world(s, d, radius, left)
    road = {"reference_line": arc_line(radius, 600.0, 2.0, left), "lane_markings": markings}
    r = client.post("/v1/predict", json={"tracks": [{"track_id": "k", "x": x.tolist(), "y": y.tolist()}], "road": road})
    assert r.status_code == 200, r.text
    p = r.json()["predictions"][0]
    assert max(p["intention"], key=p["intention"].get) == "keep", p["intention"]

    centre_d = (lane + 0.5) * LANE_M  # the lane's centre line, d m right of the reference line
    side = 1.0 if left else -1.0
    centre = np.array([0.0, side * radius])  # of the curve

    def off_centre_line(px, py) -> np.ndarray:
        """Signed distance (m) from the lane's centre line, positive to the right."""
        return side * (np.hypot(np.asarray(px) - centre[0], np.asarray(py) - centre[1]) - radius) - centre_d

    path = off_centre_line(p["trajectory"]["x"], p["trajectory"]["y"])
    assert abs(path[-1]) < MAX_DEVIATION_M, path[-1]  # at 5 s
    assert np.abs(path).max() < MAX_DEVIATION_M  # and all the way there

    # Constant velocity in world coordinates, from the last two observed positions, leaves the lane.
    velocity = np.array([x[-1] - x[-2], y[-1] - y[-2]]) / DT_S
    horizon_s = HORIZON_STEPS * DT_S
    cv = np.array([x[-1], y[-1]]) + velocity * horizon_s
    assert abs(off_centre_line(*cv)) > HALF_LANE_M
