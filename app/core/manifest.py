"""The manifest of an exported model: what `model_store/<name>/<version>/manifest.json` holds.

Training writes it (training/export.py); the service reads it and refuses a model whose contract
differs from the code's (app.core.contract). Plain JSON, no numpy needed to read it.
"""

from __future__ import annotations

import json
from pathlib import Path

from app.core.contract import contract_mismatches

MANIFEST_FILE = "manifest.json"
INTENTION_FILE = "intention.onnx"
TRAJECTORY_FILE = "trajectory.onnx"

REQUIRED_KEYS = ("name", "version", "contract", "road", "normalisation", "trained_on", "files")


class ManifestError(ValueError):
    """A model directory that cannot be served: missing files, bad JSON, contract mismatch."""


def load_manifest(model_dir: str | Path) -> dict:
    """Reads and checks a model directory's manifest; raises ManifestError naming the problem."""
    model_dir = Path(model_dir)
    path = model_dir / MANIFEST_FILE
    if not path.is_file():
        raise ManifestError(f"{path}: no manifest (is this a model directory?)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ManifestError(f"{path}: unreadable manifest: {exc}") from exc
    if not isinstance(manifest, dict):
        raise ManifestError(f"{path}: manifest must be a JSON object")
    missing = [key for key in REQUIRED_KEYS if key not in manifest]
    if missing:
        raise ManifestError(f"{path}: manifest lacks {', '.join(missing)}")
    problems = contract_mismatches(manifest["contract"] if isinstance(manifest["contract"], dict) else {})
    if problems:
        raise ManifestError(f"{path}: contract mismatch: {'; '.join(problems)}")
    for role in ("intention", "trajectory"):
        name = manifest["files"].get(role) if isinstance(manifest["files"], dict) else None
        if not name or not (model_dir / name).is_file():
            raise ManifestError(f"{path}: {role} model file {name!r} is missing")
    return manifest
