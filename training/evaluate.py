"""Evaluation of an exported model against the baselines, on the same held-out windows.

The model is evaluated as it ships: its ONNX files through app.predictor, the code the service
runs. Every method sees the same windows; RMSE at 1..5 s per method, intention classification,
and lane-change anticipation on windows ending every 0.1 s before each crossing.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import numpy as np
import onnxruntime as ort

from app.core import contract
from app.predictor import PredictionPipeline, Predictions, Predictor, session_options
from training import baselines, metrics, spread_metrics
from training.map_based import map_based_prediction

CHUNK = 4096  # windows per predictor call: bounded memory, batches large enough to be fast


def predict_windows(pipeline: PredictionPipeline, windows, alone: bool = False) -> Predictions:
    """Runs the pipeline over every window of a WindowSet, road by road, in chunks, each window
    with its surroundings (WindowSet.surroundings) if the model sees them; alone=True: as a lone
    track (no other vehicle seen, a single-track request)."""
    n = len(windows)
    probabilities = np.empty((n, len(contract.INTENTIONS)))
    mode_x = np.empty((n, len(contract.INTENTIONS), contract.HORIZON_STEPS))
    mode_y = np.empty_like(mode_x)
    sigma_x = sigma_y = None
    for road_index, markings in enumerate(windows.roads):
        rows = np.flatnonzero(windows.road_index == road_index)
        for start in range(0, rows.size, CHUNK):
            idx = rows[start : start + CHUNK]
            neighbours = None if alone or not pipeline.uses_surroundings else windows.surroundings[idx]
            out = pipeline.predict(
                windows.x_hist[idx], windows.y_hist[idx], np.asarray(markings, dtype=float), neighbours
            )
            probabilities[idx], mode_x[idx], mode_y[idx] = out.probabilities, out.mode_x, out.mode_y
            if out.sigma_x is not None and out.sigma_y is not None:
                if sigma_x is None or sigma_y is None:
                    sigma_x, sigma_y = np.empty_like(mode_x), np.empty_like(mode_y)
                sigma_x[idx], sigma_y[idx] = out.sigma_x, out.sigma_y
    return Predictions(probabilities, mode_x, mode_y, pipeline.time_s, sigma_x=sigma_x, sigma_y=sigma_y)


def map_based_windows(windows) -> Predictions:
    """Autoware's map-based prediction (training.map_based) of every window of a WindowSet, road by
    road, as Predictions (its path confidences as the probabilities), for the same metrics."""
    n = len(windows)
    probabilities = np.empty((n, len(contract.INTENTIONS)))
    mode_x = np.empty((n, len(contract.INTENTIONS), contract.HORIZON_STEPS))
    mode_y = np.empty_like(mode_x)
    for road_index, markings in enumerate(windows.roads):
        rows = np.flatnonzero(windows.road_index == road_index)
        for start in range(0, rows.size, CHUNK):
            idx = rows[start : start + CHUNK]
            out = map_based_prediction(windows.x_hist[idx], windows.y_hist[idx], np.asarray(markings, dtype=float))
            probabilities[idx], mode_x[idx], mode_y[idx] = out.probabilities, out.mode_x, out.mode_y
    return Predictions(probabilities, mode_x, mode_y, baselines.FUTURE_TIME_S)


def no_intention_pipeline(predictor: Predictor) -> PredictionPipeline | None:
    """The 'one LSTM, no intention' ablation as a pipeline: its keep mode is the ablation.

    With the intention fixed to keep, the pipeline's keep mode takes features relative to the
    current lane and places x_dev on its centre: exactly how the ablation was trained.
    """
    file_name = predictor.manifest.ablations.get("no_intention")
    if not file_name:
        return None
    session = ort.InferenceSession(
        str(predictor.model_dir / file_name), session_options(), providers=["CPUExecutionProvider"]
    )
    keep_only = np.eye(len(contract.INTENTIONS), dtype=np.float32)[contract.KEEP]
    return PredictionPipeline(
        lambda f: np.broadcast_to(keep_only, (f.shape[0], len(keep_only))),
        lambda f: session.run([contract.TRAJECTORY_OUTPUT], {contract.TRAJECTORY_INPUT: f})[0],
        predictor.default_markings,
        predictor.feature_names,
    )


def best_mode(predictions: Predictions) -> tuple[np.ndarray, np.ndarray]:
    """(x, y), each (N, H) m: the trajectory of each window's most probable intention."""
    rows = np.arange(predictions.probabilities.shape[0])
    best = predictions.best
    return predictions.mode_x[rows, best], predictions.mode_y[rows, best]


def anticipation_series(predictions: Predictions, event_windows, events) -> list[dict]:
    """Per lane-change event: time before crossing (K,) s, decreasing, and P(correct) (K,).

    The correct intention of a window is the one whose target lane is the lane the vehicle
    changes to: the change's direction while the vehicle is still observed in its old lane, and
    keep once its smoothed position is already in the new one (the last instants before the
    crossing, where the smoothing leads the raw crossing time).
    """
    series = []
    for event_id in np.unique(event_windows.event_id[event_windows.event_id >= 0]):
        event = events[int(event_id)]
        rows = np.flatnonzero(event_windows.event_id == event_id)
        before = event_windows.time_to_crossing_s[rows]
        order = np.argsort(-before)
        rows, before = rows[order], before[order]
        correct = np.where(event_windows.current_lane[rows] == event.to_lane, contract.KEEP, event.direction)
        series.append(
            {
                "event_id": int(event_id),
                "direction": contract.INTENTIONS[event.direction],
                "time_before_crossing_s": before,
                "probability": predictions.probabilities[rows, correct],
            }
        )
    return series


def spread_metrics_of(predictions: Predictions, truth, cv: tuple[np.ndarray, np.ndarray], cv_sigma, dof=None) -> dict:
    """training.spread_metrics' report of a model with spreads: truth the true future (x, y),
    cv constant velocity's points (x, y), each (N, H) m; cv_sigma the spread fitted for it;
    dof the model's Student-t degrees of freedom (manifest Spread.dof), None for a Gaussian one."""
    assert predictions.sigma_x is not None and predictions.sigma_y is not None
    return spread_metrics.spread_report(
        predictions.probabilities,
        predictions.mode_x,
        predictions.mode_y,
        predictions.sigma_x,
        predictions.sigma_y,
        truth[0],
        truth[1],
        (cv[0], cv[1], *cv_sigma),
        dof=dof,
    )


def _rows(predictions: Predictions, rows: np.ndarray) -> Predictions:
    pick = lambda a: None if a is None else a[rows]  # noqa: E731
    return Predictions(
        predictions.probabilities[rows],
        predictions.mode_x[rows],
        predictions.mode_y[rows],
        predictions.time_s,
        sigma_x=pick(predictions.sigma_x),
        sigma_y=pick(predictions.sigma_y),
    )


def evaluate(model_dir: str | Path, test_windows, event_windows, events, fit_windows=None) -> tuple[dict, dict]:
    """Metrics of the model and every baseline on test_windows; anticipation on event_windows,
    whose event_id indexes into events (training.data.labels.LaneChangeEvent). fit_windows: the
    training split, on which constant velocity's Gaussian is fitted to score the model's spreads
    against (test_windows themselves if not given).

    Returns (metrics, artefacts): metrics as written to metrics.json (one key per method with
    rmse_lon_m / rmse_lat_m / rmse_m at 1..5 s, the same on lane_change_windows, change_detection
    (binary: crosses within 3 s or not), then intention, anticipation, counts), and
    artefacts, the arrays the plots need.
    """
    predictor = Predictor(model_dir)
    predictions = predict_windows(predictor, test_windows)
    truth = (test_windows.x_fut, test_windows.y_fut)
    model_x, model_y = best_mode(predictions)
    trajectories = {"model": (model_x, model_y)}
    for name, method in (
        ("constant_velocity", baselines.constant_velocity),
        ("constant_acceleration", baselines.constant_acceleration),
        ("kalman", baselines.kalman),
    ):
        trajectories[name] = method(test_windows.x_hist, test_windows.y_hist)
    # Autoware's own predictor, what its users run unless given another (training.map_based)
    map_based = map_based_windows(test_windows)
    trajectories["map_based"] = best_mode(map_based)
    ablation = no_intention_pipeline(predictor)
    if ablation is not None:
        ablated = predict_windows(ablation, test_windows)
        trajectories["no_intention"] = (ablated.mode_x[:, contract.KEEP], ablated.mode_y[:, contract.KEEP])
    # A model that sees the surroundings, also as a lone track (its surroundings unknown): what a
    # single-track request without context gets from it (from its lone networks, if it has them).
    lone = predict_windows(predictor, test_windows, alone=True) if predictor.uses_surroundings else None
    if lone is not None:
        trajectories["model_lone"] = best_mode(lone)
    methods = {name: metrics.rmse_per_horizon(px, py, *truth) for name, (px, py) in trajectories.items()}
    # On all windows the 99 % that keep their lane hide what the intention does: the same methods
    # on the windows whose 5 s future crosses a marking alone.
    changing = metrics.crosses_within(test_windows.time_to_crossing_s, contract.HORIZON_STEPS * contract.DT_S)
    lane_change_methods = (
        {
            name: metrics.rmse_per_horizon(px[changing], py[changing], truth[0][changing], truth[1][changing])
            for name, (px, py) in trajectories.items()
        }
        if changing.any()
        else {}
    )

    # The spreads, where the model has them: NLL against constant velocity's fitted Gaussian,
    # coverage, reliability; and minADE / minFDE over the modes for any model.
    displacement = spread_metrics.displacement_report(
        predictions.probabilities, predictions.mode_x, predictions.mode_y, *truth
    )
    spread_result = None
    if predictions.sigma_x is not None:
        fit = fit_windows if fit_windows is not None else test_windows
        cv_fit = baselines.constant_velocity(fit.x_hist, fit.y_hist)
        cv_sigma = spread_metrics.fitted_spread(fit.x_fut - cv_fit[0], fit.y_fut - cv_fit[1])
        cv = trajectories["constant_velocity"]
        dof = predictor.manifest.spread.dof if predictor.manifest.spread else None
        spread_result = spread_metrics_of(predictions, truth, cv, cv_sigma, dof)
        if changing.any():
            spread_result["lane_change_windows"] = spread_metrics_of(
                _rows(predictions, changing),
                (truth[0][changing], truth[1][changing]),
                (cv[0][changing], cv[1][changing]),
                cv_sigma,
                dof,
            )

    event_predictions = predict_windows(predictor, event_windows)
    series = anticipation_series(event_predictions, event_windows, events)
    true, best, ttc = test_windows.intention, predictions.best, test_windows.time_to_crossing_s
    # The binary score that published lane-change recognisers report: does the window's next
    # CHANGE_WITHIN_S cross a marking, and does the model say anything but keep.
    change_truth = metrics.crosses_within(ttc, metrics.CHANGE_WITHIN_S)
    lone_result = {}
    if lone is not None:
        lone_series = anticipation_series(predict_windows(predictor, event_windows, alone=True), event_windows, events)
        lone_result = {
            "lone_track": {
                "change_detection": {
                    "within_s": metrics.CHANGE_WITHIN_S,
                    **metrics.change_detection_report(change_truth, lone.best != contract.KEEP),
                },
                "intention_macro_f1": metrics.classification_report(true, lone.best)["macro_f1"],
                "anticipation": metrics.anticipation(
                    [(s["time_before_crossing_s"], s["probability"]) for s in lone_series]
                ),
            }
        }
    map_based_series = anticipation_series(map_based_windows(event_windows), event_windows, events)
    map_based_result = {
        "change_detection": {
            "within_s": metrics.CHANGE_WITHIN_S,
            **metrics.change_detection_report(change_truth, map_based.best != contract.KEEP),
        },
        "intention_macro_f1": metrics.classification_report(true, map_based.best)["macro_f1"],
        "anticipation": metrics.anticipation(
            [(s["time_before_crossing_s"], s["probability"]) for s in map_based_series]
        ),
    }
    result = {
        **methods,
        "lane_change_windows": {"windows": int(changing.sum()), **lane_change_methods},
        "modes": displacement,
        **({"spread": spread_result} if spread_result is not None else {}),
        "change_detection": {
            "within_s": metrics.CHANGE_WITHIN_S,
            **metrics.change_detection_report(change_truth, best != contract.KEEP),
        },
        "intention": {
            **metrics.classification_report(true, best),
            "recall_by_time_to_crossing": metrics.recall_by_time_to_crossing(true, best, ttc),
            "false_alarms": metrics.false_alarms(true, best, ttc),
        },
        "anticipation": metrics.anticipation([(s["time_before_crossing_s"], s["probability"]) for s in series]),
        **lone_result,
        "map_based_intention": map_based_result,
        # The same windows with their histories cut short (1 to 5 s), for a model that takes them
        "by_history_length": by_history_length(predictor, test_windows, event_windows, events)
        if predictor.min_history_steps < contract.HISTORY_STEPS
        else {},
        "counts": {
            "windows": int(len(test_windows)),
            "windows_per_class": {
                name: int(np.sum(test_windows.intention == i)) for i, name in enumerate(contract.INTENTIONS)
            },
            "events": len(series),
            "events_left": sum(s["direction"] == "left" for s in series),
            "events_right": sum(s["direction"] == "right" for s in series),
            "event_windows": int(len(event_windows)),
        },
    }
    artefacts = {
        "predictions": predictions,
        "series": series,
        "trajectories": trajectories,
        "methods": methods,
    }
    return result, artefacts


HISTORY_LENGTHS_S = (1, 2, 3, 5)
"""History lengths (s) the report compares on the same windows, each history cut to its last ones."""


def shortened(windows, steps: int):
    """A copy of a WindowSet whose histories keep their last `steps` steps, NaN before: what the
    service gets from a vehicle seen for steps * DT_S s. Its surroundings stay whole (the model
    reads none of a step before its target's history)."""
    hidden = np.arange(windows.x_hist.shape[1]) < windows.x_hist.shape[1] - steps
    return dataclasses.replace(
        windows,
        x_hist=np.where(hidden, np.nan, windows.x_hist),
        y_hist=np.where(hidden, np.nan, windows.y_hist),
    )


def by_history_length(predictor: PredictionPipeline, test_windows, event_windows, events) -> dict:
    """Per history length of HISTORY_LENGTHS_S that the model takes ({"1s": ..., "5s": ...}): on the
    same windows, each history shortened (`shortened`), the model's and constant velocity's RMSE
    on all windows and on the lane-change ones, change detection, intention macro-F1 and
    anticipation on the same shortened event windows."""
    truth = (test_windows.x_fut, test_windows.y_fut)
    changing = metrics.crosses_within(test_windows.time_to_crossing_s, contract.HORIZON_STEPS * contract.DT_S)
    change_truth = metrics.crosses_within(test_windows.time_to_crossing_s, metrics.CHANGE_WITHIN_S)
    out = {}
    for seconds in HISTORY_LENGTHS_S:
        steps = int(round(seconds / contract.DT_S))
        if steps < contract.min_history_steps(predictor.feature_names):
            continue
        windows = shortened(test_windows, steps)
        predictions = predict_windows(predictor, windows)
        methods = {
            "model": best_mode(predictions),
            "constant_velocity": baselines.constant_velocity(windows.x_hist, windows.y_hist),
        }
        series = anticipation_series(predict_windows(predictor, shortened(event_windows, steps)), event_windows, events)
        out[f"{seconds}s"] = {
            "history_steps": steps,
            **{name: metrics.rmse_per_horizon(px, py, *truth) for name, (px, py) in methods.items()},
            "lane_change_windows": {
                name: metrics.rmse_per_horizon(px[changing], py[changing], truth[0][changing], truth[1][changing])
                for name, (px, py) in methods.items()
            }
            if changing.any()
            else {},
            "change_detection": metrics.change_detection_report(change_truth, predictions.best != contract.KEEP),
            "intention_macro_f1": metrics.classification_report(test_windows.intention, predictions.best)["macro_f1"],
            "anticipation": metrics.anticipation([(s["time_before_crossing_s"], s["probability"]) for s in series]),
        }
    return out


def write_metrics(path: Path, result: dict) -> None:
    """metrics.json, atomically."""
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(result, indent=2) + "\n")
    tmp.replace(path)
