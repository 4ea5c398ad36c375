"""Why the intention network lags the ego signal: a gradient-boosted yardstick on the same inputs,
trained on the twin and scored beside the shipped network on real highD validation recordings.

    OMP_NUM_THREADS=1 nice -n 10 python scripts/intention_yardstick.py \\
        [--twin FILE ...] [--validation PATH ...] [--model model_store/dual_lstm/6] \\
        [--ceiling-train 26 --ceiling-eval 30] [--cache DIR] [--out FILE.md] [--json FILE.json]

Rows (training/yardstick.py says what the yardstick sees):
  a  yardstick, smoothed own motion, labels as shipped (manoeuvre-start lead)
  b  the same, labels with the fixed 3 s lead
  c  b with the surroundings at the last step
  d  b with backward differences of the raw positions instead of the core's smoothing
  e  the shipped network (its ONNX files through app.predictor, as evaluate.py runs it)
  f  b trained on one validation recording's training vehicles, scored on another (in-domain)
  g  c trained and scored so

Every yardstick is trained on the twin's training split (stride windows and event windows, as
the intention network is) and prior-shifted by an alpha chosen on the twin's validation split
(training/calibrate.py's rule); rows f and g on their recording's validation vehicles. The
validation recordings are scored whole (every split of their load). The highD test recordings
(TEST_RECORDINGS) are refused: they are kept for the final measurement.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import pickle
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from app.core.contract import INTENTIONS  # noqa: E402
from training import yardstick  # noqa: E402
from training.calibrate import ALPHAS, log_prior_ratio  # noqa: E402
from training.data.windows import WindowConfig, WindowSet  # noqa: E402
from training.datasets import load_splits  # noqa: E402

TWIN = [
    "data/twin/sumo-i80-congested.txt",
    "data/twin/sumo-i80-transitional.txt",
    "data/twin/sumo-motorway-free.txt",
]
VALIDATION = ["../shared/data/highd/26", "../shared/data/highd/30"]
MODEL = "model_store/dual_lstm/6"
TEST_RECORDINGS = ("01", "36", "43")
"""highD recordings held out for the final test: never read here, for any choice or score."""

RULES = {"shipped": False, "fixed": True}
"""Label rule -> WindowConfig's label_from_manoeuvre_start is off (the fixed 3 s lead)."""

# Row -> (label rule it learns, feature set it sees), for the yardsticks trained on the twin.
TWIN_ROWS = {
    "a": ("shipped", "smoothed"),
    "b": ("fixed", "smoothed"),
    "c": ("fixed", "smoothed+surroundings"),
    "d": ("fixed", "causal"),
}
# Rows f and g: b's and c's yardsticks trained on real drivers (one validation recording).
CEILING_ROWS = {"f": ("fixed", "smoothed"), "g": ("fixed", "smoothed+surroundings")}
DESCRIPTIONS = {
    "a": "yardstick, labels as shipped (manoeuvre-start lead)",
    "b": "yardstick, fixed 3 s labels",
    "c": "b + surroundings at the last step",
    "d": "b with backward differences of the raw positions",
    "e": "shipped network",
    "f": "b trained on highD 26, scored on highD 30 only (in-domain ceiling)",
    "g": "c trained on highD 26, scored on highD 30 only (in-domain)",
}


def _progress(*parts) -> None:
    print(*parts, file=sys.stderr, flush=True)


def refuse_test_recordings(paths: list[str]) -> None:
    """SystemExit if a path names a highD test recording (its prefix or one of its files)."""
    for path in paths:
        name = Path(path).name
        if name.split("_")[0] in TEST_RECORDINGS or name in TEST_RECORDINGS:
            raise SystemExit(f"{path}: highD {name[:2]} is a test recording; this script never reads it")


def _all(parts: dict[str, WindowSet]) -> WindowSet:
    return WindowSet.concatenate(list(parts.values()))


def _recording_rows(windows: WindowSet, name: str) -> np.ndarray:
    """(N,) bool: windows of the recording whose path (highD: before '#direction') ends in name."""
    of_source = np.array([Path(s.split("#")[0]).name == name for s in windows.sources], dtype=bool)
    return of_source[windows.recording_index] if len(windows) else np.zeros(0, dtype=bool)


def evaluation_set(shipped, fixed, rows=None, event_rows=None) -> yardstick.EvaluationSet:
    """EvaluationSet of the same windows under both rules: shipped and fixed are
    (windows, event_windows, events) of one load each; rows / event_rows pick a subset."""
    windows, event_windows, events = shipped
    other = fixed[0]
    if not (np.array_equal(windows.x_hist, other.x_hist) and np.array_equal(windows.end_frame, other.end_frame)):
        raise RuntimeError("the two label rules cut different windows; they must differ in labels only")
    fixed_intention = other.intention
    if rows is not None:
        windows, fixed_intention = windows.subset(rows), fixed_intention[rows]
    if event_rows is not None:
        event_windows = event_windows.subset(event_rows)
    return yardstick.EvaluationSet(windows, fixed_intention, event_windows, events)


@dataclass
class TrainingData:
    """What a yardstick trains and is calibrated on, for one label rule."""

    features: dict[str, np.ndarray]  # feature set -> (N, K) summaries of train stride + event windows
    labels: np.ndarray  # (N,)
    deploy_labels: np.ndarray  # labels of the train stride windows alone: the prior to shift to
    val_features: dict[str, np.ndarray]  # feature set -> summaries of the validation stride windows
    val_labels: np.ndarray


def training_data(splits, feature_sets, train_rows=None, val_rows=None) -> TrainingData:
    """The train split's stride and event windows (optionally only train_rows / their vehicles'
    event windows) and the val split's stride windows, summarised for each feature set."""
    train, events, val = splits.windows["train"], splits.event_windows["train"], splits.windows["val"]
    if train_rows is not None:
        train, events, val = train.subset(train_rows[0]), events.subset(train_rows[1]), val.subset(val_rows)
    parts = (train, events)
    return TrainingData(
        features={fs: np.concatenate([yardstick.yardstick_inputs(w, fs) for w in parts]) for fs in feature_sets},
        labels=np.concatenate([w.intention for w in parts]),
        deploy_labels=train.intention,
        val_features={fs: yardstick.yardstick_inputs(val, fs) for fs in feature_sets},
        val_labels=val.intention,
    )


@dataclass
class Trained:
    """A fitted yardstick with its prior shift (alpha chosen on validation)."""

    model: object
    feature_set: str
    log_ratio: np.ndarray  # (3,) the full prior correction (alpha 1)
    calibration: dict  # yardstick.choose_alpha's answer
    info: dict = field(default_factory=dict)


def train(data: TrainingData, feature_set: str, seed: int, max_iter: int) -> Trained:
    """Fits the yardstick on one feature set and chooses its prior shift on the validation rows."""
    started = time.monotonic()
    model = yardstick.fit_yardstick(data.features[feature_set], data.labels, seed, max_iter)
    log_ratio = log_prior_ratio(data.labels, np.ones(len(INTENTIONS)), data.deploy_labels)
    val_p = yardstick.predict_proba(model, data.val_features[feature_set])
    calibration = yardstick.choose_alpha(val_p, log_ratio, data.val_labels)
    info = {
        "train_windows": int(data.labels.size),
        "train_per_class": np.bincount(data.labels, minlength=len(INTENTIONS)).tolist(),
        "iterations": int(model.n_iter_),
        "fit_s": round(time.monotonic() - started, 1),
    }
    return Trained(model, feature_set, log_ratio, calibration, info)


def yardstick_probabilities(trained: Trained, data: yardstick.EvaluationSet, alpha: float | None = None):
    """(stride, event) probabilities of a yardstick on an evaluation set, at its chosen alpha or
    at the alpha given."""
    alpha = trained.calibration["alpha"] if alpha is None else alpha
    out = []
    for windows in (data.windows, data.event_windows):
        p = yardstick.predict_proba(trained.model, yardstick.yardstick_inputs(windows, trained.feature_set))
        out.append(yardstick.shift_probabilities(p, alpha * trained.log_ratio))
    return tuple(out)


def network_probabilities(model_dir: str, data: yardstick.EvaluationSet) -> tuple[np.ndarray, np.ndarray, dict]:
    """(stride, event) probabilities of the shipped model as it serves, and its prior shift
    (manifest: alpha and shift chosen on its own validation split)."""
    from app.predictor import Predictor
    from training.evaluate import predict_windows

    predictor = Predictor(model_dir)
    training = predictor.manifest.training
    # A model trained before the prior shift (or not trained here at all) has none: alpha 0.
    shift = dict((training.intention if training else {}).get("prior_shift") or {"alpha": 0.0, "shift": [0.0] * 3})
    stride = predict_windows(predictor, data.windows).probabilities
    events = predict_windows(predictor, data.event_windows).probabilities
    return stride, events, shift


def network_at_alpha(probabilities: np.ndarray, shipped: dict, alpha: float) -> np.ndarray:
    """The network's probabilities with its shipped shift (alpha_0 * r, in its output bias)
    replaced by alpha * r: softmax(log p - alpha_0 r + alpha r) equals it exactly."""
    if shipped["alpha"] == 0:
        raise ValueError("the model's shift is 0: its full correction r cannot be recovered")
    r = np.asarray(shipped["shift"]) / shipped["alpha"]
    return yardstick.shift_probabilities(probabilities, (alpha - shipped["alpha"]) * r)


def _percentiles(values: np.ndarray) -> dict:
    """p10 / p50 / p90 of the finite values; events: how many; unknown: how many are inf / NaN;
    none: how many are 0 (never)."""
    finite = values[np.isfinite(values)]
    p10, p50, p90 = np.percentile(finite, [10, 50, 90]) if finite.size else (None, None, None)
    return {
        "p10": p10,
        "p50": p50,
        "p90": p90,
        "events": int(values.size),
        "unknown": int(values.size - finite.size),
        "none": int(np.sum(values == 0)),
    }


def lead_statistics(event_windows_by_split: list[WindowSet], events) -> dict:
    """Label lead (yardstick.label_lead) over the events of these event windows seen from
    yardstick.OBSERVED_FROM_S before their crossing, with how many have no change-labelled window."""
    leads = np.concatenate([yardstick.label_lead(w, events, yardstick.OBSERVED_FROM_S) for w in event_windows_by_split])
    return {**_percentiles(leads), "none_labelled": int(np.sum(leads == 0))}


def manoeuvre_leads(event_windows_by_split: list[WindowSet], events) -> dict:
    """The same events' own manoeuvre lead (labels.py rule 5), inf where no start was found."""
    ids = np.concatenate([yardstick.observed_events(w, yardstick.OBSERVED_FROM_S) for w in event_windows_by_split])
    return _percentiles(np.array([events[int(i)].lead_s for i in ids], dtype=np.float64))


def onset_statistics(event_windows: WindowSet, events) -> dict:
    """When the manoeuvre shows in the lateral speed at the window's end, by each estimator, and
    by labels.py rule 5's centred estimate (the events' lead_s), over the same observed events."""
    threshold = WindowConfig().labels.start_speed_mps
    out = {}
    for estimator in ("smoothed", "causal"):
        speed = yardstick.end_lateral_speed(event_windows, estimator)
        out[estimator] = _percentiles(
            yardstick.onset_lead(event_windows, events, speed, threshold, yardstick.OBSERVED_FROM_S)
        )
    ids = yardstick.observed_events(event_windows, yardstick.OBSERVED_FROM_S)
    out["centred"] = _percentiles(np.array([events[int(i)].lead_s for i in ids], dtype=np.float64))
    return out


CACHE_VERSION = 1
"""Bump when what twin_part keeps changes, so that old cache files are not read."""


def _cache_file(cache_dir: Path, paths: list[str], rule: str, feature_sets: list[str]) -> Path:
    """The cache file of one twin_part: named by a digest of everything it depends on (the files'
    sizes and times, the rule, the summaries' definition)."""
    key = {
        "version": CACHE_VERSION,
        "files": [(str(Path(p).resolve()), Path(p).stat().st_size, Path(p).stat().st_mtime_ns) for p in paths],
        "rule": rule,
        "feature_sets": feature_sets,
        "lags_s": yardstick.LAGS_S,
        "causal_span_steps": yardstick.CAUSAL_SPAN_STEPS,
        "observed_from_s": yardstick.OBSERVED_FROM_S,
    }
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:16]
    return cache_dir / f"twin-{rule}-{digest}.pkl"


def twin_part(paths: list[str], rule: str, feature_sets: list[str], cache_dir: Path | None = None) -> dict:
    """What the yardstick keeps of the twin under one label rule: its training data, its
    validation windows (stride, event, events), and its label-lead and onset statistics.

    The twin's windows take about 11 GB while load_splits builds them, on a machine other jobs
    share: with cache_dir, what is kept (a few hundred MB) is written there once and read back by
    later runs with the same files and definitions."""
    cache = _cache_file(cache_dir, paths, rule, feature_sets) if cache_dir else None
    if cache is not None and cache.is_file():
        _progress(f"twin ({rule} labels): from {cache}")
        with cache.open("rb") as fh:
            part = pickle.load(fh)
        part["data"] = TrainingData(**part["data"])
        return part
    started = time.monotonic()
    splits = load_splits(paths, None, WindowConfig(label_from_manoeuvre_start=not RULES[rule]), 0)
    _progress(
        f"twin ({rule} labels): { {k: len(w) for k, w in splits.windows.items()} } windows "
        f"({time.monotonic() - started:.0f} s)"
    )
    event_windows = list(splits.event_windows.values())
    part = {"labels": {("twin", rule): lead_statistics(event_windows, splits.events)}, "onset": {}}
    if rule == "shipped":
        part["labels"][("twin", "manoeuvre")] = manoeuvre_leads(event_windows, splits.events)
        part["onset"]["twin"] = onset_statistics(splits.event_windows["train"], splits.events)
    part["val"] = (splits.windows["val"], splits.event_windows["val"], splits.events)
    part["data"] = training_data(splits, feature_sets)
    del splits, event_windows
    if cache is not None:
        cache.parent.mkdir(parents=True, exist_ok=True)
        tmp = cache.with_name(f".{cache.name}.tmp")
        with tmp.open("wb") as fh:  # plain data and the project's own classes, not this script's
            pickle.dump({**part, "data": vars(part["data"])}, fh, protocol=pickle.HIGHEST_PROTOCOL)
        tmp.replace(cache)
    return part


def run(args) -> dict:
    """Every experiment; returns the results as plain data (rendered by `render`)."""
    refuse_test_recordings(list(args.twin) + list(args.validation))
    results: dict = {
        "rows": {},
        "calibration": {},
        "labels": {},
        "onset": {},
        "twin_val": {},
        "ceiling": {},
        "ceiling_calibration": {},
        "models": {},
    }
    needed = {rule: sorted({fs for r, fs in TWIN_ROWS.values() if r == rule}) for rule in RULES}

    # Validation recordings first (small): every split of their load, under both rules.
    started = time.monotonic()
    highd = {
        rule: load_splits(args.validation, None, WindowConfig(label_from_manoeuvre_start=not fixed), 0)
        for rule, fixed in RULES.items()
    }
    loaded = {rule: (_all(s.windows), _all(s.event_windows), s.events) for rule, s in highd.items()}
    validation = evaluation_set(loaded["shipped"], loaded["fixed"])
    _progress(
        f"validation: {len(validation.windows)} windows, {len(validation.events)} events "
        f"({time.monotonic() - started:.0f} s)"
    )
    for rule, s in highd.items():
        results["labels"][("validation", rule)] = lead_statistics(list(s.event_windows.values()), s.events)
    results["onset"]["validation"] = onset_statistics(validation.event_windows, validation.events)
    results["labels"][("validation", "manoeuvre")] = manoeuvre_leads(
        list(highd["shipped"].event_windows.values()), highd["shipped"].events
    )

    # The twin, one rule at a time (its windows take several GB): summaries and labels kept only.
    trained: dict[str, Trained] = {}
    twin_val: dict[str, tuple] = {}
    for rule in RULES:
        part = twin_part(args.twin, rule, needed[rule], args.cache)
        results["labels"].update(part["labels"])
        results["onset"].update(part["onset"])
        twin_val[rule] = part["val"]
        data = part["data"]
        del part
        for row, (row_rule, feature_set) in TWIN_ROWS.items():
            if row_rule == rule:
                trained[row] = train(data, feature_set, args.seed, args.max_iter)
                _progress(f"row {row}: {trained[row].info}, alpha {trained[row].calibration['alpha']}")
        del data
    twin_validation = evaluation_set(twin_val["shipped"], twin_val["fixed"])
    del twin_val

    for row, model in trained.items():
        rule, feature_set = TWIN_ROWS[row]
        results["models"][row] = {"labels": rule, "features": feature_set, **model.info, **model.calibration}
        results["rows"][row] = yardstick.score(*yardstick_probabilities(model, validation), validation)
        results["twin_val"][row] = yardstick.score(*yardstick_probabilities(model, twin_validation), twin_validation)
        results["calibration"][row] = {
            alpha: yardstick.score(*yardstick_probabilities(model, validation, alpha), validation) for alpha in ALPHAS
        }

    if args.model:
        started = time.monotonic()
        stride, events, shipped_shift = network_probabilities(args.model, validation)
        results["rows"]["e"] = yardstick.score(stride, events, validation)
        results["models"]["e"] = {"model": args.model, "alpha": shipped_shift["alpha"]}
        if shipped_shift["alpha"] > 0:  # else its full correction cannot be recovered from it
            results["calibration"]["e"] = {
                alpha: yardstick.score(
                    network_at_alpha(stride, shipped_shift, alpha),
                    network_at_alpha(events, shipped_shift, alpha),
                    validation,
                )
                for alpha in ALPHAS
            }
        twin_stride, twin_events, _ = network_probabilities(args.model, twin_validation)
        results["twin_val"]["e"] = yardstick.score(twin_stride, twin_events, twin_validation)
        _progress(f"row e: {args.model} ({time.monotonic() - started:.0f} s)")

    if args.ceiling_train and args.ceiling_eval:
        started = time.monotonic()
        held = evaluation_set(
            loaded["shipped"],
            loaded["fixed"],
            _recording_rows(validation.windows, args.ceiling_eval),
            _recording_rows(validation.event_windows, args.ceiling_eval),
        )
        for row, (rule, feature_set) in CEILING_ROWS.items():
            s = highd[rule]
            rows = (
                _recording_rows(s.windows["train"], args.ceiling_train),
                _recording_rows(s.event_windows["train"], args.ceiling_train),
            )
            data = training_data(s, [feature_set], rows, _recording_rows(s.windows["val"], args.ceiling_train))
            ceiling = train(data, feature_set, args.seed, args.max_iter)
            results["models"][row] = {
                "labels": rule,
                "features": feature_set,
                **ceiling.info,
                **ceiling.calibration,
                "trained_on": args.ceiling_train,
                "scored_on": args.ceiling_eval,
            }
            results["rows"][row] = results["ceiling"][row] = yardstick.score(
                *yardstick_probabilities(ceiling, held), held
            )
            results["ceiling_calibration"][row] = {
                alpha: yardstick.score(*yardstick_probabilities(ceiling, held, alpha), held) for alpha in ALPHAS
            }
            _progress(f"row {row}: {ceiling.info}, alpha {ceiling.calibration['alpha']}")
        # The twin-trained yardsticks and the network on the same recording, for comparison.
        for row in ("b", "c"):
            results["ceiling"][row] = yardstick.score(*yardstick_probabilities(trained[row], held), held)
        if args.model:
            e_stride, e_events, shipped_shift = network_probabilities(args.model, held)
            results["ceiling"]["e"] = yardstick.score(e_stride, e_events, held)
            if shipped_shift["alpha"] > 0:
                results["ceiling_calibration"]["e"] = {
                    alpha: yardstick.score(
                        network_at_alpha(e_stride, shipped_shift, alpha),
                        network_at_alpha(e_events, shipped_shift, alpha),
                        held,
                    )
                    for alpha in ALPHAS
                }
        _progress(f"rows {', '.join(CEILING_ROWS)}: {time.monotonic() - started:.0f} s")
    return results


def _f(value, digits: int = 3) -> str:
    return "–" if value is None else f"{value:.{digits}f}"


def _pct(value, digits: int = 1) -> str:
    return "–" if value is None else f"{100 * value:.{digits}f} %"


def _interval(bounds) -> str:
    return "–" if bounds is None or not np.isfinite(bounds[0]) else f"{bounds[0]:.1f}–{bounds[1]:.1f}"


SCORE_HEADER = (
    "| macro-F1 (shipped labels) | macro-F1 (3 s labels) | change-detection macro-F1 | "
    "recognised before crossing | median lead s (90 % interval) | p10 lead s | false alarms among keepers | "
    "recognised, seen ≥ 3.1 s ahead | median lead s, seen ≥ 3.1 s ahead |"
)
SCORE_COLUMNS = 9


def _score_cells(s: dict) -> str:
    return (
        f"| {_f(s['macro_f1_shipped'])} | {_f(s['macro_f1_fixed'])} | {_f(s['change_f1'])} | "
        f"{_pct(s['recognised'])} | {_f(s['median_s'], 1)} ({_interval(s['median_s_interval'])}) | "
        f"{_f(s['p10_s'], 1)} | {_pct(s['false_alarm_rate'], 2)} | "
        f"{_pct(s['recognised_observed'])} | {_f(s['median_s_observed'], 1)} |"
    )


def render(results: dict, command: str = "") -> str:
    """The results as markdown tables."""
    lines = []
    if command:
        lines += [f"`{command}`", ""]
    rows, models = results["rows"], results["models"]
    if rows:
        any_row = next(iter(rows.values()))
        only = f"; {', '.join(CEILING_ROWS)}: on one recording, below" if any(r in rows for r in CEILING_ROWS) else ""
        lines += [
            f"### On the validation recordings ({any_row['windows']} windows, {any_row['events']} lane changes, "
            f"{any_row['keepers']} keep windows with no crossing ahead{only})",
            "",
            "| row | what | prior shift α " + SCORE_HEADER,
            "|---|---|---" + "|---" * SCORE_COLUMNS + "|",
        ]
        for row in sorted(rows):
            lines.append(f"| {row} | {DESCRIPTIONS[row]} | {models[row]['alpha']} " + _score_cells(rows[row]))
        lines.append("")
    if "e" in rows and len(rows) > 1:
        e_times = np.asarray(rows["e"]["event_times"])
        lines += [
            "### Median lead, the network (e) minus each yardstick, on the same events: 90 % paired bootstrap "
            "interval, s",
            "",
            "| row | e minus row | 90 % interval |",
            "|---|---|---|",
        ]
        for row in sorted(r for r in rows if r not in ("e", *CEILING_ROWS)):
            times = np.asarray(rows[row]["event_times"])
            difference = lambda a, b: float(np.median(a) - np.median(b))  # noqa: E731
            lo, hi = yardstick.bootstrap_interval(difference, e_times, times)
            lines.append(f"| {row} | {difference(e_times, times):+.2f} | {lo:+.2f} to {hi:+.2f} |")
        lines.append("")
    for key, where in (
        ("calibration", "the validation recordings"),
        ("ceiling_calibration", "the ceiling's recording"),
    ):
        if not results[key]:
            continue
        lines += [
            f"### Prior shift (alpha × the full correction) on {where}; * = chosen on validation",
            "",
            "| row | α " + SCORE_HEADER,
            "|---|---" + "|---" * SCORE_COLUMNS + "|",
        ]
        for row, by_alpha in sorted(results[key].items()):
            for alpha, s in by_alpha.items():
                mark = "*" if alpha == models[row]["alpha"] else ""
                lines.append(f"| {row} | {alpha}{mark} " + _score_cells(s))
        lines.append("")
    if results["labels"]:
        lines += [
            "### Label lead: time from the first change-labelled window to the crossing, s",
            "",
            "| data | rule | p10 | p50 | p90 | events | 0 s (no window labelled) | start not found |",
            "|---|---|---|---|---|---|---|---|",
        ]
        names = {
            "shipped": "manoeuvre-start lead (shipped)",
            "fixed": "fixed 3 s",
            "manoeuvre": "(the manoeuvre's own lead, rule 5)",
        }
        for (data, rule), s in sorted(results["labels"].items()):
            lines.append(
                f"| {data} | {names[rule]} | {_f(s['p10'], 2)} | {_f(s['p50'], 2)} | {_f(s['p90'], 2)} "
                f"| {s['events']} | {s['none']} | {s['unknown'] if rule == 'manoeuvre' else '–'} |"
            )
        lines.append("")
    if results["onset"]:
        lines += [
            "### When the lateral speed towards the new lane reaches 0.2 m/s (and stays there to the crossing), "
            "s before the crossing",
            "",
            "| data | estimator | p10 | p50 | p90 | events | 0 s (not at the crossing) | start not found |",
            "|---|---|---|---|---|---|---|---|",
        ]
        names = {
            "smoothed": "Savitzky-Golay at the window's end (the networks' x_dev_dot)",
            "causal": f"backward difference over {yardstick.CAUSAL_SPAN_STEPS * 0.1:g} s",
            "centred": "centred, looking ahead (labels.py rule 5)",
        }
        for data, by_estimator in sorted(results["onset"].items()):
            for estimator, s in by_estimator.items():
                lines.append(
                    f"| {data} | {names[estimator]} | {_f(s['p10'], 2)} | {_f(s['p50'], 2)} | {_f(s['p90'], 2)} "
                    f"| {s['events']} | {s['none']} | {s['unknown'] if estimator == 'centred' else '–'} |"
                )
        lines.append("")
    if results["twin_val"]:
        any_row = next(iter(results["twin_val"].values()))
        lines += [
            f"### On the twin's validation vehicles ({any_row['windows']} windows, {any_row['events']} lane changes)",
            "",
            "| row | what " + SCORE_HEADER,
            "|---|---" + "|---" * SCORE_COLUMNS + "|",
        ]
        for row, s in sorted(results["twin_val"].items()):
            lines.append(f"| {row} | {DESCRIPTIONS[row]} " + _score_cells(s))
        lines.append("")
    if results["ceiling"]:
        f_info = models["f"]
        any_row = next(iter(results["ceiling"].values()))
        lines += [
            f"### On highD {f_info['scored_on']} alone ({any_row['windows']} windows, {any_row['events']} lane "
            f"changes); f and g trained on highD {f_info['trained_on']}'s training vehicles (in-domain)",
            "",
            "| row | what " + SCORE_HEADER,
            "|---|---" + "|---" * SCORE_COLUMNS + "|",
        ]
        for row, s in sorted(results["ceiling"].items()):
            lines.append(f"| {row} | {DESCRIPTIONS[row]} " + _score_cells(s))
        lines.append("")
    if models:
        lines += [
            "### The yardsticks",
            "",
            "| row | labels | inputs | training windows (keep / left / right) | boosting iterations | fit s | "
            "val macro-F1 per α |",
            "|---|---|---|---|---|---|---|",
        ]
        for row, m in sorted(models.items()):
            if "features" not in m:
                continue
            per_alpha = ", ".join(f"{a}: {v:.3f}" for a, v in m["val_macro_f1"].items())
            counts = " / ".join(str(c) for c in m["train_per_class"])
            lines.append(
                f"| {row} | {m['labels']} | {m['features']} | {counts} | {m['iterations']} | "
                f"{m['fit_s']} | {per_alpha} |"
            )
        lines.append("")
    return "\n".join(lines)


def _jsonable(results: dict) -> dict:
    out = dict(results)
    out["labels"] = {f"{d}/{r}": v for (d, r), v in results["labels"].items()}
    for key in ("calibration", "ceiling_calibration"):
        out[key] = {row: {str(a): s for a, s in v.items()} for row, v in results[key].items()}
    return json.loads(json.dumps(out, default=float))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--twin", nargs="+", default=TWIN, help="simulated recordings to train on (their train split)")
    p.add_argument("--validation", nargs="+", default=VALIDATION, help="real recordings to score on (every window)")
    p.add_argument("--model", default=MODEL, help="the shipped model for row e ('' to skip it)")
    p.add_argument("--ceiling-train", default="26", help="validation recording rows f, g train on ('' to skip)")
    p.add_argument("--ceiling-eval", default="30", help="validation recording rows f, g are scored on")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-iter", type=int, default=500, help="boosting iterations at most (early-stopped)")
    p.add_argument("--cache", type=Path, help="keep what is needed of the twin's windows here between runs")
    p.add_argument("--out", type=Path, help="also write the tables to this markdown file")
    p.add_argument("--json", type=Path, help="also write every number to this JSON file")
    args = p.parse_args(argv)
    command = "python scripts/intention_yardstick.py " + " ".join(sys.argv[1:] if argv is None else argv)
    results = run(args)
    text = render(results, command.strip())
    print(text)
    if args.out:
        args.out.write_text(text + "\n")
    if args.json:
        args.json.write_text(json.dumps(_jsonable(results), indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
