"""`trajpred compare`: driving statistics of one set of recordings, or of two side by side.

Reads --data (and --against) through training.data.sources.read_recordings, computes
training.data.driving_stats for each set and prints them as one table, one column per set and,
for two sets, the ratio data / against. With --out it writes, each file atomically (temporary
file, then os.replace):
  driving_stats.png    the distributions of both sets: lane-change duration, peak lateral speed,
                       heading while moving laterally, offset from the lane centre while keeping,
                       lateral jitter per track, forward speed
  interactions.png     gap, time headway and speed difference to the leader; lead and lag gaps
                       at lane changes and beside lane keepers
  driving_stats.json   {"sets": {name: summary}, "ratios": {row: data / against}, "config": ...},
                       written last: its presence means the directory is complete
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING

from training.data.files import write_atomic
from training.data.sources import add_data_option

if TYPE_CHECKING:  # driving_stats imports numpy and the readers: configure() stays cheap
    from training.data.driving_stats import StatsConfig

DEFAULT_NAMES = ("data", "against")


def configure(parser: argparse.ArgumentParser) -> None:
    """Declares the subcommand's options (argparse only: importing this module is cheap)."""
    add_data_option(parser)
    parser.add_argument("--against", nargs="+", default=None, metavar="PATH", help="a second set to compare with")
    parser.add_argument(
        "--names",
        nargs="+",
        default=None,
        metavar="NAME",
        help=f"names of the sets, one per set (default: {' '.join(DEFAULT_NAMES)})",
    )
    parser.add_argument("--out", type=Path, default=None, metavar="DIR", help="write driving_stats.json and plots here")


def _names(args: argparse.Namespace) -> list[str]:
    count = 1 if args.against is None else 2
    names = list(args.names) if args.names else list(DEFAULT_NAMES[:count])
    if len(names) != count:
        raise ValueError(f"--names needs {count} name{'s' if count > 1 else ''} (one per set), got {len(names)}")
    if len(set(names)) != len(names):
        raise ValueError(f"--names must differ, got {' '.join(names)}")
    return names


def _cdf_panel(ax, curves: Mapping[str, object], title: str, xlabel: str, scale: str) -> None:
    """One panel of empirical CDFs, a curve per {label: samples}."""
    import numpy as np

    for label, samples in curves.items():
        values = np.sort(np.asarray(samples, dtype=np.float64))
        if scale == "log":
            values = values[values > 0]
        if values.size == 0:
            continue
        # At most about a thousand points per curve: the quantiles, not every sample.
        q = np.linspace(0.0, 1.0, min(values.size, 1001))
        ax.plot(np.quantile(values, q), q, label=f"{label} ({values.size:,})")
    ax.set_xscale(scale)
    ax.set_title(title)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("cumulative share")
    ax.set_ylim(0, 1)
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small", loc="lower right")


def _save(fig, path: Path) -> None:
    import io

    import matplotlib.pyplot as plt

    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)  # pyplot keeps every figure alive otherwise
    write_atomic(path, buffer.getvalue())


def plot_distributions(distributions: Mapping[str, Mapping], path: Path, config: StatsConfig | None = None) -> None:
    """One PNG, six panels: each set's empirical distribution of six statistics (CDFs; speed as
    a histogram). distributions: {set name: DrivingStats.distributions}; config: the thresholds
    they were computed with, for the titles."""
    import matplotlib

    matplotlib.use("Agg")  # files only, no display; before pyplot loads
    import matplotlib.pyplot as plt
    import numpy as np

    from app.core.contract import DT_S
    from training.data.driving_stats import StatsConfig

    c = config or StatsConfig()
    window_s = c.jitter_window_steps * DT_S
    panels = (
        ("lane_change_duration_s", "lane-change lateral-motion duration", "duration (s)", "linear"),
        ("peak_lateral_speed_mps", "peak lateral speed of a lane change", "speed (m/s)", "linear"),
        ("heading_moving_deg", f"heading while |v_x| > {c.moving_speed_mps:g} m/s", "heading (deg)", "log"),
        ("keep_offset_m", "offset from the lane centre, keeping", "|x - centre| (m)", "linear"),
        ("jitter_m", "lateral jitter per track, keeping", f"RMS around {window_s:g} s average (m)", "linear"),
    )
    fig, axes = plt.subplots(2, 3, figsize=(14, 8))
    for ax, (key, title, xlabel, scale) in zip(axes.flat, panels, strict=False):
        _cdf_panel(ax, {name: dist[key] for name, dist in distributions.items()}, title, xlabel, scale)
    ax = axes.flat[5]
    speeds = {name: np.asarray(d["speed_mps"], dtype=np.float64) for name, d in distributions.items()}
    top = max((float(v.max()) for v in speeds.values() if v.size), default=1.0)
    bins = np.linspace(min(0.0, *(float(v.min()) for v in speeds.values() if v.size)), top, 61)
    for name, values in speeds.items():
        if values.size:
            ax.hist(values, bins=bins, density=True, histtype="step", lw=1.5, label=name)
    ax.set_title("forward speed v_y, all steps")
    ax.set_xlabel("speed (m/s)")
    ax.set_ylabel("density")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    _save(fig, path)


def plot_interactions(distributions: Mapping[str, Mapping], path: Path, config: StatsConfig | None = None) -> None:
    """One PNG, five panels of CDFs: gap, time headway and speed difference to the leader, and the
    lead and lag gaps at lane changes against those beside lane keepers (driving_stats items 11-13)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from training.data.driving_stats import StatsConfig

    c = config or StatsConfig()
    following = f"v_y > {c.follow_min_speed_mps:g} m/s, leader within {c.interaction_range_m:g} m"
    fig, axes = plt.subplots(2, 3, figsize=(14, 8))
    for ax, (key, title, xlabel) in zip(
        axes.flat,
        (
            ("gap_to_leader_m", f"gap to the leader ({following})", "bumper to bumper (m)"),
            ("time_headway_s", "time headway to the leader", "front to front / v_y (s)"),
            ("speed_diff_mps", "speed difference to the leader", "v_y leader - own (m/s)"),
        ),
        strict=False,
    ):
        _cdf_panel(ax, {name: dist[key] for name, dist in distributions.items()}, title, xlabel, "linear")
    for ax, side in zip(axes.flat[3:5], ("lead", "lag"), strict=True):
        curves = {}
        for name, dist in distributions.items():
            curves[f"{name} change"] = dist[f"change_{side}_gap_m"]
            curves[f"{name} keep"] = dist[f"keep_{side}_gap_m"]
        _cdf_panel(ax, curves, f"{side} gap in the target / adjacent lane", "bumper to bumper (m)", "linear")
    axes.flat[5].axis("off")
    _save(fig, path)


def run(args: argparse.Namespace) -> int:
    """Reads both sets, prints the table, writes the JSON and the plot. Returns the exit code."""
    from training.data.driving_stats import StatsConfig, config_dict, driving_stats, format_comparison, ratios
    from training.data.sources import read_recordings

    config = StatsConfig()
    try:
        names = _names(args)
        sets = [args.data] if args.against is None else [args.data, args.against]
        results = {}
        for name, paths in zip(names, sets, strict=True):
            recordings = read_recordings(paths)
            stats = driving_stats(recordings, config)
            stats.summary["sources"] = [r.source for r in recordings]
            results[name] = stats
    except (OSError, ValueError) as exc:  # the readers' errors name the file and the cause
        print(f"trajpred compare: {exc}", file=sys.stderr)
        return 2
    summaries = {name: s.summary for name, s in results.items()}
    print(format_comparison(summaries, config))
    if args.out is None:
        return 0
    out: Path = args.out
    document = {
        "sets": summaries,
        "ratios": ratios(*summaries.values(), config) if len(summaries) == 2 else None,
        "ratio_of": f"{names[0]}/{names[1]}" if len(names) == 2 else None,
        "config": config_dict(config),
        "plots": ["driving_stats.png", "interactions.png"],
    }
    try:
        out.mkdir(parents=True, exist_ok=True)
        distributions = {name: s.distributions for name, s in results.items()}
        plot_distributions(distributions, out / "driving_stats.png", config)
        plot_interactions(distributions, out / "interactions.png", config)
        write_atomic(out / "driving_stats.json", (json.dumps(document, indent=2) + "\n").encode("utf-8"))
    except OSError as exc:  # an --out that cannot be written
        print(f"trajpred compare: {exc}", file=sys.stderr)
        return 2
    print(f"written to {out}")
    return 0
