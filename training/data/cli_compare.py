"""`trajpred compare`: driving statistics of one set of recordings, or of two side by side.

Reads --data (and --against) through training.data.sources.read_recordings, computes
training.data.driving_stats for each set and prints them as one table, one column per set and,
for two sets, the ratio data / against. With --out it writes, each file atomically (temporary
file, then os.replace):
  driving_stats.png    the distributions of both sets: lane-change duration, peak lateral speed,
                       heading while moving laterally, offset from the lane centre while keeping,
                       lateral jitter per track, forward speed
  driving_stats.json   {"sets": {name: summary}, "ratios": {row: data / against}, "config": ...},
                       written last: its presence means the directory is complete
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Mapping
from pathlib import Path

from training.data.files import write_atomic
from training.data.sources import add_data_option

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


def plot_distributions(distributions: Mapping[str, Mapping], path: Path) -> None:
    """One PNG, six panels: each set's empirical distribution of six statistics (CDFs; speed as
    a histogram). distributions: {set name: DrivingStats.distributions}."""
    import io

    import matplotlib

    matplotlib.use("Agg")  # files only, no display; before pyplot loads
    import matplotlib.pyplot as plt
    import numpy as np

    panels = (
        ("lane_change_duration_s", "lane-change lateral-motion duration", "duration (s)", "linear"),
        ("peak_lateral_speed_mps", "peak lateral speed of a lane change", "speed (m/s)", "linear"),
        ("heading_moving_deg", "heading while |v_x| > 0.2 m/s", "heading (deg)", "log"),
        ("keep_offset_m", "offset from the lane centre, keeping", "|x - centre| (m)", "linear"),
        ("jitter_m", "lateral jitter per track, keeping", "RMS around 2.5 s average (m)", "linear"),
    )
    fig, axes = plt.subplots(2, 3, figsize=(14, 8))
    for ax, (key, title, xlabel, scale) in zip(axes.flat, panels, strict=False):
        for name, dist in distributions.items():
            values = np.sort(np.asarray(dist[key], dtype=np.float64))
            if scale == "log":
                values = values[values > 0]
            if values.size == 0:
                continue
            # At most about a thousand points per curve: the quantiles, not every sample.
            q = np.linspace(0.0, 1.0, min(values.size, 1001))
            ax.plot(np.quantile(values, q), q, label=f"{name} ({values.size:,})")
        ax.set_xscale(scale)
        ax.set_title(title)
        ax.set_xlabel(xlabel)
        ax.set_ylabel("cumulative share")
        ax.set_ylim(0, 1)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", loc="lower right")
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
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, format="png", dpi=120)
    plt.close(fig)  # pyplot keeps every figure alive otherwise
    write_atomic(path, buffer.getvalue())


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
    print(format_comparison(summaries))
    if args.out is None:
        return 0
    out: Path = args.out
    document = {
        "sets": summaries,
        "ratios": ratios(*summaries.values()) if len(summaries) == 2 else None,
        "ratio_of": f"{names[0]}/{names[1]}" if len(names) == 2 else None,
        "config": config_dict(config),
        "plots": ["driving_stats.png"],
    }
    try:
        out.mkdir(parents=True, exist_ok=True)
        plot_distributions({name: s.distributions for name, s in results.items()}, out / "driving_stats.png")
        write_atomic(out / "driving_stats.json", (json.dumps(document, indent=2) + "\n").encode("utf-8"))
    except OSError as exc:  # an --out that cannot be written
        print(f"trajpred compare: {exc}", file=sys.stderr)
        return 2
    print(f"written to {out}")
    return 0
