"""The Kubernetes manifests run for real by scripts/kube_smoke.py with `ENGINE kube play` (podman).

Opt-in like tests/container: it needs an engine with `kube play`, named by CONTAINER_ENGINE
(../shared/container/engine here), and builds the image (seconds with the layer cache).
`CONTAINER_ENGINE=../shared/container/engine python -m pytest -m container tests/deploy -s` runs it;
CI runs the script itself after the container smoke test (.ci/run).
"""

from __future__ import annotations

import os
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "kube_smoke.py"
ENGINE = os.environ.get("CONTAINER_ENGINE", "")


def _has_kube_play(engine: str) -> bool:
    try:
        result = subprocess.run([*shlex.split(engine), "kube", "play", "--help"], capture_output=True, timeout=60)
    except (OSError, subprocess.TimeoutExpired):
        return False
    return result.returncode == 0


pytestmark = [
    pytest.mark.container,
    pytest.mark.skipif(
        not ENGINE,
        reason="needs a container engine with `kube play`: set CONTAINER_ENGINE (e.g. ../shared/container/engine)",
    ),
]


def test_manifests_play_serve_and_tear_down():
    if not _has_kube_play(ENGINE):
        pytest.skip(f"CONTAINER_ENGINE={ENGINE} has no `kube play` (podman's); docker cannot run Kubernetes manifests")
    result = subprocess.run([sys.executable, str(SCRIPT)], capture_output=True, text=True, timeout=900)
    print(result.stdout)  # what was checked, shown with -s
    assert result.returncode == 0, result.stdout + result.stderr
