"""report.md: the evaluation in words and tables, with the goals marked as met or missed."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from app.core.manifest import Manifest
from training.spread_metrics import SIGMA_MASS

BASELINE = "constant_velocity"


def _ratio_to_cv(m: dict, key: str, horizon: int = 4) -> float:
    return m["model"][key][horizon] / m[BASELINE][key][horizon]


def _lane_change(m: dict) -> dict:
    return m["lane_change_windows"]


def _worst_lc_lat_ratio(m: dict, other: str, first_horizon: int = 0) -> float:
    lc = _lane_change(m)
    pairs = zip(lc["model"]["rmse_lat_m"][first_horizon:], lc[other]["rmse_lat_m"][first_horizon:], strict=True)
    return max(model / base for model, base in pairs)


@dataclass(frozen=True)
class Goal:
    """A goal of a shipped model: what is measured, compared with a threshold. Its label is
    printed from the same values that decide it, so the two cannot disagree."""

    what: str
    measure: Callable[[dict], float]
    comparison: str  # one of COMPARISONS
    threshold: float

    def met(self, value: float) -> bool:
        return COMPARISONS[self.comparison](value, self.threshold)

    @property
    def label(self) -> str:
        return f"{self.what} {self.comparison} {self.threshold:g}"


COMPARISONS: dict[str, Callable[[float, float], bool]] = {
    "<": lambda v, t: v < t,
    ">": lambda v, t: v > t,
    "<=": lambda v, t: v <= t,
    ">=": lambda v, t: v >= t,
}

GOALS = (
    Goal("all windows: combined RMSE at 5 s / constant velocity", lambda m: _ratio_to_cv(m, "rmse_m"), "<=", 0.8),
    Goal("all windows: lateral RMSE at 5 s / constant velocity", lambda m: _ratio_to_cv(m, "rmse_lat_m"), "<=", 0.7),
    Goal("all windows: lateral RMSE at 1 s / constant velocity", lambda m: _ratio_to_cv(m, "rmse_lat_m", 0), "<=", 1.0),
    Goal(
        "lane-change windows: worst lateral RMSE / constant velocity over 1..5 s",
        lambda m: _worst_lc_lat_ratio(m, BASELINE),
        "<",
        1.0,
    ),
    Goal(
        "lane-change windows: lateral RMSE at 5 s / constant velocity",
        lambda m: _lane_change(m)["model"]["rmse_lat_m"][4] / _lane_change(m)[BASELINE]["rmse_lat_m"][4],
        "<=",
        0.8,
    ),
    Goal(
        "lane-change windows: worst lateral RMSE / no-intention over 2..5 s",
        lambda m: _worst_lc_lat_ratio(m, "no_intention", 1),
        "<",
        1.0,
    ),
    Goal("change within 3 s or not: macro-F1", lambda m: m["change_detection"]["macro_f1"], ">=", 0.90),
    Goal(
        "lane changes recognised before the crossing",
        lambda m: m["anticipation"]["recognised_before_crossing"],
        ">=",
        0.90,
    ),
    Goal("median anticipation (s)", lambda m: m["anticipation"]["median_s"], ">=", 2.5),
    # Issue 26: beside Autoware's map-based prediction
    Goal(
        "lane-change windows: worst lateral RMSE / Autoware map-based over 1..5 s",
        lambda m: _worst_lc_lat_ratio(m, "map_based"),
        "<",
        1.0,
    ),
    Goal(
        "lane changes recognised before the crossing, minus Autoware map-based's",
        lambda m: (
            m["anticipation"]["recognised_before_crossing"]
            - m["map_based_intention"]["anticipation"]["recognised_before_crossing"]
        ),
        ">",
        0.0,
    ),
    # Issue 24, short histories: measured on the same windows with their histories cut short
    Goal(
        "2 s of history: combined RMSE at 5 s / with 5 s of history",
        lambda m: _by_history(m, "2s")["model"]["rmse_m"][4] / _by_history(m, "5s")["model"]["rmse_m"][4],
        "<=",
        1.1,
    ),
    Goal(
        "2 s of history: lane changes recognised before the crossing",
        lambda m: _by_history(m, "2s")["anticipation"]["recognised_before_crossing"],
        ">=",
        0.8,
    ),
    Goal(
        "1 s of history: combined RMSE at 5 s / constant velocity on the same history",
        lambda m: _by_history(m, "1s")["model"]["rmse_m"][4] / _by_history(m, "1s")[BASELINE]["rmse_m"][4],
        "<",
        1.0,
    ),
)


def _by_history(m: dict, length: str) -> dict:
    return m["by_history_length"][length]


def _row(values: list[float]) -> str:
    return " | ".join(f"{v:.2f}" for v in values)


COVERAGE_TOLERANCE = 0.05
"""Calibration goal: the share inside 1 and 2 sigma within 5 points of 68.3 % and 95.4 %."""


def _worst_coverage_miss(spread: dict, reading: str) -> float:
    """Largest |observed - nominal| share over axes, k = 1, 2 and horizons, for one reading."""
    coverage = spread["coverage"][reading]
    return max(abs(v - SIGMA_MASS[k]) for axis in ("x", "y") for k in (1, 2) for v in coverage[f"{axis}_{k}sigma"])


def _distribution_lines(distribution: dict) -> list[str]:
    """How to read the answers' sigma_x, sigma_y: a Gaussian's standard deviation or a t's scale."""
    if distribution["name"] != "student_t":
        return [
            "Distribution: per mode, step and axis a Gaussian; sigma_x, sigma_y are its standard deviations, "
            "so its 68.3 % and 95.4 % central intervals are +-1 and +-2 sigma.",
        ]
    lines = [
        "Distribution: per mode, step and axis a Student-t with nu degrees of freedom (the manifest's "
        "`spread.calibration.dof_x`, `dof_y`, per step); sigma_x, sigma_y are its scale, not its standard "
        "deviation (that is sigma * sqrt(nu / (nu - 2)), for nu > 2). Its 68.3 % and 95.4 % central "
        "intervals, the ones the coverage below is of, are +-w sigma:",
        "",
        "| axis | | 1 s | 2 s | 3 s | 4 s | 5 s |",
        "|---|---|---|---|---|---|---|",
    ]
    for axis, name in (("y", "longitudinal"), ("x", "lateral")):
        lines.append(f"| {name} | nu | {_row(distribution['dof'][axis])} |")
        for k, mass in SIGMA_MASS.items():
            lines.append(
                f"| {name} | w, {100 * mass:.1f} % | {_row(distribution['half_width_sigma'][axis][f'{k}sigma'])} |"
            )
    return lines


def _spread_lines(spread: dict) -> list[str]:
    """The spreads' section: how to read sigma, NLL against constant velocity, coverage, the
    calibration goals."""
    nll = spread["nll"]
    # Reports from before the distribution was recorded are Gaussian.
    distribution = spread.get("distribution", {"name": "gaussian"})
    student_t = distribution["name"] == "student_t"
    below = all(m < c for m, c in zip(nll["model_mixture"], nll["constant_velocity"], strict=True))
    components = "Student-t's" if student_t else "Gaussians"
    lines = [
        "",
        "## How sure: the spreads",
        "",
        *_distribution_lines(distribution),
        "",
        f"NLL: the mean -log of the 2-D density (m^-2) of the true position, for the model's mixture of its "
        f"modes (weights: the intention probabilities; each mode the product of its two axes' {components}) "
        "and for constant velocity with a Gaussian fitted per horizon on the training vehicles. Lower is better.",
        "",
        "| | 1 s | 2 s | 3 s | 4 s | 5 s |",
        "|---|---|---|---|---|---|",
        f"| model mixture | {_row(nll['model_mixture'])} |",
        f"| constant velocity | {_row(nll['constant_velocity'])} |",
        "",
        f"Mixture NLL below constant velocity's at every horizon: {'yes' if below else '**no**'}.",
        "",
        (
            "Coverage: the share of true positions inside the 68.3 % and 95.4 % central intervals of the most "
            "probable mode's Student-t (per axis, +-w sigma above), and inside the mixture's central intervals of "
            "the same mass. Nominal: 0.68 and 0.95."
            if student_t
            else "Coverage: the share of true positions within 1 and 2 sigma of the most probable mode (per axis), "
            "and inside the mixture's central intervals of the same mass (68.3 %, 95.4 %)."
        ),
        "",
        "| reading | axis | interval | 1 s | 2 s | 3 s | 4 s | 5 s |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for reading in ("best_mode", "mixture"):
        for axis, name in (("y", "longitudinal"), ("x", "lateral")):
            for k, mass in SIGMA_MASS.items():
                values = spread["coverage"][reading][f"{axis}_{k}sigma"]
                interval = f"{100 * mass:.1f} %" if student_t else f"{k} sigma"
                lines.append(f"| {reading.replace('_', ' ')} | {name} | {interval} | {_row(values)} |")
    lines.append("")
    for reading in ("best_mode", "mixture"):
        miss = _worst_coverage_miss(spread, reading)
        met = "yes" if miss <= COVERAGE_TOLERANCE else "**no**"
        lines.append(
            f"- Calibration goal, {reading.replace('_', ' ')} (every share within 5 points): worst miss "
            f"{100 * miss:.1f} points, met: {met}."
        )
    lc = spread.get("lane_change_windows")
    if lc:
        lines += [
            "",
            "On the lane-change windows alone: NLL (model mixture / constant velocity) "
            + ", ".join(
                f"{h} s {m:.2f} / {c:.2f}"
                for h, m, c in zip(
                    (1, 2, 3, 4, 5), lc["nll"]["model_mixture"], lc["nll"]["constant_velocity"], strict=True
                )
            )
            + f"; mixture coverage worst miss {100 * _worst_coverage_miss(lc, 'mixture'):.1f} points, "
            f"most probable mode's {100 * _worst_coverage_miss(lc, 'best_mode'):.1f}.",
        ]
    median = spread["sigma_median_m"]
    lines += [
        "",
        f"Median sigma{' (the t scale)' if student_t else ''} of the most probable mode: longitudinal "
        f"{_row(median['y'])} m, lateral {_row(median['x'])} m (1..5 s).",
    ]
    return lines


def _modes_line(modes: dict) -> str:
    return (
        f"Over the {modes['modes']} modes: minADE {modes['min_ade_m']:.2f} m, minFDE {modes['min_fde_m']:.2f} m; "
        f"the most probable mode's ADE {modes['best_mode_ade_m']:.2f} m, FDE {modes['best_mode_fde_m']:.2f} m."
    )


def render(metrics: dict, manifest: Manifest, plots: dict[str, str], command: str) -> str:
    """The report as markdown; plots maps a caption to a PNG file name beside the report."""
    methods = [
        k
        for k in (
            "model",
            "model_lone",
            "no_intention",
            "constant_velocity",
            "constant_acceleration",
            "kalman",
            "map_based",
        )
        if k in metrics
    ]
    lines = [
        f"# Evaluation of {manifest.name}/{manifest.version}",
        "",
        f"Made by: `{command}`",
        "",
        f"**Trained on:** {manifest.trained_on.description}",
        f"**Evaluated on:** {metrics.get('evaluated_on', 'held-out vehicles of the data given')}",
        "",
        f"Windows: {metrics['counts']['windows']} ({metrics['counts']['windows_per_class']}); "
        f"lane-change events: {metrics['counts']['events']} "
        f"({metrics['counts']['events_left']} left, {metrics['counts']['events_right']} right).",
        "",
        "## Goals",
        "",
        "| goal | measured | met |",
        "|---|---|---|",
    ]
    for goal in GOALS:
        try:
            value = float(goal.measure(metrics))
        except (KeyError, IndexError, ZeroDivisionError, TypeError):
            lines.append(f"| {goal.label} | not measured | **no** |")
            continue
        lines.append(f"| {goal.label} | {value:.3f} | {'yes' if goal.met(value) else '**no**'} |")
    for key, title in (
        ("rmse_lon_m", "Longitudinal"),
        ("rmse_lat_m", "Lateral"),
        ("rmse_m", "Combined (Euclidean)"),
    ):
        lines += [
            "",
            f"## {title} RMSE (m)",
            "",
            "| method | 1 s | 2 s | 3 s | 4 s | 5 s | 5 s / CV |",
            "|---|---|---|---|---|---|---|",
        ]
        for name in methods:
            values = metrics[name][key]
            ratio = values[4] / metrics[BASELINE][key][4] if metrics[BASELINE][key][4] > 0 else float("nan")
            lines.append(f"| {name} | {_row(values)} | {ratio:.2f} |")
    lc = metrics.get("lane_change_windows", {})
    if lc.get("windows"):
        lines += [
            "",
            f"## Lane-change windows: RMSE (m) on the {lc['windows']} windows whose 5 s future crosses a marking",
            "",
            "On all windows the ones that keep their lane dominate; these are where the intention matters.",
            "",
            "| method | lateral 1 s | 2 s | 3 s | 4 s | 5 s | combined 1 s | 2 s | 3 s | 4 s | 5 s |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name in methods:
            if name in lc:
                lines.append(f"| {name} | {_row(lc[name]['rmse_lat_m'])} | {_row(lc[name]['rmse_m'])} |")
    if "spread" in metrics:
        lines += _spread_lines(metrics["spread"])
    if "modes" in metrics:
        lines += ["", _modes_line(metrics["modes"])]
    change = metrics.get("change_detection")
    if change:
        per = change["per_class"]["change"]
        lines += [
            "",
            f"## Lane change within {change['within_s']:g} s or not",
            "",
            f"A window counts as a change when its future crosses a marking within {change['within_s']:g} s, and "
            "as recognised when the most probable intention is not keep: macro-F1 "
            f"{change['macro_f1']:.3f}, change precision {per['precision']:.3f}, recall {per['recall']:.3f} "
            f"({per['support']} changing windows).",
        ]
    intention = metrics["intention"]
    lines += [
        "",
        "## Intention",
        "",
        f"Accuracy {intention['accuracy']:.3f}, macro-F1 {intention['macro_f1']:.3f}.",
        "",
        "| class | precision | recall | F1 | support |",
        "|---|---|---|---|---|",
    ]
    for name, row in intention["per_class"].items():
        lines.append(f"| {name} | {row['precision']:.3f} | {row['recall']:.3f} | {row['f1']:.3f} | {row['support']} |")
    lines += ["", "Confusion matrix (rows true, columns predicted; keep, left, right):", ""]
    lines += ["    " + " ".join(f"{v:7d}" for v in row) for row in intention["confusion_matrix"]]
    if "recall_by_time_to_crossing" in intention:  # reports from before these were measured lack them
        lines += [
            "",
            "Recall of the lane-change windows by how long before the crossing they end:",
            "",
            "| time to crossing (s) | windows | recall |",
            "|---|---|---|",
        ]
        for b in intention["recall_by_time_to_crossing"]:
            lines.append(f"| {b['from_s']:.1f} to {b['to_s']:.1f} | {b['windows']} | {b['recall']:.2f} |")
        f = intention["false_alarms"]
        lines += [
            "",
            f"False alarms: {f['predicted_change']} of {f['keep_windows']} keep windows predicted as a change; "
            f"{f['before_a_crossing']} before a crossing that does come within 5 s (early), "
            f"{f['no_crossing_ahead']} with no crossing ahead (an abandoned manoeuvre or a drift within the lane).",
        ]
    a = metrics["anticipation"]
    lines += [
        "",
        "## Lane-change anticipation",
        "",
        f"Over {a['events']} events: recognised before the crossing {100 * a['recognised_before_crossing']:.1f} %, "
        f"median {a['median_s']:.2f} s before it, 10th percentile {a['p10_s']:.2f} s "
        "(time at which P(correct intention) first exceeds 0.5 and stays above it until the crossing).",
    ]
    lone = metrics.get("lone_track")
    if lone:
        la = lone["anticipation"]
        lines += [
            "",
            "## The same model as a lone track",
            "",
            "Every window again with its surroundings unknown, as a single-track request without context gets it"
            + (
                f", answered by the model's lone networks (`{manifest.lone_networks}/`)"
                if manifest.lone_networks
                else ""
            )
            + " (`model_lone` in the RMSE tables; a stream frame is observed, so a vehicle alone in one is not "
            "lone): change within "
            f"{lone['change_detection']['within_s']:g} s macro-F1 {lone['change_detection']['macro_f1']:.3f}, "
            f"intention macro-F1 {lone['intention_macro_f1']:.3f}; changes recognised before the crossing "
            f"{100 * la['recognised_before_crossing']:.1f} %, median {la['median_s']:.2f} s before it.",
        ]
    mb = metrics.get("map_based_intention")
    if mb:
        ma = mb["anticipation"]
        lines += [
            "",
            "## Autoware's map-based prediction",
            "",
            "`map_based` in the tables: Autoware's own predictor re-implemented on this road frame with its "
            "default parameters (training/map_based.py: time to change lane over the last second, lane-following "
            f"paths). Its intention: change within {mb['change_detection']['within_s']:g} s macro-F1 "
            f"{mb['change_detection']['macro_f1']:.3f}, intention macro-F1 {mb['intention_macro_f1']:.3f}; "
            f"changes recognised before the crossing {100 * ma['recognised_before_crossing']:.1f} %, median "
            f"{ma['median_s']:.2f} s before it.",
        ]
    lines += _history_lines(metrics.get("by_history_length") or {})
    for caption, file_name in plots.items():
        lines += ["", f"## {caption}", "", f"![{caption}]({file_name})"]
    return "\n".join(lines) + "\n"


def _history_lines(by_length: dict) -> list[str]:
    """The table of errors and intention by history length (evaluate.by_history_length)."""
    if not by_length:
        return []
    lines = [
        "",
        "## By history length",
        "",
        "The same windows, each history cut to its last 1, 2, 3 or 5 s (constant velocity from the same cut "
        "history). RMSE at 5 s in m; recognised: lane changes recognised before the crossing.",
        "",
        "| history | combined | CV combined | lateral | CV lateral | lane-change lateral | CV | change macro-F1 "
        "| intention macro-F1 | recognised | median (s) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for length, m in by_length.items():
        lc = m.get("lane_change_windows") or {}
        lc_model = lc["model"]["rmse_lat_m"][4] if lc else float("nan")
        lc_cv = lc[BASELINE]["rmse_lat_m"][4] if lc else float("nan")
        a = m["anticipation"]
        lines.append(
            f"| {length} | {m['model']['rmse_m'][4]:.2f} | {m[BASELINE]['rmse_m'][4]:.2f} | "
            f"{m['model']['rmse_lat_m'][4]:.3f} | {m[BASELINE]['rmse_lat_m'][4]:.3f} | {lc_model:.3f} | {lc_cv:.3f} | "
            f"{m['change_detection']['macro_f1']:.3f} | {m['intention_macro_f1']:.3f} | "
            f"{100 * a['recognised_before_crossing']:.1f} % | {a['median_s']:.2f} |"
        )
    return lines


def write_report(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
