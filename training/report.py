"""report.md: the evaluation in words and tables, with the goals marked as met or missed."""

from __future__ import annotations

from pathlib import Path

BASELINE = "constant_velocity"


def _ratio_to_cv(m: dict, key: str) -> float:
    return m["model"][key][4] / m[BASELINE][key][4]


def _worst_ratio_to_ablation(m: dict) -> float:
    pairs = zip(m["model"]["rmse_m"], m["no_intention"]["rmse_m"], strict=True)
    return max(model / ablation for model, ablation in pairs)


GOALS = (
    # (what the issue asks, the measured value, whether it is met)
    ("combined RMSE at 5 s / constant velocity <= 0.65", lambda m: _ratio_to_cv(m, "rmse_m"), lambda v: v <= 0.65),
    ("longitudinal RMSE at 5 s / constant velocity <= 0.65",
     lambda m: _ratio_to_cv(m, "rmse_lon_m"), lambda v: v <= 0.65),
    ("lateral RMSE at 5 s / constant velocity <= 0.5", lambda m: _ratio_to_cv(m, "rmse_lat_m"), lambda v: v <= 0.5),
    ("worst model / no-intention RMSE over 1..5 s < 1", _worst_ratio_to_ablation, lambda v: v < 1.0),
    ("intention macro-F1 >= 0.90", lambda m: m["intention"]["macro_f1"], lambda v: v >= 0.90),
    ("lane changes recognised before the crossing >= 0.95",
     lambda m: m["anticipation"]["recognised_before_crossing"], lambda v: v >= 0.95),
    ("median anticipation >= 2 s", lambda m: m["anticipation"]["median_s"], lambda v: v >= 2.0),
)  # fmt: skip


def _row(values: list[float]) -> str:
    return " | ".join(f"{v:.2f}" for v in values)


def render(metrics: dict, manifest: dict, plots: dict[str, str], command: str) -> str:
    """The report as markdown; plots maps a caption to a PNG file name beside the report."""
    methods = [
        k
        for k in ("model", "no_intention", "constant_velocity", "constant_acceleration", "kalman")
        if k in metrics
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
        lines.append(
            f"| {name} | {row['precision']:.3f} | {row['recall']:.3f} | {row['f1']:.3f} | {row['support']} |"
        )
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
