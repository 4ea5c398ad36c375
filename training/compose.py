"""A model directory of two sets of networks: scene networks, which see the surrounding vehicles,
and lone networks, which do not and answer for the tracks whose surroundings are unknown.

Why two: networks trained to lean on the leader's gap and speed, then shown a single-track
request, guess at what they cannot see, and on real drivers guess worse than networks that never
had a leader to lean on (docs/MODEL.md, `dual_lstm/10` and `11`). The composed directory is the
scene model's, with the lone model copied whole into `lone/` and named by the manifest's
`lone_networks`; app.predictor routes each track by whether its surroundings were observed.
Nothing is retrained: both keep their weights, manifests and training records.
"""

from __future__ import annotations

import datetime as dt
import shutil
from pathlib import Path

from app.core.manifest import load_manifest, lone_networks_mismatches
from training.export import update_manifest
from training.model_dir import Revision, move_into_place

LONE_DIR = "lone"
"""Where the lone networks go inside the composed directory (Manifest.lone_networks)."""


def _copy_model_files(source: Path, target: Path) -> None:
    """The model directory's own files (manifest, networks, weights, log), not its report
    directories: a report describes the model it was made for, and the composed one gets its own."""
    target.mkdir(parents=True)
    for path in sorted(source.iterdir()):
        if path.is_file():
            shutil.copy2(path, target / path.name)


def compose(scene_dir: str | Path, lone_dir: str | Path, out_dir: str | Path, revision: Revision, command: str) -> Path:
    """Writes out_dir: scene_dir's model with lone_dir's model as its lone networks, named and
    versioned after out_dir (<store>/<name>/<version>), its metrics empty until evaluated.
    Raises ValueError naming why the two cannot go together (app.core.manifest.lone_networks_mismatches)."""
    scene_dir, lone_dir, out_dir = Path(scene_dir), Path(lone_dir), Path(out_dir)
    scene, lone = load_manifest(scene_dir), load_manifest(lone_dir)
    problems = lone_networks_mismatches(scene, lone)
    if scene.lone_networks:
        problems.insert(0, f"{scene_dir} has lone networks already")
    if problems:
        raise ValueError(f"{lone_dir} cannot be the lone networks of {scene_dir}: {'; '.join(problems)}")
    # Written beside out_dir first and moved into place whole: an interrupted run leaves no
    # half-made model in the store for the service to find (it skips names starting with a dot).
    staging = out_dir.with_name(f".{out_dir.name}.composing")
    if staging.exists():
        shutil.rmtree(staging)
    _copy_model_files(scene_dir, staging)
    _copy_model_files(lone_dir, staging / LONE_DIR)
    kind = scene.trained_on.kind if scene.trained_on.kind == lone.trained_on.kind else "mixed"
    trained_on = scene.trained_on.model_copy(
        update={
            "kind": kind,
            "description": f"scene networks: {scene.trained_on.description}; lone networks ({LONE_DIR}/, "
            f"{lone.name}/{lone.version}): {lone.trained_on.description}",
        }
    )
    # The scene networks' training record stays (lone/manifest.json keeps the lone networks'),
    # with how the two were put together (a test model, untrained, has no record: an empty one).
    training = (
        scene.training.model_dump()
        if scene.training
        else {"config": {}, "windows": {}, "intention": {}, "trajectory": {}}
    )
    training["composed"] = {
        "scene_networks": f"{scene.name}/{scene.version}",
        "lone_networks": f"{lone.name}/{lone.version}",
        "command": command,
    }
    update_manifest(
        staging,
        name=out_dir.parent.name,
        version=out_dir.name,
        created=dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        code_revision=revision.label,
        uncommitted_changes=list(revision.uncommitted),
        trained_on=trained_on.model_dump(),
        training=training,
        metrics={},
        lone_networks=LONE_DIR,
    )
    move_into_place(staging, out_dir)
    return out_dir
