"""`trajpred bench --quick` end to end on the untrained model: both servers, every scenario.

A smoke run, not a timed test: it checks that the table has every row for both servers and that
every goal is judged, never what any time is. The goals' labels and verdicts are checked on
made-up runs, without servers.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys

import pytest

from benchmarks import goals as targets
from benchmarks.cli import ROWS, SCENARIO_TITLES, THROUGHPUT_KEYS, ServerRun, goals
from benchmarks.goals import Goal, all_met

CELL = re.compile(r"^(—|failed|[\d,]+(\.\d+)?( of [\d,]+)?)$")


def table_rows(report: str, header: str) -> dict[tuple[str, str], list[str]]:
    """{(first cell, second cell): the other cells} of the markdown table under `header`."""
    section = report.split(header, 1)[1].split("\n## ", 1)[0]
    lines = [line for line in section.splitlines() if line.startswith("|")]
    rows = {}
    for line in lines[2:]:  # after the header and its separator
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        rows[(cells[0], cells[1])] = cells[2:]
    return rows


@pytest.mark.slow
@pytest.mark.parametrize("client", ["python", "wrk"])
def test_quick_bench_has_every_row_for_both_servers(client, untrained_model_dir, tmp_path):
    if client == "wrk" and shutil.which("wrk") is None:
        pytest.skip("wrk is not installed (the python client covers this machine)")
    out = tmp_path / "RESULTS.md"
    command = [sys.executable, "-m", "app.cli", "bench", "--quick", "--model-dir", str(untrained_model_dir)]
    done = subprocess.run(
        [*command, "--out", str(out), "--client", client, "--log-dir", str(tmp_path / "logs")],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    report = out.read_text()
    assert report.startswith("# Benchmark")
    assert "trajpred bench --quick" in report
    assert "CPU: " in report and "onnxruntime" in report and "torch" in report
    processes = re.search(r"- Service: (\d+) server process", report)
    assert processes and int(processes.group(1)) >= 1, report

    results = table_rows(report, "## Results")
    for row in ROWS:
        cells = results[(SCENARIO_TITLES[row.scenario], f"{row.metric} ({row.unit})")]
        service, baseline = cells[0], cells[1]
        assert CELL.match(service) and CELL.match(baseline), (row, cells)
        assert service != "failed" and baseline != "failed", (row, cells, report)
    for memory in ("peak RSS (MB)", "PSS (MB)"):  # summed over each server's processes
        cells = results[("server, all processes", memory)]
        assert all(re.match(r"^[\d,]+(\.\d+)?$", c) for c in cells[:2]), cells

    judged = table_rows(report, "## Goals")
    assert len(judged) == ABSOLUTE_GOALS + len(THROUGHPUT_KEYS)  # the absolute goals, then 3x the baseline per scenario
    assert all(verdict in ("met", "**missed**", "not measured") for _, verdict in judged), judged


@pytest.mark.parametrize(
    "goal, label",
    [
        (Goal("p99", "<=", 2.5, "ms"), "p99 ≤ 2.5 ms"),
        (Goal("p50", "<=", 1.0, "ms"), "p50 ≤ 1.0 ms"),
        (Goal("throughput", ">=", 2500, "req/s"), "throughput ≥ 2,500 req/s"),
        (Goal("throughput", ">=", 3, "× the baseline's"), "throughput ≥ 3× the baseline's"),
        (Goal("frames late or dropped", "==", 0), "frames late or dropped = 0"),
    ],
)
def test_a_goal_label_is_printed_from_its_comparison_and_threshold(goal, label):
    assert goal.label == label


@pytest.mark.parametrize(
    "goal, value, met",
    [
        (Goal("p99", "<=", 20, "ms"), 20.0, True),
        (Goal("p99", "<=", 20, "ms"), 20.01, False),
        (Goal("throughput", ">=", 2500, "req/s"), 2500, True),
        (Goal("throughput", ">=", 2500, "req/s"), 2499.9, False),
        (Goal("frames late or dropped", "==", 0), 0, True),
        (Goal("frames late or dropped", "==", 0), 1, False),
        (Goal("p99", "<=", 20, "ms"), None, None),
    ],
)
def test_a_goal_judges_a_value_by_its_comparison(goal, value, met):
    assert goal.met(value) is met


def test_a_goal_of_several_parts_is_met_when_all_are_and_not_measured_when_one_is_not():
    assert all_met(True, True) is True
    assert all_met(True, False) is False
    assert all_met(False, None) is None
    with pytest.raises(ValueError, match="comparison must be one of"):
        Goal("p99", "<", 20, "ms")


ABSOLUTE_GOALS = 12
"""Goals a 2-core host must reach on its own (benchmarks/cli.py `goals`), before the baseline ones."""


def made_up_service(scale: float) -> ServerRun:
    """A service run whose measures are its goals' thresholds, throughputs times scale and
    latencies and memory divided by it: at scale 1 every absolute goal is just met."""
    run = ServerRun("service", processes=2)
    single_p50 = targets.SINGLE_P50.threshold / scale
    stream = {"p99_ms": targets.STREAM_P99.threshold / scale, "late": 0, "dropped": 0, "skipped": 0, "frames": 100}
    many = {**stream, "p99_ms": targets.MANY_STREAMS_P99.threshold / scale}
    c32 = targets.CONCURRENT_THROUGHPUT.threshold * scale
    beside_rest = {
        "stream_p99_ms": targets.STREAM_BESIDE_REST_P99.threshold / scale,
        **{f"stream_{k}": stream[k] for k in ("late", "dropped", "skipped", "frames")},
        "rest_requests_per_s": targets.REST_SHARE.threshold * c32 * scale,  # its share of c32 times scale
    }
    run.results = {
        "single": {
            "p50_ms": single_p50,
            "p99_ms": targets.SINGLE_P99.threshold / scale,
            "requests_per_s": 800.0 * scale,
        },
        "single_world": {"p50_ms": single_p50 * targets.WORLD_P50.threshold / scale},
        "c32": {
            "requests_per_s": c32,
            "p99_ms": targets.CONCURRENT_P99.threshold / scale,
        },
        "batch64": {"tracks_per_s": targets.BATCHED_THROUGHPUT.threshold * scale, "p99_ms": 100.0 / scale},
        "ws200": {**stream, "on_time_tracks_per_s": 2000.0 * scale},
        "ws200_compact": dict(stream),
        "ws10x20": {**many, "on_time_tracks_per_s": 2000.0 * scale},
        "mixed200": beside_rest,
    }
    run.peak_pss_bytes = run.peak_rss_bytes = round(targets.MEMORY.threshold * 1e6 / scale)
    return run


def slower_baseline(service: ServerRun, margin: float) -> ServerRun:
    """The service's results with every throughput divided by margin, latencies unchanged."""
    results = {
        key: {k: v / margin if k.endswith("_per_s") else v for k, v in values.items()}
        for key, values in service.results.items()
    }
    return ServerRun("baseline", results=results)


@pytest.mark.parametrize("scale, met", [(1.0, True), (0.9, False)])
def test_every_absolute_goal_is_met_at_its_threshold_and_missed_beyond_it(scale, met):
    service = made_up_service(scale)
    judged = goals(service, slower_baseline(service, 4.0))
    assert len(judged) == ABSOLUTE_GOALS + len(THROUGHPUT_KEYS)
    for label, verdict, _ in judged[:ABSOLUTE_GOALS]:
        assert verdict is met, label
    labels = [label for label, _, _ in judged]
    assert labels[0] == "single track: p50 ≤ 1.0 ms"
    assert labels[3] == f"{SCENARIO_TITLES['c32']}: throughput ≥ 2,500 req/s"
    assert labels[ABSOLUTE_GOALS - 1] == "whole service (all 2 processes): peak PSS ≤ 250 MB"


LOST = "frames late, dropped or skipped = 0"


@pytest.mark.parametrize(
    "scenario, key, missed, kept",
    [
        ("ws200", "late", f"frame-to-answer p99 ≤ 50 ms, {LOST}", ("ws10x20", f"frame-to-answer p99 ≤ 40 ms, {LOST}")),
        (
            "mixed200",
            "stream_skipped",
            f"frame-to-answer p99 ≤ 100 ms, {LOST}",
            ("mixed200", "REST throughput ≥ 0.6× the 32-client throughput alone"),
        ),
    ],
)
def test_one_frame_lost_misses_its_stream_goal_and_no_other(scenario, key, missed, kept):
    service = made_up_service(1.0)
    service.results[scenario][key] = 1
    verdicts = {label: met for label, met, _ in goals(service, slower_baseline(service, 4.0))}
    assert verdicts[f"{SCENARIO_TITLES[scenario]}: {missed}"] is False
    assert verdicts[f"{SCENARIO_TITLES[kept[0]]}: {kept[1]}"] is True


@pytest.mark.parametrize("margin, met", [(4.0, True), (2.0, False)])
def test_the_baseline_goals_ask_three_times_its_throughput(margin, met):
    service = made_up_service(1.0)
    for label, verdict, _ in goals(service, slower_baseline(service, margin))[ABSOLUTE_GOALS:]:
        assert label.endswith("throughput ≥ 3× the baseline's at an equal or lower p99"), label
        assert verdict is met, label


def test_a_higher_p99_than_the_baseline_misses_its_goal_whatever_the_throughput():
    service = made_up_service(1.0)
    baseline = slower_baseline(service, 10.0)
    service.results["c32"]["p99_ms"] = baseline.results["c32"]["p99_ms"] + 1.0
    verdicts = {label: met for label, met, _ in goals(service, baseline)[ABSOLUTE_GOALS:]}
    assert verdicts[f"{SCENARIO_TITLES['c32']}: throughput ≥ 3× the baseline's at an equal or lower p99"] is False


def test_a_goal_without_a_measurement_is_not_measured():
    service = made_up_service(1.0)
    del service.results["c32"]
    service.errors["single"] = "server did not start"
    verdicts = {label: met for label, met, _ in goals(service, slower_baseline(made_up_service(1.0), 4.0))}
    assert verdicts["single track: p50 ≤ 1.0 ms"] is None
    assert verdicts[f"{SCENARIO_TITLES['c32']}: throughput ≥ 2,500 req/s"] is None
