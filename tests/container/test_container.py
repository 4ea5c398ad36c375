"""The serving image, built and run in a real container engine by scripts/container_smoke.py.

Opt-in: it needs an engine, named by CONTAINER_ENGINE (docker, podman, ../shared/container/engine),
and a few minutes for the build. `CONTAINER_ENGINE=docker python -m pytest -m container -s` runs it.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "container_smoke.py"

pytestmark = [
    pytest.mark.container,
    pytest.mark.skipif(
        not os.environ.get("CONTAINER_ENGINE"),
        reason="needs a container engine: set CONTAINER_ENGINE (e.g. docker, or ../shared/container/engine)",
    ),
]


def test_image_builds_serves_and_stops_cleanly():
    result = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True, timeout=900)
    print(result.stdout)  # the measurements, shown with -s
    assert result.returncode == 0, result.stdout + result.stderr
