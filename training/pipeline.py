"""The offline pipeline end to end: data -> windows -> training -> export -> evaluation."""

from __future__ import annotations

import dataclasses
import datetime as dt
import shutil
import time
from pathlib import Path

import numpy as np
import torch

from app.core.contract import INTENTIONS, KEEP, LEFT, RIGHT
from app.core.manifest import load_manifest
from training import plots
from training.calibrate import apply_shift, choose_shift, log_prior_ratio
from training.data.labels import LabelConfig
from training.data.stats import dataset_statistics
from training.data.windows import WindowConfig, WindowSet
from training.datasets import SPLIT_FRACTIONS, describe_data, load_splits
from training.evaluate import evaluate, write_metrics
from training.export import update_manifest, write_model_dir
from training.model_dir import Revision, code_revision
from training.prepare import network_inputs
from training.report import render, write_report
from training.train import EpochLog, TrainConfig, train_intention, train_trajectory

REPORT_DIR = "report"
TRAINING_LOG = "training_log.jsonl"


def window_config_from(d: dict) -> WindowConfig:
    d = dict(d)
    d["labels"] = LabelConfig(**d.get("labels", {}))
    # Manifests written before the manoeuvre-start rule labelled with the fixed lead only.
    d.setdefault("label_from_manoeuvre_start", False)
    return WindowConfig(**d)


def split_counts(windows: dict[str, WindowSet]) -> dict:
    return {
        name: {
            "windows": len(w),
            "per_class": {c: int(np.sum(w.intention == i)) for i, c in enumerate(INTENTIONS)},
        }
        for name, w in windows.items()
    }


def train_and_export(
    data: list[str],
    out_dir: str,
    road: str | None = None,
    seed: int = 0,
    anticipation_s: float | None = None,
    train_overrides: dict | None = None,
    evaluate: bool = True,
    command: str = "",
    fixed_label_lead: bool = False,
    revision: Revision | None = None,
) -> Path:
    """Trains the intention and trajectory networks and the no-intention ablation on the
    training vehicles of `data`, exports them into out_dir, and evaluates on the test vehicles.

    anticipation_s: the longest label lead (default WindowConfig's); fixed_label_lead: label every
    change from anticipation_s before its crossing, not from its manoeuvre's start."""
    started = time.monotonic()
    out_dir = Path(out_dir)
    revision = revision or code_revision()  # the caller's, if it already asked git (cli_train does)
    window_options: dict = {"label_from_manoeuvre_start": not fixed_label_lead}
    if anticipation_s is not None:
        window_options["anticipation_s"] = anticipation_s
    window_config = WindowConfig(**window_options)
    config = dataclasses.replace(TrainConfig(seed=seed), **(train_overrides or {}))
    torch.set_num_threads(config.threads)

    splits = load_splits(data, road, window_config, seed)
    counts = split_counts(splits.windows)
    print(f"windows: {counts}")
    if min(counts["train"]["windows"], counts["val"]["windows"]) == 0:
        raise SystemExit("not enough vehicles for a train / val / test split: give more data")
    inputs = {name: network_inputs(w) for name, w in splits.windows.items() if name in ("train", "val")}
    # The intention network also learns from the windows ending every 0.1 s in the 5 s before
    # each crossing of its split (not just every 1 s): lane changes are rare, and these give it
    # ten times more change examples, and the hard keep examples just before a change begins.
    intention_inputs = {
        name: network_inputs(WindowSet.concatenate([splits.windows[name], splits.event_windows[name]]))
        for name in ("train", "val")
    }

    log_path = out_dir.parent / f".{out_dir.name}.{TRAINING_LOG}"
    log = EpochLog(log_path)
    intention_net, intention_summary = train_intention(intention_inputs["train"], intention_inputs["val"], config, log)
    # Back from the training prior (weights, extra change windows) to that of windows every 1 s.
    log_ratio = log_prior_ratio(
        intention_inputs["train"].intention, intention_summary["class_weights"], inputs["train"].intention
    )
    calibration = choose_shift(intention_net, log_ratio, inputs["val"].intention_features, inputs["val"].intention)
    apply_shift(intention_net, calibration["shift"])
    intention_summary["prior_shift"] = calibration
    print(f"intention prior shift: alpha {calibration['alpha']} (val macro-F1 {calibration['val_macro_f1']})")
    trajectory_net, trajectory_summary = train_trajectory(inputs["train"], inputs["val"], config, log)
    ablation_net, ablation_summary = train_trajectory(inputs["train"], inputs["val"], config, log, with_intention=False)

    roads = {r.road.name: list(r.road.markings) for r in splits.recordings}
    if len(roads) > 1:
        print(f"note: several roads {sorted(roads)}; the manifest's default road is the first")
    road_name, markings = next(iter(roads.items()))
    trained_on = describe_data(data)
    trained_on["statistics"] = dataset_statistics(splits.recordings, splits.windows, splits.events)
    manifest = {
        "name": out_dir.parent.name,
        "version": out_dir.name,
        "created": dt.datetime.now(dt.UTC).isoformat(timespec="seconds"),
        "code_revision": revision.label,
        **({"uncommitted_changes": list(revision.uncommitted)} if revision.uncommitted else {}),
        "road": {"name": road_name, "markings": markings},
        "normalisation": {
            "note": "applied inside both ONNX graphs; inputs are raw features",
            "intention": {
                "feature_mean": intention_net.normalise.mean.tolist(),
                "feature_std": intention_net.normalise.std.tolist(),
            },
            "trajectory": {
                "feature_mean": trajectory_net.normalise.mean.tolist(),
                "feature_std": trajectory_net.normalise.std.tolist(),
                "output_scale": trajectory_net.output_scale.tolist(),
            },
        },
        "trained_on": trained_on,
        "training": {
            "config": dataclasses.asdict(config),
            "windows": dataclasses.asdict(window_config),
            "intention": intention_summary,
            "trajectory": trajectory_summary,
            "no_intention": ablation_summary,
            "wall_time_s": round(time.monotonic() - started, 1),
            "command": command,
        },
        "data_split": {"seed": seed, "fractions": list(SPLIT_FRACTIONS), "by": "vehicle", "counts": counts},
        "metrics": {},
    }
    parity_inputs = inputs["val"].trajectory_features[:64]
    write_model_dir(out_dir, intention_net, trajectory_net, manifest, parity_inputs, {"no_intention": ablation_net})
    shutil.move(str(log_path), out_dir / TRAINING_LOG)
    print(f"exported {out_dir} after {time.monotonic() - started:.0f} s")
    if evaluate:
        evaluate_model(out_dir, data, out_dir / REPORT_DIR, "test", road, command, splits=splits)
    return out_dir


def _examples(windows: WindowSet, predictions, limit: int = 4) -> list[dict]:
    """A few test windows for the Fig. 5 plot: lane changes of both directions and a keep."""
    chosen = []
    for label in (LEFT, RIGHT, KEEP, LEFT):
        rows = np.flatnonzero((windows.intention == label) & ~np.isin(np.arange(len(windows)), chosen))
        if label != KEEP:
            rows = rows[windows.time_to_crossing_s[rows] > 1.0]
        if rows.size:
            chosen.append(int(rows[0]))
    return [
        {
            "x_hist": windows.x_hist[i],
            "y_hist": windows.y_hist[i],
            "x_fut": windows.x_fut[i],
            "y_fut": windows.y_fut[i],
            "mode_x": predictions.mode_x[i],
            "mode_y": predictions.mode_y[i],
            "probabilities": predictions.probabilities[i],
            "markings": windows.markings(i),
            "title": f"vehicle {windows.vehicle_key[i]}, true intention {INTENTIONS[windows.intention[i]]}",
        }
        for i in chosen[:limit]
    ]


def evaluate_model(
    model_dir: str | Path,
    data: list[str],
    out_dir: str | Path,
    split: str = "test",
    road: str | None = None,
    command: str = "",
    splits=None,
) -> dict:
    """Evaluates an exported model on the held-out vehicles of `data` (the split its training
    made, from the seed and window settings in its manifest); writes metrics, report, plots."""
    model_dir, out_dir = Path(model_dir), Path(out_dir)
    manifest = load_manifest(model_dir)
    if splits is None:
        window_config = window_config_from(manifest["training"]["windows"])
        splits = load_splits(data, road, window_config, int(manifest["data_split"]["seed"]))
    if split == "all":
        windows = WindowSet.concatenate(list(splits.windows.values()))
        event_windows = WindowSet.concatenate(list(splits.event_windows.values()))
    else:
        windows, event_windows = splits.windows[split], splits.event_windows[split]
    result, artefacts = evaluate(model_dir, windows, event_windows, splits.events)
    data_kind = describe_data(data)
    which = {"test": "the vehicles held out from training", "all": "every vehicle"}.get(split, f"the {split} vehicles")
    result["evaluated_on"] = f"{which} of {data_kind['description']}"
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_files = {
        "RMSE against horizon": plots.plot_rmse(artefacts["methods"], out_dir / "rmse.png").name,
        "Intention probability against time to the crossing (paper Fig. 6)": plots.plot_intention_vs_time(
            artefacts["series"], out_dir / "intention_vs_time.png"
        ).name,
        "Example predictions with their modes (paper Fig. 5)": plots.plot_examples(
            _examples(windows, artefacts["predictions"]), out_dir / "examples.png"
        ).name,
    }
    write_metrics(out_dir / "metrics.json", result)
    write_report(out_dir / "report.md", render(result, manifest, plot_files, command))
    if split == "test" and out_dir.resolve() == (model_dir / REPORT_DIR).resolve():
        update_manifest(model_dir, {"metrics": result})
    print(f"wrote {out_dir / 'report.md'}")
    return result
