"""Models side by side on the same windows, recording by recording: RMSE at 1..5 s of each model's
most probable mode and of constant velocity, as ratios to constant velocity.

For questions the per-model reports cannot answer on their own, e.g. "is the new model no worse than
the old on the twin's congested I-80 test vehicles": the windows are those of one split, made from
the --data files with the first model's window settings and split seed (the split is by vehicle and
does not depend on the labels, so it is the split every model trained on these files made); each
model predicts them as it ships (its ONNX files through app.predictor), with its surroundings where
it sees them.

    python scripts/compare_by_recording.py --models model_store/dual_lstm/8 model_store/dual_lstm/6 \
        --data data/twin/sumo-i80-congested.txt data/twin/sumo-i80-transitional.txt \
        data/twin/sumo-motorway-free.txt --split test
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from app.core.manifest import load_manifest
from app.predictor import Predictor
from training import baselines, metrics
from training.data.windows import WindowSet
from training.datasets import load_splits
from training.evaluate import best_mode, predict_windows
from training.pipeline import window_config_from


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--models", nargs="+", required=True, metavar="DIR")
    parser.add_argument("--data", nargs="+", required=True, metavar="PATH")
    parser.add_argument("--split", default="test", choices=("train", "val", "test", "all"))
    args = parser.parse_args()

    first = load_manifest(Path(args.models[0]))
    splits = load_splits(args.data, None, window_config_from(first.training.windows), first.data_split.seed)
    parts = list(splits.windows.values()) if args.split == "all" else [splits.windows[args.split]]
    windows = WindowSet.concatenate(parts)
    truth = (windows.x_fut, windows.y_fut)
    cv = baselines.constant_velocity(windows.x_hist, windows.y_hist)
    predicted = {}
    for model_dir in args.models:
        predictor = Predictor(model_dir)
        predicted[f"{predictor.name}/{predictor.version}"] = best_mode(predict_windows(predictor, windows))
    print(f"{args.split} windows of {', '.join(args.data)}\n")
    print("| recording | windows | method | lon 1 s | 5 s | lat 1 s | 5 s | combined 5 s | / CV lon 1 s | lon 5 s |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r, source in enumerate(windows.sources):
        rows = np.flatnonzero(windows.recording_index == r)
        if not rows.size:
            continue
        base = metrics.rmse_per_horizon(cv[0][rows], cv[1][rows], truth[0][rows], truth[1][rows])
        for name, (px, py) in [("constant velocity", cv), *predicted.items()]:
            m = metrics.rmse_per_horizon(px[rows], py[rows], truth[0][rows], truth[1][rows])
            lon, lat, both = m["rmse_lon_m"], m["rmse_lat_m"], m["rmse_m"]
            print(
                f"| {Path(source).name} | {rows.size} | {name} | {lon[0]:.2f} | {lon[4]:.2f} | {lat[0]:.3f} | "
                f"{lat[4]:.2f} | {both[4]:.2f} | {lon[0] / base['rmse_lon_m'][0]:.2f} | "
                f"{lon[4] / base['rmse_lon_m'][4]:.2f} |"
            )


if __name__ == "__main__":
    main()
