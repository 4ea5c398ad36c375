"""report.md: the evaluation in words and tables, with the goals marked as met or missed."""

from __future__ import annotations

from pathlib import Path

BASELINE = "constant_velocity"


def _ratio_to_cv(m: dict, key: str, horizon: int = 4) -> float:
    return m["model"][key][horizon] / m[BASELINE][key][horizon]


def _lane_change(m: dict) -> dict:
    return m["lane_change_windows"]


def _worst_lc_lat_ratio(m: dict, other: str, first_horizon: int = 0) -> float:
    lc = _lane_change(m)
    pairs = zip(lc["model"]["rmse_lat_m"][first_horizon:], lc[other]["rmse_lat_m"][first_horizon:], strict=True)
    return max(model / base for model, base in pairs)


GOALS = (
    # (what is asked of a shipped model, the measured value, whether it is met)
    ("all windows: combined RMSE at 5 s / constant velocity <= 0.85",
     lambda m: _ratio_to_cv(m, "rmse_m"), lambda v: v <= 0.85),
    ("all windows: lateral RMSE at 5 s / constant velocity <= 0.7",
     lambda m: _ratio_to_cv(m, "rmse_lat_m"), lambda v: v <= 0.7),
    ("all windows: lateral RMSE at 1 s / constant velocity <= 1",
     lambda m: _ratio_to_cv(m, "rmse_lat_m", 0), lambda v: v <= 1.0),
    ("lane-change windows: worst lateral RMSE / constant velocity over 1..5 s < 1",
     lambda m: _worst_lc_lat_ratio(m, BASELINE), lambda v: v < 1.0),
    ("lane-change windows: lateral RMSE at 5 s / constant velocity <= 0.7",
     lambda m: _lane_change(m)["model"]["rmse_lat_m"][4] / _lane_change(m)[BASELINE]["rmse_lat_m"][4],
     lambda v: v <= 0.7),
    ("lane-change windows: worst lateral RMSE / no-intention over 2..5 s < 1",
     lambda m: _worst_lc_lat_ratio(m, "no_intention", 1), lambda v: v < 1.0),
    ("change within 3 s or not: macro-F1 >= 0.85", lambda m: m["change_detection"]["macro_f1"], lambda v: v >= 0.85),
    ("lane changes recognised before the crossing >= 0.90",
     lambda m: m["anticipation"]["recognised_before_crossing"], lambda v: v >= 0.90),
    ("median anticipation >= 2 s", lambda m: m["anticipation"]["median_s"], lambda v: v >= 2.0),
)  # fmt: skip


def _row(values: list[float]) -> str:
    return " | ".join(f"{v:.2f}" for v in values)


def render(metrics: dict, manifest: dict, plots: dict[str, str], command: str) -> str:
    """The report as markdown; plots maps a caption to a PNG file name beside the report."""
    methods = [
        k for k in ("model", "no_intention", "constant_velocity", "constant_acceleration", "kalman") if k in metrics
    ]
    trained_on = manifest.get("trained_on", {})
    lines = [
        f"# Evaluation of {manifest.get('name')}/{manifest.get('version')}",
        "",
        f"Made by: `{command}`",
        "",
        f"**Trained on:** {trained_on.get('description', 'unknown')}",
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
    for text, measure, is_met in GOALS:
        try:
            value = float(measure(metrics))
        except (KeyError, IndexError, ZeroDivisionError, TypeError):
            lines.append(f"| {text} | not measured | **no** |")
            continue
        lines.append(f"| {text} | {value:.3f} | {'yes' if is_met(value) else '**no**'} |")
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
    for caption, file_name in plots.items():
        lines += ["", f"## {caption}", "", f"![{caption}]({file_name})"]
    return "\n".join(lines) + "\n"


def write_report(path: Path, text: str) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(text)
    tmp.replace(path)
