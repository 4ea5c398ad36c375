"""Evaluation metrics: RMSE per horizon, intention classification, lane-change anticipation.

Pure numpy functions returning plain dicts of floats / ints / lists, ready for metrics.json.
Coordinates as everywhere in the project: x lateral (m, growing to the right), y longitudinal (m,
direction of travel); future step k (0-based) lies (k + 1) * DT_S after the last observation.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from app.core.contract import DT_S, HORIZON_STEPS, INTENTIONS

HORIZONS_S: tuple[int, ...] = (1, 2, 3, 4, 5)
"""Horizons (s) at which RMSE is reported, as in the paper's Table I."""

HORIZON_INDEX: tuple[int, ...] = tuple(int(round(h / DT_S)) - 1 for h in HORIZONS_S)
"""Future step index of each horizon: step k lies (k + 1) * DT_S ahead, so 1 s is step 9."""

RECOGNITION_THRESHOLD = 0.5
"""Probability the correct intention must exceed (strictly) to count as recognised."""


def _positions(name: str, value, shape: tuple[int, ...] | None = None) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float64)
    if arr.ndim != 2 or arr.shape[1] != HORIZON_STEPS:
        raise ValueError(f"{name} must have shape (N, {HORIZON_STEPS}), got {arr.shape}")
    if shape is not None and arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}, expected {shape} like pred_x")
    return arr


def rmse_per_horizon(pred_x, pred_y, true_x, true_y) -> dict[str, list[float]]:
    """RMSE (m) over N windows at 1..5 s ahead, longitudinal, lateral and Euclidean.

    pred_x, pred_y, true_x, true_y: (N, HORIZON_STEPS) m. Returns
    {"rmse_lon_m", "rmse_lat_m", "rmse_m"}, each a list of len(HORIZONS_S) floats:
    lon = sqrt(mean(dy^2)), lat = sqrt(mean(dx^2)), Euclidean = sqrt(mean(dx^2 + dy^2)), so
    rmse_m^2 = rmse_lon_m^2 + rmse_lat_m^2. The mean is over windows at one step (not over steps
    up to it), the convention of the paper and of the NGSIM literature.
    """
    px = _positions("pred_x", pred_x)
    shape = px.shape
    py, tx, ty = (_positions(n, v, shape) for n, v in (("pred_y", pred_y), ("true_x", true_x), ("true_y", true_y)))
    if shape[0] == 0:
        raise ValueError("need at least one window to compute an RMSE")
    idx = list(HORIZON_INDEX)
    dx2 = (px[:, idx] - tx[:, idx]) ** 2
    dy2 = (py[:, idx] - ty[:, idx]) ** 2
    return {
        "rmse_lon_m": np.sqrt(dy2.mean(axis=0)).tolist(),
        "rmse_lat_m": np.sqrt(dx2.mean(axis=0)).tolist(),
        "rmse_m": np.sqrt((dx2 + dy2).mean(axis=0)).tolist(),
    }


def _class_indices(name: str, labels, classes: Sequence[str]) -> np.ndarray:
    arr = np.asarray(labels)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a flat sequence of labels, got shape {arr.shape}")
    if arr.dtype.kind in "US" or arr.dtype == object:
        lookup = {c: i for i, c in enumerate(classes)}
        unknown = sorted({str(v) for v in arr.tolist()} - set(lookup))
        if unknown:
            raise ValueError(f"{name} holds labels {unknown} not among the classes {list(classes)}")
        return np.array([lookup[v] for v in arr.tolist()], dtype=np.int64)
    if arr.size and arr.dtype.kind not in "iu":
        raise ValueError(f"{name} must hold class indices (int) or class names, got dtype {arr.dtype}")
    arr = arr.astype(np.int64)
    if arr.size and (arr.min() < 0 or arr.max() >= len(classes)):
        raise ValueError(f"{name} holds indices outside 0..{len(classes) - 1}")
    return arr


def _ratio(num: float, den: float) -> float:
    # Undefined ratios (no prediction of a class, no example of it) count as 0.0, like
    # scikit-learn's zero_division=0: a class the model never predicts must not look perfect.
    return float(num / den) if den > 0 else 0.0


def classification_report(true, pred, classes: Sequence[str] = INTENTIONS) -> dict:
    """Accuracy, macro-F1, per-class precision / recall / F1 / support and the confusion matrix.

    true, pred: (N,) class indices into `classes` (int) or class names (str). Returns
    {"accuracy", "macro_f1", "per_class": {name: {"precision", "recall", "f1", "support"}},
    "confusion_matrix"}: confusion_matrix[i][j] counts windows of true class i predicted as j.
    Zero divisions give 0.0. macro_f1 is the unweighted mean of the F1 of every class in
    `classes`, including a class absent from both `true` and `pred` (its F1 is 0.0), so the
    score always averages the same classes.
    """
    t = _class_indices("true", true, classes)
    p = _class_indices("pred", pred, classes)
    if t.shape != p.shape:
        raise ValueError(f"true has {t.size} labels but pred has {p.size}")
    c = len(classes)
    confusion = np.bincount(t * c + p, minlength=c * c).reshape(c, c)
    per_class = {}
    for i, name in enumerate(classes):
        tp = float(confusion[i, i])
        precision = _ratio(tp, confusion[:, i].sum())
        recall = _ratio(tp, confusion[i, :].sum())
        per_class[name] = {
            "precision": precision,
            "recall": recall,
            "f1": _ratio(2 * precision * recall, precision + recall),
            "support": int(confusion[i, :].sum()),
        }
    return {
        "accuracy": _ratio(np.trace(confusion), t.size),
        "macro_f1": float(np.mean([m["f1"] for m in per_class.values()])),
        "per_class": per_class,
        "confusion_matrix": confusion.tolist(),
    }


CHANGE_WITHIN_S = 3.0
"""A window "changes lane" for the binary intention score when its future crosses a marking within
this many seconds of its last observed step (the label lead of training/data/windows.py)."""


def crosses_within(time_to_crossing_s, within_s: float) -> np.ndarray:
    """(N,) bool: windows whose next marking crossing lies in (0, within_s] s after their end.

    time_to_crossing_s: (N,) s as in WindowSet (NaN when no crossing lies in the future horizon;
    down to -crossing_grace_s for windows that end just after one, whose future crosses nothing).
    """
    ttc = np.asarray(time_to_crossing_s, dtype=np.float64)
    with np.errstate(invalid="ignore"):
        return np.isfinite(ttc) & (ttc > 0) & (ttc <= within_s)


def change_detection_report(true_change, pred_change) -> dict:
    """Lane change or not, as two classes: accuracy, macro-F1 and per class, as classification_report.

    true_change, pred_change: (N,) bool, True for "changes lane" (e.g. crosses_within of the truth,
    and a predicted intention other than keep). Direction errors count as hits here: what is
    scored is whether the change is seen coming, the score published lane-change recognisers give.
    """
    t = np.asarray(true_change, dtype=bool).astype(np.int64)
    p = np.asarray(pred_change, dtype=bool).astype(np.int64)
    return classification_report(t, p, classes=("keep", "change"))


RECALL_BINS_S: tuple[float, ...] = (-0.5, 0.0, 0.5, 1.0, 1.5, 2.0, 3.0)
"""Edges (s) of the time-to-crossing bins over which recall_by_time_to_crossing is reported: from
the windows that end just after the crossing while still observed in the old lane (down to
-crossing_grace_s, training/data/windows.py) to the longest label lead (anticipation_s)."""


def _windows_with_crossing_times(true, pred, time_to_crossing_s) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(true, pred) as class indices and time_to_crossing_s as float64, all (N,), or ValueError."""
    t = _class_indices("true", true, INTENTIONS)
    p = _class_indices("pred", pred, INTENTIONS)
    ttc = np.asarray(time_to_crossing_s, dtype=np.float64)
    if not (t.shape == p.shape == ttc.shape):
        raise ValueError(f"true, pred and time_to_crossing_s differ in shape: {t.shape}, {p.shape}, {ttc.shape}")
    return t, p, ttc


def recall_by_time_to_crossing(true, pred, time_to_crossing_s, edges: Sequence[float] = RECALL_BINS_S) -> list[dict]:
    """Recall of the lane-change windows, binned by how long before their crossing they end.

    true, pred: (N,) class indices (KEEP = 0); time_to_crossing_s: (N,) s from each window's last
    observed step to the crossing of the change it carries (NaN for keep windows). Returns one
    {"from_s", "to_s", "windows", "recall"} per bin [from_s, to_s) (the last one closed) of the
    change windows (true != KEEP), recall = fraction predicted as their own direction (0.0 for an empty bin). Where a
    model recognises changes, and where it cannot yet: the macro-F1 in one number hides it.
    """
    t, p, ttc = _windows_with_crossing_times(true, pred, time_to_crossing_s)
    change = t != 0
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        below_hi = ttc <= hi if hi == edges[-1] else ttc < hi
        in_bin = change & (ttc >= lo) & below_hi
        n = int(in_bin.sum())
        recall = _ratio(np.sum(p[in_bin] == t[in_bin]), n)
        rows.append({"from_s": float(lo), "to_s": float(hi), "windows": n, "recall": recall})
    return rows


def false_alarms(true, pred, time_to_crossing_s) -> dict:
    """Keep windows predicted as a lane change, split by whether a crossing follows.

    Same inputs as recall_by_time_to_crossing, except that time_to_crossing_s of a keep window is
    the time to the next crossing within the future horizon, NaN if there is none. Returns
    {"keep_windows", "predicted_change", "before_a_crossing", "no_crossing_ahead"}: the alarms raised
    early for a change that does come (before_a_crossing), and those for one that never comes in
    the horizon (a manoeuvre abandoned, a drift within the lane).
    """
    t, p, ttc = _windows_with_crossing_times(true, pred, time_to_crossing_s)
    alarm = (t == 0) & (p != 0)
    return {
        "keep_windows": int(np.sum(t == 0)),
        "predicted_change": int(alarm.sum()),
        "before_a_crossing": int(np.sum(alarm & np.isfinite(ttc))),
        "no_crossing_ahead": int(np.sum(alarm & ~np.isfinite(ttc))),
    }


def anticipation_time(time_before_crossing_s, probability, threshold: float = RECOGNITION_THRESHOLD) -> float:
    """Anticipation time (s) of one lane-change event; 0.0 when it is not recognised.

    time_before_crossing_s: (K,) s, strictly decreasing, time from each prediction to the
    marking crossing (the series runs up to the crossing, t >= 0; samples with t < 0, after the
    crossing, are ignored). probability: (K,) probability of the event's correct intention
    (left or right) predicted at each of those times.

    Definition: take the last run of consecutive samples, ending at the latest sample at or before
    the crossing, in which probability > threshold. The anticipation time is the time before
    the crossing of the run's first sample: from then on the correct intention stays above the
    threshold up to the crossing. A series that rises, dips and rises again counts from the last
    rise. If the latest sample is not above the threshold, the event was not recognised in time
    and gets 0.0. The time is that of a sample (no interpolation between samples): it is what a
    system predicting every DT_S would have known. A series above the threshold from its first
    sample gives that sample's time, a lower bound of the true anticipation.
    """
    t = np.asarray(time_before_crossing_s, dtype=np.float64)
    p = np.asarray(probability, dtype=np.float64)
    if t.ndim != 1 or t.shape != p.shape:
        raise ValueError(f"time and probability must be (K,) of one length, got {t.shape} and {p.shape}")
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        raise ValueError("time and probability must be finite")
    if np.any(np.diff(t) >= 0):
        raise ValueError("time_before_crossing_s must be strictly decreasing (oldest prediction first)")
    keep = t >= 0
    t, p = t[keep], p[keep]
    if t.size == 0:
        raise ValueError("the event has no sample at or before the crossing (t >= 0)")
    below = np.flatnonzero(p <= threshold)
    if below.size and below[-1] == t.size - 1:
        return 0.0
    first_of_run = below[-1] + 1 if below.size else 0
    return float(t[first_of_run])


def anticipation(events: Sequence[tuple[np.ndarray, np.ndarray]]) -> dict:
    """How long before the lane-marking crossing lane changes are recognised.

    events: one (time_before_crossing_s (K,) s, probability_of_correct_intention (K,)) pair per
    lane-change event, sampled every DT_S from about 5 s before the crossing up to it; see
    anticipation_time for the per-event definition. Returns
    - median_s: median anticipation time (s), unrecognised events counting as 0.0;
    - p10_s: 10th percentile (s, linear interpolation): 90 % of events were recognised at least
      this long before the crossing; it describes the worst tenth;
    - recognised_before_crossing: fraction of events with an anticipation time > 0, i.e. whose
      correct intention was above 0.5 at some sample strictly before the crossing and stayed
      above it through the last sample;
    - events: number of events.
    With no events the three statistics are None (null in JSON), not a misleading 0.
    """
    times = np.array([anticipation_time(t, p) for t, p in events], dtype=np.float64)
    if times.size == 0:
        return {"median_s": None, "p10_s": None, "recognised_before_crossing": None, "events": 0}
    return {
        "median_s": float(np.median(times)),
        "p10_s": float(np.percentile(times, 10)),
        "recognised_before_crossing": float(np.mean(times > 0)),
        "events": int(times.size),
    }
