"""Does a replay keep up in real time? 200 vehicles at 10 Hz, the service, the replay and the page
in headless Chromium, all on this machine's 2 cores.

    python -m replay.bench                               # 200 vehicles, 60 s, the shipped model
    python -m replay.bench --vehicles 50 --seconds 20    # a smaller run

A synthetic scene (replay/synthetic.py: every vehicle in sight in every frame) on I-80's 7 lanes
is written as an NGSIM file; `trajpred serve` starts on it pinned to the usable cores, then
`trajpred replay --paused --exit-at-end` and Chromium on the page with the whole road in view
(?fit=1, so every vehicle and its modes are drawn in every frame); once the page is up the replay
plays at real time to the end. The page measures each frame's lag (send to the service ->
predictions drawn, replay/stats.py) and reports it to the replay, which writes it out.

"Keeps up" means that no backlog builds: every frame answered and drawn, none held back or
rescheduled (the player's throttled / rebased counts, replay/player.py), none skipped or dropped by
the page, and no frame's lag ever reaching MAX_LAG_MS (1 s, the in-flight limit's 10 frames). The
lag itself (how far the picture trails the sensor) is reported beside the verdict: a frame whose
200 tracks take the service 80 ms overlaps the next one's send, so p50 near one frame period is
what 2 cores give; a queue that grows would pass 1 s within seconds of a 60 s run. A benchmark, not a test: it fails on
nothing, it prints a table (Markdown) and the verdict. Other work on the machine takes CPU from
all three; the table shows the load.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from benchmarks.server import (
    CLOCK_TICKS_PER_S,
    ServerProcess,
    free_port,
    machine_cpu_busy_seconds,
    service_command,
    usable_cores,
)

MAX_LAG_MS = 1000.0
"""A frame that took longer than this to be drawn means frames were piling up."""


def replay_command(data: str, service_url: str, port: int, *options: str) -> list[str]:
    """`trajpred replay` on data against the service, its page on port."""
    command = [sys.executable, "-m", "app.cli", "replay", "--data", data, "--service", service_url]
    return [*command, "--port", str(port), *options]


@contextlib.contextmanager
def service_and_replay(
    data: str, model_dir: Path, log_dir: Path, *replay_options: str, cores: tuple[int, ...] | None = None
) -> Iterator[tuple[ServerProcess, ServerProcess]]:
    """A real `trajpred serve` on model_dir and a real `trajpred replay` of data against it, each
    a child process (stopped on exit, SIGTERM then SIGKILL); yields (service, replay) with the
    replay's page up at replay.url."""
    service_port, page_port = free_port(), free_port()
    service = ServerProcess(
        "service", service_command(model_dir, service_port), service_port, log_dir / "serve.log", cores
    )
    command = replay_command(data, service.url, page_port, *replay_options)
    replay = ServerProcess("replay", command, page_port, log_dir / "replay.log", cores)
    try:
        service.start()
        service.wait_ready()
        replay.start()
        replay.wait_ready(timeout_s=60.0, path="/stats")  # the page's server is up
        yield service, replay
    finally:
        replay.stop()
        service.stop()


def tree_cpu_seconds(root: int) -> float:
    """User + system CPU time of a process and all its descendants alive now, s (Chromium is many)."""
    parent: dict[int, int] = {}
    ticks: dict[int, int] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue  # it exited meanwhile
        fields = stat[stat.rindex(")") + 2 :].split()
        parent[int(entry)] = int(fields[1])
        ticks[int(entry)] = int(fields[11]) + int(fields[12])
    members = {root}
    grew = True
    while grew:
        grew = False
        for pid, ppid in parent.items():
            if ppid in members and pid not in members:
                members.add(pid)
                grew = True
    return sum(ticks.get(pid, 0) for pid in members) / CLOCK_TICKS_PER_S


def run_bench(args: argparse.Namespace) -> dict:
    """One measured replay; returns its stats with CPU use and the verdict added."""
    from app.settings import Settings
    from replay.chromium import Chromium, find_chromium
    from replay.synthetic import write_scene

    browser = find_chromium()
    if browser is None:
        raise SystemExit("no Chromium: install Debian's chromium package (apt-get install -y chromium)")
    model_dir = args.model_dir if args.model_dir is not None else Settings().resolve_model_dir()
    work = Path(tempfile.mkdtemp(prefix="trajpred-replay-bench-"))
    # 5 s more than measured: every vehicle warms up for its first 50 frames, without predictions.
    data = write_scene(work / "bench-i80.txt", "i80", args.vehicles, args.seconds + 5.0, seed=args.seed)
    stats_path = work / "stats.json"
    cores = usable_cores()
    options = ("--paused", "--exit-at-end", "--stats-out", str(stats_path), "--speed", str(args.speed))
    print(f"bench: {args.vehicles} vehicles, {args.seconds + 5:g} s at {args.speed}x; logs in {work}", file=sys.stderr)
    with service_and_replay(data, model_dir, work, *options, cores=cores) as (service, replay):
        with Chromium(browser, args.width, args.height).open(replay.url + "/?fit=1") as page:
            page.wait_for("document.body.dataset.status === 'paused'", timeout_s=60)
            before = {
                "service": service.cpu_seconds(),
                "replay": replay.cpu_seconds(),
                "browser": tree_cpu_seconds(page.process.pid),
                "machine": machine_cpu_busy_seconds(),
            }
            load_before = os.getloadavg()
            started = time.monotonic()
            page.evaluate("trajpredReplay.control('play')")
            total = page.evaluate("trajpredReplay.state.total")
            if args.screenshot:
                page.wait_for(f"Number(document.body.dataset.index) >= {int(0.7 * total)}", timeout_s=args.seconds * 3)
                print(f"screenshot: {page.screenshot(args.screenshot)}", file=sys.stderr)
            page.wait_for("trajpredReplay.state && trajpredReplay.state.ended", timeout_s=args.seconds * 3 + 60)
            elapsed = time.monotonic() - started
            after = {
                "service": service.cpu_seconds(),
                "replay": replay.cpu_seconds(),
                "browser": tree_cpu_seconds(page.process.pid),
                "machine": machine_cpu_busy_seconds(),
            }
            load_after = os.getloadavg()
            page_errors = list(page.errors)
            # exit_at_end: the replay waits for the page's last lag reports, then writes its stats
            replay.process.wait(timeout=30)
    stats = json.loads(stats_path.read_text())
    Path(data).unlink()  # the scene can be made again from its seed; the logs and stats stay
    stats["cpu_cores"] = {k: round((after[k] - before[k]) / elapsed, 2) for k in before}
    stats["elapsed_s"] = round(elapsed, 1)
    stats["load_average"] = {"before": [round(v, 2) for v in load_before], "after": [round(v, 2) for v in load_after]}
    stats["page_errors"] = page_errors
    stats["cores"] = list(cores)
    stats["vehicles"] = args.vehicles
    lag = stats["lag_ms"]
    stats["keeps_up"] = bool(
        stats["answered"] == stats["frames"]
        and stats["drawn"] == stats["frames"]
        and stats["skipped"] == 0
        and stats["dropped"] == 0
        and stats["throttled"] == 0
        and stats["rebased"] == 0
        and lag["max"] is not None
        and lag["max"] < MAX_LAG_MS
    )
    return stats


def _p50_p99(p: dict) -> str:
    return f"{p['p50']} / {p['p99']}"


def render(stats: dict, command: str) -> str:
    """The results as a Markdown table."""
    lag, service, slip, cpu = stats["lag_ms"], stats["service_ms"], stats["slip_ms"], stats["cpu_cores"]
    rows = [
        ("vehicles in every frame", stats["vehicles"]),
        ("frames sent / answered / drawn", f"{stats['frames']} / {stats['answered']} / {stats['drawn']}"),
        ("frames skipped by the page / dropped for it", f"{stats['skipped']} / {stats['dropped']}"),
        ("frames held back (in flight) / schedule restarts", f"{stats['throttled']} / {stats['rebased']}"),
        (
            "frame lag, send -> drawn (ms): p50 / p95 / p99 / max",
            f"{lag['p50']} / {lag['p95']} / {lag['p99']} / {lag['max']}",
        ),
        ("  over frames with predictions", lag["n"]),
        ("service answer at the replay (ms): p50 / p99", f"{service['p50']} / {service['p99']}"),
        ("answer at the replay -> drawn (ms): p50 / p99", _p50_p99(stats["relay_ms"])),
        ("sending behind schedule (ms): p50 / p99", f"{slip['p50']} / {slip['p99']}"),
        ("page work per frame (ms, p50 / p99): take in", _p50_p99(stats["page"]["receive"])),
        ("page work per frame (ms, p50 / p99): draw the canvas", _p50_p99(stats["page"]["draw"])),
        ("page work per frame (ms, p50 / p99): side panel", _p50_p99(stats["page"]["panel"])),
        ("CPU (cores): service / replay / Chromium", f"{cpu['service']} / {cpu['replay']} / {cpu['browser']}"),
        ("CPU (cores): whole machine, other work included", cpu["machine"]),
        ("load average before / after", f"{stats['load_average']['before']} / {stats['load_average']['after']}"),
        ("page errors", len(stats["page_errors"])),
        ("**keeps up in real time**", "**yes**" if stats["keeps_up"] else "**no**"),
    ]
    lines = [f"`{command}` ({stats['elapsed_s']} s, cores {stats['cores']})", "", "| | |", "|---|---|"]
    lines += [f"| {name} | {value} |" for name, value in rows]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m replay.bench", description=__doc__.splitlines()[0])
    parser.add_argument("--vehicles", type=int, default=200, help="vehicles in every frame (default 200)")
    parser.add_argument("--seconds", type=float, default=60.0, help="measured seconds of recording (default 60)")
    parser.add_argument("--speed", type=float, default=1.0, help="playback speed (default 1: real time)")
    parser.add_argument("--model-dir", type=Path, default=None, help="model (default: the one `trajpred serve` serves)")
    parser.add_argument("--seed", type=int, default=1, help="seed of the scene")
    parser.add_argument("--width", type=int, default=1600, help="browser viewport, CSS px")
    parser.add_argument("--height", type=int, default=900, help="browser viewport, CSS px")
    parser.add_argument("--screenshot", type=Path, default=None, help="a PNG of the page 70 %% through the run")
    parser.add_argument("--json", type=Path, default=None, help="also write the stats as JSON here")
    args = parser.parse_args(argv)
    stats = run_bench(args)
    command = " ".join(["python -m replay.bench", *(argv if argv is not None else sys.argv[1:])])
    print(render(stats, command))
    if args.json is not None:
        args.json.write_text(json.dumps(stats, indent=2) + "\n")
    if stats["page_errors"]:
        print("page errors:\n" + "\n".join(stats["page_errors"]), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
