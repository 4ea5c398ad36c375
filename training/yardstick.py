"""A yardstick for the intention network: gradient-boosted trees on a few steps of the same inputs.

The question it answers (issue 23): does the ego vehicle's own motion, as the networks receive
it, hold more lead than the networks draw from it? The yardstick sees each window through a
handful of summary steps of the networks' own input tensor (training.prepare.network_inputs):
the 8 own-motion features (contract.FEATURE_NAMES) at the last observed step and LAGS_S before
it, optionally the surroundings at the last step. Its variants change one thing at a time:
the labels it learns (WindowConfig.label_from_manoeuvre_start), the surroundings, and the
derivatives (the core's Savitzky-Golay fit, evaluated off-centre at the window's end, or
backward differences of the raw positions, `causal_own_motion`).

It is scored with the project's own metrics (training.metrics) and anticipation series
(training.evaluate.anticipation_series), so its numbers sit beside the network's in one table.
Shapes: N windows of T history steps; F = contract.N_FEATURES; S = surroundings.N_SURROUNDING.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.core import road
from app.core.contract import (
    DT_S,
    FEATURE_NAMES,
    HORIZON_STEPS,
    INTENTIONS,
    KEEP,
    LEFT,
    N_FEATURES,
    SURROUNDING_FEATURES,
    X_DEV_DOT,
)
from app.predictor import Predictions
from training import metrics
from training.calibrate import ALPHAS
from training.evaluate import anticipation_series
from training.prepare import network_inputs

LAGS_S: tuple[float, ...] = (0.0, 0.4, 1.0, 2.0)
"""How long before the window's last observed step each summary step lies, s (the outside
check's: now, and 0.4, 1 and 2 s ago)."""

CAUSAL_SPAN_STEPS = 4
"""Steps (0.4 s) of each backward difference in causal_own_motion: a speed over 0.4 s is that of
0.2 s before the last step, a tenth of the Savitzky-Golay fit's 2.1 s window, and divides
position noise by 0.4 s rather than by 0.1 s."""

FEATURE_SETS: tuple[str, ...] = ("smoothed", "smoothed+surroundings", "causal")
"""What a yardstick sees: the networks' own-motion inputs (smoothed), those and the
surroundings at the last step, or the same 8 quantities by backward differences (causal)."""

OBSERVED_FROM_S = 3.1
"""Events seen from at least this long before their crossing (their earliest event window ends
that early): the 3 s label lead and the step before it. A window needs a full 5 s history, so an
event early in its track has none that early, and its anticipation time is capped by the track,
not the model; label leads, and the second set of anticipation statistics, count only these."""

CHUNK = 50_000  # windows turned into summaries at a time: bounds network_inputs' (chunk, T, F) copies


def summary_steps(history_steps: int, lags_s: tuple[float, ...] = LAGS_S) -> np.ndarray:
    """(len(lags_s),) int index into a history of history_steps of each lag, newest first."""
    steps = history_steps - 1 - np.round(np.asarray(lags_s) / DT_S).astype(np.int64)
    if steps.min() < 0:
        raise ValueError(f"a lag of {max(lags_s)} s needs more than {history_steps} history steps")
    return steps


def summarise(own: np.ndarray, surroundings: np.ndarray | None = None) -> np.ndarray:
    """(N, len(LAGS_S) * F [+ S]) float32 summary of each window.

    own: (N, T, F) per-step own motion; surroundings: (N, T, S) or None. Columns: all F features
    at the last step, then all F at the next lag, ... (summary_names), then the surroundings at
    the last step.
    """
    steps = summary_steps(own.shape[1])
    parts = [own[:, steps, :].reshape(own.shape[0], -1)]
    if surroundings is not None:
        parts.append(surroundings[:, -1, :])
    return np.concatenate(parts, axis=1).astype(np.float32)


def summary_names(with_surroundings: bool = False) -> list[str]:
    """Column names of summarise's output, e.g. 'x_dev_dot@-0.4s'."""
    names = [f"{name}@-{lag:g}s" for lag in LAGS_S for name in FEATURE_NAMES]
    return names + (list(SURROUNDING_FEATURES) if with_surroundings else [])


def _backward_difference(values: np.ndarray, span: int) -> np.ndarray:
    """(N, T) (values[t] - values[t - span]) / (span * DT_S); NaN for the first span steps."""
    out = np.full(values.shape, np.nan)
    out[:, span:] = (values[:, span:] - values[:, :-span]) / (span * DT_S)
    return out


def causal_own_motion(windows, span_steps: int = CAUSAL_SPAN_STEPS) -> np.ndarray:
    """(N, T, F) float32: FEATURE_NAMES of the raw positions, without the core's smoothing.

    Offsets are of the raw x (x_rel from the nearest marking, x_dev from the centre of the lane
    the raw last position is in); speeds and accelerations are backward differences over
    span_steps (NaN where the history is too short: the first span_steps, resp. 2 * span_steps
    steps), so no value uses a sample after its own step.
    """
    x_hist, y_hist = np.asarray(windows.x_hist, np.float64), np.asarray(windows.y_hist, np.float64)
    out = np.empty(x_hist.shape + (N_FEATURES,), dtype=np.float32)
    for road_index, markings in enumerate(windows.roads):
        rows = np.flatnonzero(windows.road_index == road_index)
        if rows.size == 0:
            continue
        markings = road.validate_markings(markings)
        x, y = x_hist[rows], y_hist[rows]
        centre = road.lane_centres(markings)[road.current_lane(x[:, -1], markings)]
        x_dot = _backward_difference(x, span_steps)
        v_y = _backward_difference(y, span_steps)
        columns = {
            "x_rel": x - road.nearest_marking(x, markings),
            "x_rel_dot": x_dot,
            "x_rel_ddot": _backward_difference(x_dot, span_steps),
            "x_dev": x - centre[:, None],
            "x_dev_dot": x_dot,
            "x_dev_ddot": _backward_difference(x_dot, span_steps),
            "v_y": v_y,
            "a_y": _backward_difference(v_y, span_steps),
        }
        for i, name in enumerate(FEATURE_NAMES):
            out[rows, :, i] = columns[name]
    return out


def yardstick_inputs(windows, feature_set: str) -> np.ndarray:
    """(N, K) float32 summaries of a WindowSet's windows for one of FEATURE_SETS, chunk by chunk."""
    if feature_set not in FEATURE_SETS:
        raise ValueError(f"feature_set must be one of {FEATURE_SETS}, got {feature_set!r}")
    parts = []
    for start in range(0, len(windows), CHUNK):
        chunk = windows.subset(np.arange(start, min(start + CHUNK, len(windows))))
        if feature_set == "causal":
            parts.append(summarise(causal_own_motion(chunk)))
        else:
            # The networks' own inputs: x_dev from the current lane's centre (intention_features).
            inputs = network_inputs(chunk)
            with_s = inputs.surroundings if feature_set == "smoothed+surroundings" else None
            parts.append(summarise(inputs.intention_features, with_s))
    width = len(summary_names(feature_set == "smoothed+surroundings"))
    return np.concatenate(parts) if parts else np.zeros((0, width), np.float32)


def fit_yardstick(features: np.ndarray, labels: np.ndarray, seed: int = 0, max_iter: int = 500):
    """A HistGradientBoostingClassifier of labels (N,) KEEP / LEFT / RIGHT from features (N, K),
    on one OpenMP thread (the machine's cores are shared), early-stopped on 10 % of the rows.

    No class weights: the training prior is undone afterwards by a prior shift, as the network's
    is (training/calibrate.py)."""
    from sklearn.ensemble import HistGradientBoostingClassifier
    from threadpoolctl import threadpool_limits

    model = HistGradientBoostingClassifier(
        max_iter=max_iter, learning_rate=0.1, early_stopping=True, validation_fraction=0.1, random_state=seed
    )
    with threadpool_limits(limits=1):
        model.fit(features, labels)
    return model


def predict_proba(model, features: np.ndarray) -> np.ndarray:
    """(N, 3) float64 probabilities in INTENTIONS order (a class absent in training gets 0)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        raw = model.predict_proba(features)
    out = np.zeros((features.shape[0], len(INTENTIONS)))
    out[:, np.asarray(model.classes_, dtype=np.int64)] = raw
    return out


def shift_probabilities(probabilities: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """(N, 3) softmax(log p + shift): probabilities moved to another class prior (calibrate.py)."""
    logits = np.log(np.maximum(probabilities, 1e-12)) + np.asarray(shift, dtype=np.float64)
    logits -= logits.max(axis=1, keepdims=True)
    e = np.exp(logits)
    return e / e.sum(axis=1, keepdims=True)


def choose_alpha(probabilities: np.ndarray, log_ratio: np.ndarray, labels: np.ndarray) -> dict:
    """training.calibrate.choose_shift for probabilities instead of a network: the alpha of ALPHAS
    whose shift alpha * log_ratio gives the best macro-F1 on these (validation) windows."""
    scores = {}
    for alpha in ALPHAS:
        pred = shift_probabilities(probabilities, alpha * log_ratio).argmax(axis=1)
        scores[alpha] = metrics.classification_report(labels, pred)["macro_f1"]
    best = max(ALPHAS, key=lambda a: (scores[a], -a))  # ties: the smaller shift, as calibrate.py
    return {"alpha": best, "shift": (best * log_ratio).tolist(), "val_macro_f1": {str(a): s for a, s in scores.items()}}


@dataclass
class EvaluationSet:
    """The windows one table row is scored on: stride windows under both label rules (same
    windows, same order) and the event windows of the same vehicles, with their events."""

    windows: object  # WindowSet, labels as shipped (manoeuvre-start lead)
    fixed_intention: np.ndarray  # (N,) the same windows' labels under the fixed 3 s lead
    event_windows: object  # WindowSet
    events: list

    def __post_init__(self) -> None:
        if self.fixed_intention.shape != self.windows.intention.shape:
            raise ValueError("fixed_intention must label the same windows as windows")


BOOTSTRAP_RESAMPLES = 2000


def bootstrap_interval(statistic, *samples: np.ndarray, level: float = 0.9, seed: int = 0) -> tuple[float, float]:
    """The central `level` interval of statistic(*samples) over resamples of the events (the same
    resampled indices for every sample, so paired samples stay paired)."""
    n = len(samples[0])
    if n == 0:
        return (float("nan"), float("nan"))
    rng = np.random.default_rng(seed)
    values = [statistic(*(np.asarray(x)[idx] for x in samples)) for idx in rng.integers(0, n, (BOOTSTRAP_RESAMPLES, n))]
    lo, hi = np.percentile(values, [50 * (1 - level), 50 * (1 + level)])
    return (float(lo), float(hi))


def score(probabilities: np.ndarray, event_probabilities: np.ndarray, data: EvaluationSet) -> dict:
    """One table row: the project's metrics of intention probabilities (N, 3) on data.windows and
    (M, 3) on data.event_windows.

    - macro_f1_shipped / macro_f1_fixed: keep / left / right at the argmax, against each label rule;
    - change_f1: change detection (crosses a marking within CHANGE_WITHIN_S, argmax not keep);
    - recognised, median_s, p10_s: metrics.anticipation over the events;
    - median_s_interval: 90 % bootstrap interval of median_s over the events; event_times: each
      event's anticipation time, s (in event id order, so rows on one set can be paired);
    - recognised_observed, median_s_observed, events_observed: the same over the events seen from
      OBSERVED_FROM_S before their crossing (observed_events);
    - false_alarm_rate: among keep windows whose 5 s future crosses no marking (vehicles keeping
      their lane), the share predicted as a change; the same set under both label rules.
    """
    windows = data.windows
    best = probabilities.argmax(axis=1)
    ttc = windows.time_to_crossing_s
    change = metrics.crosses_within(ttc, metrics.CHANGE_WITHIN_S)
    keepers = (windows.intention == KEEP) & ~np.isfinite(ttc)
    # anticipation_series reads the probabilities only; the modes are not needed here.
    empty_modes = np.zeros((len(event_probabilities), len(INTENTIONS), 0))
    predictions = Predictions(event_probabilities, empty_modes, empty_modes, np.arange(HORIZON_STEPS) * DT_S)
    series = anticipation_series(predictions, data.event_windows, data.events)
    lead = metrics.anticipation([(s["time_before_crossing_s"], s["probability"]) for s in series])
    times = np.array([metrics.anticipation_time(s["time_before_crossing_s"], s["probability"]) for s in series])
    observed = set(observed_events(data.event_windows, OBSERVED_FROM_S).tolist())
    lead_observed = metrics.anticipation(
        [(s["time_before_crossing_s"], s["probability"]) for s in series if s["event_id"] in observed]
    )
    return {
        "macro_f1_shipped": metrics.classification_report(windows.intention, best)["macro_f1"],
        "macro_f1_fixed": metrics.classification_report(data.fixed_intention, best)["macro_f1"],
        "change_f1": metrics.change_detection_report(change, best != KEEP)["macro_f1"],
        "recognised": lead["recognised_before_crossing"],
        "median_s": lead["median_s"],
        "p10_s": lead["p10_s"],
        "events": lead["events"],
        "median_s_interval": bootstrap_interval(np.median, times),
        "event_times": times.tolist(),
        "recognised_observed": lead_observed["recognised_before_crossing"],
        "median_s_observed": lead_observed["median_s"],
        "events_observed": lead_observed["events"],
        "false_alarm_rate": float(np.mean(best[keepers] != KEEP)) if keepers.any() else None,
        "keepers": int(keepers.sum()),
        "windows": len(windows),
    }


def observed_events(event_windows, observed_from_s: float = 0.0) -> np.ndarray:
    """Ids of the events whose earliest event window ends at least observed_from_s before the
    crossing: an event near the start of its track has no window with a full history before
    that, so its label lead would be the track's, not the label rule's."""
    ids = np.unique(event_windows.event_id[event_windows.event_id >= 0])
    first = np.array([event_windows.time_to_crossing_s[event_windows.event_id == e].max() for e in ids])
    return ids[first >= observed_from_s - 1e-9] if ids.size else ids


def label_lead(event_windows, events, observed_from_s: float = 0.0) -> np.ndarray:
    """(E,) s for each of observed_events: the time from its first change-labelled window (the
    earliest window carrying the event's direction) to its crossing; 0.0 if no window carries it."""
    leads = []
    for event_id in observed_events(event_windows, observed_from_s):
        rows = np.flatnonzero(event_windows.event_id == event_id)
        labelled = rows[event_windows.intention[rows] == events[int(event_id)].direction]
        leads.append(float(event_windows.time_to_crossing_s[labelled].max()) if labelled.size else 0.0)
    return np.asarray(leads, dtype=np.float64)


def end_lateral_speed(event_windows, estimator: str) -> np.ndarray:
    """(M,) m/s lateral speed at each window's last step: "smoothed", the core's Savitzky-Golay
    fit as the networks receive it (x_dev_dot), or "causal", causal_own_motion's backward
    difference."""
    parts = []
    for start in range(0, len(event_windows), CHUNK):
        chunk = event_windows.subset(np.arange(start, min(start + CHUNK, len(event_windows))))
        own = network_inputs(chunk).intention_features if estimator == "smoothed" else causal_own_motion(chunk)
        parts.append(own[:, -1, X_DEV_DOT].astype(np.float64))
    return np.concatenate(parts) if parts else np.zeros(0)


def onset_lead(event_windows, events, lateral_speed: np.ndarray, threshold_mps: float, observed_from_s: float):
    """(E,) s per observed event: how long before the crossing the lateral speed towards the new
    lane, as estimated at the end of each event window, rose to threshold_mps for the last time
    (metrics.anticipation_time's rule on the speed instead of a probability): when an observer
    of that estimate would first see the manoeuvre (labels.py rule 5 is the same with a centred
    estimate, which looks ahead)."""
    leads = []
    for event_id in observed_events(event_windows, observed_from_s):
        event = events[int(event_id)]
        rows = np.flatnonzero(event_windows.event_id == event_id)
        before = event_windows.time_to_crossing_s[rows]
        order = np.argsort(-before)
        towards = -1.0 if event.direction == LEFT else 1.0  # left is towards smaller x
        speed = towards * np.asarray(lateral_speed, dtype=np.float64)[rows[order]]
        leads.append(metrics.anticipation_time(before[order], speed, threshold=threshold_mps))
    return np.asarray(leads, dtype=np.float64)
