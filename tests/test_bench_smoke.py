"""`trajpred bench --quick` end to end on the untrained model: both servers, every scenario.

A smoke run, not a timed test: it checks that the table has every row for both servers and that
every goal is judged, never what any time is.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys

import pytest

from benchmarks.cli import ROWS, SCENARIO_TITLES, THROUGHPUT_KEYS

pytestmark = pytest.mark.slow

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
    assert len(judged) == 9 + len(THROUGHPUT_KEYS)  # the absolute goals, then 3x the baseline per scenario
    assert all(verdict in ("met", "**missed**", "not measured") for _, verdict in judged), judged
