"""`trajpred serve --processes 2` for real: a supervisor and two server processes on one port.

Predictions answered, /metrics adding up over the processes whichever one a scrape reaches, the
host's readiness, a dead process replaced, SIGTERM draining every process with exit code 0; and
`--processes 1` staying a single process. No timing is asserted: waits are bounded, never judged.
"""

from __future__ import annotations

import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from contextlib import ExitStack
from pathlib import Path

import httpx
import pytest
from prometheus_client.multiprocess import MultiProcessCollector
from websockets.sync.client import connect

from benchmarks.server import ServerProcess
from tests.service.conftest import history
from tests.service.real_server import Server

pytestmark = pytest.mark.slow

PREDICT_COUNT = 'trajpred_http_requests_total{method="POST",route="/v1/predict",status="200"}'


def start(model_dir: Path, log_dir: Path, processes: int, *options: str) -> ServerProcess:
    server = Server(model_dir, log_dir / "serve.log", *options, processes=processes)
    server.wait_ready()
    return server


@pytest.fixture(scope="module")
def server(untrained_model_dir, tmp_path_factory) -> Iterator[ServerProcess]:
    s = start(untrained_model_dir, tmp_path_factory.mktemp("processes"), 2)
    yield s
    s.stop()


def wait_for(condition, what: str, timeout_s: float = 30.0):
    """Polls condition() until it returns something truthy (returned); fails the test after timeout_s."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    pytest.fail(f"not within {timeout_s} s: {what}")


def sample(text: str, name: str) -> float:
    """The value of the sample `name` (with its labels, as exported) in a Prometheus text body."""
    for line in text.splitlines():
        if line.startswith(name + " "):
            return float(line.split()[-1])
    return 0.0


def scrape(server: ServerProcess) -> str:
    # A new connection each time (no keep-alive client): the kernel picks the process anew.
    return httpx.get(server.url + "/metrics", timeout=10.0).text


def predicted(server: ServerProcess) -> float:
    return sample(scrape(server), PREDICT_COUNT)


def post_one(server: ServerProcess, track_id: str = "a") -> httpx.Response:
    return httpx.post(server.url + "/v1/predict", json={"tracks": [{"track_id": track_id, **history()}]}, timeout=30)


def children(server: ServerProcess) -> list[int]:
    return server.pids()[1:]


def metrics_files(pid: int) -> set[Path]:
    """The prometheus_client multiprocess files a process has mapped (/proc/PID/maps)."""
    paths = (line.split(maxsplit=5)[-1] for line in Path(f"/proc/{pid}/maps").read_text().splitlines())
    return {Path(p) for p in paths if p.endswith(".db") and "trajpred-metrics-" in p}


def counts_per_process(server: ServerProcess) -> dict[int, float]:
    """Each server process's own count of answered predictions, read from its multiprocess file."""
    (directory,) = {path.parent for pid in children(server) for path in metrics_files(pid)}
    out: dict[int, float] = {}
    for path in directory.glob("counter_*.db"):
        pid = int(path.stem.split("_")[1])
        for family in MultiProcessCollector.merge([str(path)]):
            for s in family.samples:
                if s.name == "trajpred_http_requests_total" and s.labels.get("route") == "/v1/predict":
                    out[pid] = out.get(pid, 0.0) + s.value
    return out


def test_a_supervisor_and_two_processes_serve_one_port(server):
    assert len(children(server)) == 2
    assert all(metrics_files(pid) for pid in children(server))  # multiprocess metrics
    ready = httpx.get(server.url + "/readyz")
    assert ready.status_code == 200, ready.text
    assert ready.json() == {"ready": True, "reason": None, "model": {"name": "untrained", "version": "test"}}
    text = scrape(server)
    assert sample(text, "trajpred_processes") == 2
    assert sample(text, "trajpred_model_ready") == 1
    assert 'trajpred_model_info{name="untrained",version="test"} 1.0' in text
    # The process metrics cover the whole service: the supervisor and both servers.
    assert sample(text, "process_resident_memory_bytes") > 0 and sample(text, "process_open_fds") > 0


def test_predictions_are_answered_by_either_process(server):
    for k in range(10):
        r = post_one(server, f"t{k}")
        assert r.status_code == 200, r.text
        assert [p["track_id"] for p in r.json()["predictions"]] == [f"t{k}"]
    ws_url = server.url.replace("http://", "ws://") + "/v1/stream"
    track = history()
    with connect(ws_url) as ws:
        for k in range(50):
            position = {"track_id": "s", "x": track["x"][k], "y": track["y"][k]}
            ws.send(json.dumps({"t": round(0.1 * k, 3), "tracks": [position]}))
            answer = json.loads(ws.recv(timeout=30))
        assert [p["track_id"] for p in answer["predictions"]] == ["s"]


N_REQUESTS = 40


def test_metrics_add_up_over_the_processes_whichever_answers(server):
    before = predicted(server)
    per_process_before = counts_per_process(server)
    for k in range(N_REQUESTS):  # each on a new connection: spread over both processes
        assert post_one(server, f"m{k}").status_code == 200
    # A process counts a request just after answering it: wait for the last count to land.
    wait_for(lambda: predicted(server) == before + N_REQUESTS, f"{N_REQUESTS} more predictions on /metrics")
    for _ in range(10):  # every scrape, whichever process answers it, says the same
        assert predicted(server) == before + N_REQUESTS
    per_process = counts_per_process(server)
    served = {pid: n - per_process_before.get(pid, 0.0) for pid, n in per_process.items()}
    assert sum(served.values()) == N_REQUESTS
    # Both processes took some (40 fresh connections all hashed to one: probability 2**-39).
    assert sorted(pid for pid, n in served.items() if n > 0) == sorted(children(server)), served


def test_the_stream_gauges_add_up_over_the_processes(server):
    ws_url = server.url.replace("http://", "ws://") + "/v1/stream"
    track = history()
    frame = json.dumps({"t": 0.0, "tracks": [{"track_id": "g", "x": track["x"][0], "y": track["y"][0]}]})
    with ExitStack() as stack:
        for _ in range(6):  # on either process, as the kernel spreads them
            ws = stack.enter_context(connect(ws_url))
            ws.send(frame)
            json.loads(ws.recv(timeout=30))
        wait_for(lambda: sample(scrape(server), "trajpred_open_streams") == 6, "6 open streams on /metrics")
        assert sample(scrape(server), "trajpred_stream_tracks") == 6
    wait_for(lambda: sample(scrape(server), "trajpred_open_streams") == 0, "the streams closed on /metrics")


def test_a_dead_process_is_replaced_and_its_counts_are_kept(server):
    assert post_one(server).status_code == 200
    counted = wait_for(lambda: predicted(server), "a count on /metrics")
    victim = children(server)[0]
    os.kill(victim, signal.SIGKILL)
    replaced = wait_for(
        lambda: (lambda now: len(now) == 2 and victim not in now)(children(server)), "a replacement process"
    )
    assert replaced
    wait_for(lambda: httpx.get(server.url + "/readyz").status_code == 200, "ready again")
    assert "died (signal SIGKILL): starting another" in server.log_tail(lines=None)
    assert predicted(server) >= counted  # the dead process's counts stay counted
    for k in range(6):
        assert post_one(server, f"r{k}").status_code == 200
    assert sample(scrape(server), "trajpred_processes") == 2


VALIDATED = 'trajpred_stage_duration_seconds_count{stage="validate"}'
DRAIN_REQUESTS = 8


def test_sigterm_drains_every_process_and_exits_0(untrained_model_dir, tmp_path):
    # Room for eight 1,024-track requests at once, and no queue-wait bound: all are admitted.
    options = ("--max-queue-wait-ms", "0", "--queue-limit-tracks", str(DRAIN_REQUESTS * 1024))
    s = start(untrained_model_dir, tmp_path, 2, *options)
    try:
        pids = children(s)
        tracks = [{"track_id": str(i), **history(lane=1 + i % 5)} for i in range(1024)]
        answers: list[httpx.Response | BaseException] = []
        validated_before = sample(scrape(s), VALIDATED)

        def post() -> None:
            try:
                answers.append(httpx.post(s.url + "/v1/predict", json={"tracks": tracks}, timeout=60))
            except BaseException as exc:  # noqa: BLE001 - reported by the assertion below
                answers.append(exc)

        threads = [threading.Thread(target=post) for _ in range(DRAIN_REQUESTS)]
        for t in threads:
            t.start()
        # Every request read and parsed (a request still on its way in is not running yet: a
        # stopping server closes such connections, as a single uvicorn process does).
        wait_for(lambda: sample(scrape(s), VALIDATED) >= validated_before + DRAIN_REQUESTS, "all requests parsed")
        answered_at_signal = len(answers)
        s.process.send_signal(signal.SIGTERM)
        for t in threads:
            t.join(60)
        code = s.process.wait(60)
    finally:
        s.stop()
    # 8,192 tracks of work queued on 2 cores: some of it was still running when the signal came.
    assert answered_at_signal < DRAIN_REQUESTS
    assert all(isinstance(a, httpx.Response) and a.status_code == 200 for a in answers), answers
    assert all(len(a.json()["predictions"]) == 1024 for a in answers)
    assert code == 0, s.log_tail()
    log = s.log_tail(lines=None)
    for pid in pids:
        assert f"Finished server process [{pid}]" in log
        assert not Path(f"/proc/{pid}").exists()


def test_one_process_is_one_process_as_before(untrained_model_dir, tmp_path):
    s = start(untrained_model_dir, tmp_path, 1)
    try:
        assert s.pids() == [s.pid]  # no fork, no supervisor
        assert post_one(s).status_code == 200
        text = scrape(s)
        assert sample(text, "trajpred_processes") == 1
        assert "process_cpu_seconds_total" in text  # its own process metrics, as before
        assert not metrics_files(s.pid)  # no multiprocess metrics
        s.process.send_signal(signal.SIGTERM)
        assert s.process.wait(60) == 0
    finally:
        s.stop()
