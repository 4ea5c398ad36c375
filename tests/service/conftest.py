"""Fixtures of the service tests: the untrained model's predictor, apps and clients around it."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.core.contract import DT_S, HISTORY_STEPS
from app.predictor import Predictor
from app.service import create_app
from app.settings import Settings

LANE_WIDTH_M = 3.6576  # I-80, as the untrained model's road (tests/conftest.py)


def history(lane: int = 1, speed_mps: float = 15.0, drift_mps: float = 0.0, y0: float = 100.0) -> dict:
    """A plausible 50-step track in `lane` of the model's road: x, y lists in m, oldest first."""
    k = np.arange(HISTORY_STEPS)
    # Off the lane centre on purpose: exactly at the centre both markings are nearest, and x_rel
    # (paper eq. 1) flips sign on a rounding difference of 1e-15 m.
    x = (lane + 0.4) * LANE_WIDTH_M + drift_mps * DT_S * k
    y = y0 + speed_mps * DT_S * k
    return {"x": x.round(4).tolist(), "y": y.round(4).tolist()}


@pytest.fixture
def make_history() -> Callable[..., dict]:
    """history(lane, speed_mps, drift_mps, y0) -> {"x": [...], "y": [...]}: see `history`."""
    return history


@pytest.fixture(scope="session")
def predictor(untrained_model_dir) -> Predictor:
    """The untrained model on ONNX Runtime, shared by every in-process app."""
    return Predictor(untrained_model_dir)


@pytest.fixture
def make_client(predictor) -> Iterator[Callable[..., TestClient]]:
    """make_client(predictor=..., **settings) -> a started TestClient; closed after the test."""
    clients: list[TestClient] = []

    def make(served=predictor, **settings) -> TestClient:
        client = TestClient(create_app(Settings(**settings), served))
        client.__enter__()  # runs the lifespan: starts the workers
        clients.append(client)
        return client

    yield make
    for client in clients:
        client.__exit__(None, None, None)


@pytest.fixture
def client(make_client) -> TestClient:
    return make_client()


def _wait_until(condition: Callable[[], bool], timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"condition not met within {timeout_s} s")
        time.sleep(0.01)


@pytest.fixture
def wait_until() -> Callable[..., None]:
    """wait_until(condition, timeout_s=10): polls every 10 ms, fails the test on timeout."""
    return _wait_until


@pytest.fixture
def make_batcher():
    """make(predict, **kwargs): a started Batcher around predict, closed after the test."""
    from app.batcher import Batcher

    batchers: list[Batcher] = []

    def make(predict, **kwargs) -> Batcher:
        batcher = Batcher(predict, **kwargs)
        batcher.start()
        batchers.append(batcher)
        return batcher

    yield make
    for b in batchers:
        b.close()
