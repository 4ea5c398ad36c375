"""`trajpred replay`'s failures, and its page server in process (no service needed)."""

from __future__ import annotations

import json
import math
import re

import pytest
from starlette.testclient import TestClient

from app import cli
from replay.page import PAGE_QUEUE_FRAMES, _Page, create_app
from replay.player import SPEEDS
from replay.recording import open_playback
from replay.session import Options, Session
from replay.synthetic import write_scene


@pytest.fixture(scope="module")
def scene(tmp_path_factory) -> str:
    return write_scene(tmp_path_factory.mktemp("scene") / "scene-motorway.txt", "twin_motorway", 6, 8.0, seed=2)


def _one_line(capsys) -> str:
    out, err = capsys.readouterr()
    assert out == "" and err.count("\n") == 1 and "Traceback" not in err, (out, err)
    return err


def test_a_missing_recording_is_one_line_and_exit_2(tmp_path, capsys):
    assert cli.main(["replay", "--data", str(tmp_path / "none.txt")]) == 2
    err = _one_line(capsys)
    assert err.startswith("trajpred replay: ") and "none.txt" in err


def test_no_service_is_one_line_naming_it(scene, capsys):
    # Port 9 (discard) on loopback: nothing listens there.
    assert cli.main(["replay", "--data", scene, "--service", "http://127.0.0.1:9"]) == 2
    err = _one_line(capsys)
    assert "no service at http://127.0.0.1:9" in err and "trajpred serve" in err


def test_a_recording_index_out_of_range_lists_what_there_is(scene, capsys):
    assert cli.main(["replay", "--data", scene, "--recording", "3"]) == 2
    assert "holds 1 recording(s)" in _one_line(capsys)


@pytest.mark.parametrize("speed", ["0", "-1", "fast"])
def test_a_bad_speed_is_a_usage_error(scene, speed):
    with pytest.raises(SystemExit) as exc:
        cli.main(["replay", "--data", scene, "--speed", speed])
    assert exc.value.code == 2


@pytest.fixture
def session(scene) -> Session:
    playback, _ = open_playback([scene])
    return Session(playback, Options(paused=True), {"name": "m", "version": "1"})


def test_the_page_and_its_files_are_served(session):
    client = TestClient(create_app(session.hub, session.summary))
    page = client.get("/")
    assert page.status_code == 200 and '<canvas id="road">' in page.text
    for name, kind in [("replay.js", "javascript"), ("draw.js", "javascript"), ("style.css", "css")]:
        r = client.get(f"/static/{name}")
        assert r.status_code == 200 and kind in r.headers["content-type"], name
    stats = client.get("/stats").json()
    assert stats["frames"] == 80 and stats["answered"] == 0 and stats["score"]["rmse"]["n"] == [0] * 5


def test_the_speed_menu_offers_the_players_speeds(session):
    page = TestClient(create_app(session.hub, session.summary)).get("/").text
    menu = re.search(r'<select id="speed">(.*?)</select>', page, re.S).group(1)
    options = re.findall(r'<option value="([^"]+)"( selected)?>([^<]+)</option>', menu)
    # The values as replay.js writes a speed (String(x), "max" for null), one per speed, in order.
    assert [value for value, _, _ in options] == ["max" if math.isinf(s) else f"{s:g}" for s in SPEEDS]
    assert [label for _, _, label in options] == ["¼×", "½×", "1×", "2×", "4×", "8×", "max"]
    assert [value for value, selected, _ in options if selected] == ["1"]


def test_a_page_gets_the_road_and_its_controls_move_the_clock(session):
    client = TestClient(create_app(session.hub, session.summary))
    with client.websocket_connect("/ws") as ws:
        hello = json.loads(ws.receive_text())
        assert hello["type"] == "hello" and hello["road"]["markings"] == [0.0, 3.75, 7.5, 11.25]
        assert hello["reference"] == "front" and hello["frames"] == 80 and hello["state"]["paused"] is True
        ws.send_text(json.dumps({"type": "control", "action": "speed", "speed": 4}))
        assert json.loads(ws.receive_text())["state"]["speed"] == 4.0
        ws.send_text(json.dumps({"type": "control", "action": "speed", "speed": None}))  # max
        assert json.loads(ws.receive_text())["state"]["speed"] is None
        ws.send_text(json.dumps({"type": "control", "action": "play"}))
        assert json.loads(ws.receive_text())["state"]["paused"] is False
        ws.send_text(json.dumps({"type": "lag", "lag_ms": [40.0, 60.0], "drawn": 2, "skipped": 1}))
        ws.send_text(json.dumps({"type": "control", "action": "pause"}))
        assert json.loads(ws.receive_text())["state"]["paused"] is True
    stats = session.summary()
    assert stats["lag_ms"]["n"] == 2 and stats["lag_ms"]["p50"] == 50.0
    assert (stats["drawn"], stats["skipped"]) == (2, 1)


def test_a_page_that_falls_behind_keeps_only_the_newest_frames(session):
    page = _Page(websocket=None)  # never sent to: its queue only grows
    session.hub._pages.add(page)
    for k in range(PAGE_QUEUE_FRAMES + 2):
        session.hub.broadcast(f"frame {k}")
    session.hub.broadcast("state", droppable=False)
    assert list(page.queue) == [f"frame {k}" for k in range(2, PAGE_QUEUE_FRAMES + 2)] + ["state"]
    assert session.stats.dropped == 2
