"""The evaluation report's figures; each function writes one PNG and returns its path.

matplotlib runs on the Agg backend (files only, no display), selected before pyplot is imported
so that evaluation works on headless machines and in CI.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import matplotlib
import numpy as np

from app.core.contract import DT_S, INTENTIONS
from training.metrics import HORIZONS_S, RECOGNITION_THRESHOLD

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402  (the backend must be chosen before pyplot loads)

DPI = 120


def _save(fig: plt.Figure, path: str | Path) -> Path:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=DPI)
    # Close explicitly: pyplot keeps every figure alive otherwise, and evaluation makes several.
    plt.close(fig)
    return path


def plot_rmse(metrics_by_method: Mapping[str, Mapping], path: str | Path) -> Path:
    """RMSE (m) against horizon (1..5 s), longitudinal and lateral panels, one line per method.

    metrics_by_method: {method name: a dict with "rmse_lon_m" and "rmse_lat_m", lists of
    len(HORIZONS_S) floats, as from training.metrics.rmse_per_horizon}. Returns path.
    """
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True)
    for ax, key, title in zip(axes, ("rmse_lon_m", "rmse_lat_m"), ("longitudinal (y)", "lateral (x)"), strict=True):
        for method, metrics in metrics_by_method.items():
            ax.plot(HORIZONS_S, metrics[key], marker="o", label=method)
        ax.set_title(f"RMSE, {title}")
        ax.set_xlabel("prediction horizon (s)")
        ax.set_ylabel("RMSE (m)")
        ax.set_xticks(HORIZONS_S)
        ax.set_ylim(bottom=0)
        ax.grid(alpha=0.3)
    axes[0].legend()
    fig.tight_layout()
    return _save(fig, path)


def _median_curve(events: Sequence[Mapping]) -> tuple[np.ndarray, np.ndarray]:
    """Median probability over events at each time to crossing, on the DT_S grid.

    Events are sampled every DT_S but need not share their first or last sample: the times are
    snapped to the grid and the median at each grid time is over the events sampled there.
    """
    times = [np.asarray(e["time_before_crossing_s"], dtype=np.float64) for e in events]
    steps = [np.rint(t / DT_S).astype(int) for t in times]
    grid = np.unique(np.concatenate(steps))
    table = np.full((len(events), grid.size), np.nan)
    for row, (s, e) in enumerate(zip(steps, events, strict=True)):
        table[row, np.searchsorted(grid, s)] = np.asarray(e["probability"], dtype=np.float64)
    return -grid * DT_S, np.nanmedian(table, axis=0)


def plot_intention_vs_time(events: Sequence[Mapping], path: str | Path) -> Path:
    """The paper's Fig. 6: probability of the correct intention against time to the crossing.

    events: dicts {"direction": "left" | "right", "time_before_crossing_s": (K,) s >= 0,
    "probability": (K,) probability of that direction}. One panel per direction, a thin line
    per event, the median in bold, the 0.5 recognition threshold dashed; the horizontal axis is
    the time relative to the crossing, -5 .. 0 s. Returns path.
    """
    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, direction in zip(axes, ("left", "right"), strict=True):
        chosen = [e for e in events if e["direction"] == direction]
        for e in chosen:
            t = -np.asarray(e["time_before_crossing_s"], dtype=np.float64)
            ax.plot(t, e["probability"], color="tab:blue", lw=0.6, alpha=0.3)
        if chosen:
            t, median = _median_curve(chosen)
            ax.plot(t, median, color="black", lw=2, label="median")
        else:
            ax.text(0.5, 0.5, "no events", ha="center", va="center", transform=ax.transAxes)
        ax.axhline(RECOGNITION_THRESHOLD, color="tab:red", ls="--", lw=1, label="threshold 0.5")
        ax.set_title(f"{direction} lane changes ({len(chosen)} event{'' if len(chosen) == 1 else 's'})")
        ax.set_xlabel("time to lane-marking crossing (s)")
        ax.set_xlim(-5, 0)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("probability of the correct intention")
    axes[0].legend(loc="upper left")
    fig.tight_layout()
    return _save(fig, path)


MODE_COLOURS = {"keep": "tab:blue", "left": "tab:orange", "right": "tab:purple"}


def plot_examples(examples: Sequence[Mapping], path: str | Path) -> Path:
    """The paper's Fig. 5: example windows with history, true future and the predicted modes.

    examples: dicts {"x_hist", "y_hist": (T,) m, "x_fut", "y_fut": (H,) m, "mode_x", "mode_y":
    (3, H) m in INTENTIONS order, "probabilities": (3,), "markings": (M,) m, "title": str}.
    One row per example. The longitudinal position y runs along the horizontal axis and the
    lateral x vertically, with x growing downwards: a road seen from above with traffic moving
    to the right, so the driver's left is up. (With x horizontal, 5 s of highway travel,
    over 100 m, against a few metres of lateral motion would make a strip too thin to read.)
    The most probable mode is drawn thickest; each mode's probability is in the legend. Returns
    path.
    """
    fig, axes = plt.subplots(len(examples), 1, figsize=(10, 2.6 * len(examples)), squeeze=False)
    for ax, ex in zip(axes[:, 0], examples, strict=True):
        probabilities = np.asarray(ex["probabilities"], dtype=np.float64)
        best = int(np.argmax(probabilities))
        for marking in np.asarray(ex["markings"], dtype=np.float64):
            ax.axhline(marking, color="grey", ls="--", lw=0.8)
        ax.plot(ex["y_hist"], ex["x_hist"], color="black", lw=1.5, label="history")
        ax.plot(ex["y_fut"], ex["x_fut"], color="tab:green", lw=2.5, alpha=0.7, label="true future")
        for i, name in enumerate(INTENTIONS):
            ax.plot(
                ex["mode_y"][i],
                ex["mode_x"][i],
                color=MODE_COLOURS.get(name),
                lw=2.0 if i == best else 1.0,
                ls="-" if i == best else ":",
                label=f"{name} (p={probabilities[i]:.2f})",
            )
        # Frame the vehicle's motion with a margin of about a lane, not the whole road: the
        # markings that fall inside still show which lanes it moves between.
        xs = np.concatenate([np.ravel(ex[k]) for k in ("x_hist", "x_fut", "mode_x")]).astype(np.float64)
        ax.set_ylim(xs.max() + 2.5, xs.min() - 2.5)  # inverted: x grows to the right of travel
        ax.set_title(ex.get("title", ""))
        ax.set_xlabel("longitudinal position y (m)")
        ax.set_ylabel("lateral x (m)")
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="small")
    fig.tight_layout()
    return _save(fig, path)


def plot_reliability(spread: Mapping, path: str | Path) -> Path:
    """Reliability of the spreads: the observed share of true positions inside the central
    interval of each nominal mass, against that mass, per axis; one line per horizon (1..5 s),
    solid for the most probable mode's Gaussian, dashed for the mixture of all modes. The
    diagonal is perfect calibration; below it the spreads are too narrow.

    spread: the "spread" part of metrics.json (training.spread_metrics.spread_report). Returns path.
    """
    reliability = spread["reliability"]
    levels = reliability["levels"]
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.5), sharey=True)
    colours = plt.cm.viridis(np.linspace(0.0, 0.9, len(HORIZONS_S)))
    for ax, axis, title in zip(axes, ("y", "x"), ("longitudinal (y)", "lateral (x)"), strict=True):
        ax.plot([0, 1], [0, 1], color="0.6", linewidth=1)
        for h, (horizon, colour) in enumerate(zip(HORIZONS_S, colours, strict=True)):
            best = [row[h] for row in reliability["best_mode"][axis]]
            mixture = [row[h] for row in reliability["mixture"][axis]]
            ax.plot(levels, best, color=colour, marker="o", markersize=3, label=f"{horizon} s, most probable mode")
            ax.plot(levels, mixture, color=colour, linestyle="--", label=f"{horizon} s, mixture")
        for mass in (0.683, 0.954):
            ax.axvline(mass, color="0.85", linewidth=1, zorder=0)
        ax.set_title(f"Reliability, {title}")
        ax.set_xlabel("nominal share inside the central interval")
        ax.set_xlim(0, 1)
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
    axes[0].set_ylabel("observed share")
    axes[1].legend(fontsize=7, loc="lower right")
    fig.tight_layout()
    return _save(fig, path)
