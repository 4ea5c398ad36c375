"""`trajpred replay`: replay a recording through a running service and watch it in a browser.

    trajpred serve &                                      # the service, port 8000
    trajpred replay --data data/twin/sumo-i80-transitional.txt   # then open http://127.0.0.1:8001/

Importing this module is cheap (argparse and the --data option only); run() imports the rest.
"""

from __future__ import annotations

import argparse
import math
import os
import sys
from pathlib import Path

from training.data.sources import add_data_option

DEFAULT_SERVICE = "http://127.0.0.1:8000"
DEFAULT_PORT = 8001


def _speed(text: str) -> float:
    if text == "max":
        return math.inf
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number or 'max': {text!r}") from None
    if not (value > 0 and math.isfinite(value)):
        raise argparse.ArgumentTypeError(f"must be > 0, got {text}")
    return value


def configure(parser: argparse.ArgumentParser) -> None:
    """Options only: the heavy imports happen in run()."""
    add_data_option(parser)
    parser.add_argument(
        "--recording",
        type=int,
        default=0,
        metavar="N",
        help="which of the recordings --data names to replay, 0-based (a highD recording is two: "
        "upper then lower direction; default 0)",
    )
    parser.add_argument(
        "--service", default=DEFAULT_SERVICE, metavar="URL", help=f"the service (default {DEFAULT_SERVICE})"
    )
    parser.add_argument(
        "--speed",
        type=_speed,
        default=1.0,
        metavar="X",
        help="playback speed: 1 is real time (10 frames/s), 4 four times faster, 'max' as fast as the service answers",
    )
    parser.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"port of the page (default {DEFAULT_PORT})")
    parser.add_argument(
        "--host",
        default="127.0.0.1",
        help="address of the page (default 127.0.0.1; whoever reaches it can pause the replay)",
    )
    parser.add_argument("--start", type=float, default=0.0, metavar="S", help="start this many s into the recording")
    parser.add_argument("--duration", type=float, default=None, metavar="S", help="replay only this many s")
    parser.add_argument("--paused", action="store_true", help="start paused: the page's play button starts it")
    parser.add_argument(
        "--api-key",
        default=os.environ.get("TRAJPRED_API_KEY"),
        help="the service's API key, if it has one (default: TRAJPRED_API_KEY)",
    )
    parser.add_argument(
        "--exit-at-end", action="store_true", help="exit once every frame is answered, instead of serving the page on"
    )
    parser.add_argument("--stats-out", type=Path, default=None, metavar="FILE", help="write the final stats as JSON")


def _report(summary: dict) -> str:
    """The summary as a few lines for standard output."""
    lag, service, relay = summary["lag_ms"], summary["service_ms"], summary["relay_ms"]
    lines = [
        f"recording {summary['recording']}: {summary['answered']} of {summary['frames']} frames answered"
        f" ({summary['refused']} refused, {summary['track_errors']} track errors)",
        f"frame lag (send -> drawn in the page), ms: p50 {lag['p50']} p99 {lag['p99']} max {lag['max']}"
        f" over {summary['drawn']} frames drawn; {summary['skipped']} skipped, {summary['dropped']} dropped",
        f"service answer, ms: p50 {service['p50']} p99 {service['p99']}; answer -> drawn p50 {relay['p50']} ms; "
        f"throttled {summary['throttled']}, schedule restarted {summary['rebased']} times",
    ]
    rmse = summary["score"]["rmse"]
    for method in ("model", "constant_velocity"):
        values = " / ".join("-" if v is None else f"{v:.2f}" for v in rmse[method]["rmse_m"])
        lines.append(f"RMSE at 1/2/3/4/5 s, {method}: {values} m (n = {rmse['n']})")
    changes = summary["score"]["lane_changes"]
    lines.append(
        f"lane changes recognised before the crossing: {changes['recognised']} of {changes['events']}"
        f" (median {changes['median_s']} s ahead; {changes['unseen']} not seen in time)"
    )
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    from replay.recording import open_playback
    from replay.session import Options, replay

    playback, names = open_playback(args.data, args.recording, args.start, args.duration)
    if len(names) > 1:
        listing = "; ".join(f"{i}: {name}" for i, name in enumerate(names))
        print(f"trajpred replay: replaying {args.recording} of {listing}", file=sys.stderr)
    options = Options(
        service_url=args.service,
        speed=args.speed,
        host=args.host,
        port=args.port,
        api_key=args.api_key,
        paused=args.paused,
        exit_at_end=args.exit_at_end,
        stats_out=args.stats_out,
    )
    summary = replay(playback, options)
    print(_report(summary))
    return 0
