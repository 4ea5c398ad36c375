"""The goals `trajpred bench` judges the service by: each a measure, a comparison and a threshold.

A goal's label is printed from the comparison and threshold that judge it, so the table's words and
its verdict cannot disagree (training/report.py's `Goal` does the same for a model's report; the
benchmarks keep their own, as they import nothing from training). benchmarks/cli.py measures the
values and puts each label after the scenario it is measured on.
"""

from __future__ import annotations

import operator
from collections.abc import Callable
from dataclasses import dataclass

COMPARISONS: dict[str, tuple[str, Callable[[float, float], bool]]] = {
    "<=": ("≤", operator.le),
    ">=": ("≥", operator.ge),
    "==": ("=", operator.eq),
}
"""comparison -> (its symbol in a label, the test of a value against the threshold)."""


@dataclass(frozen=True)
class Goal:
    """A measure compared with a threshold: `Goal("p99", "<=", 20, "ms").label` is "p99 ≤ 20 ms"."""

    what: str  # the measure, as the table names it: "p99", "throughput"
    comparison: str  # one of COMPARISONS
    threshold: float  # printed as written, with thousands separators: 2500 -> "2,500", 1.0 -> "1.0"
    unit: str = ""  # printed after the threshold; a unit starting with "×" follows it unspaced ("3× ...")

    def __post_init__(self) -> None:
        if self.comparison not in COMPARISONS:
            known = ", ".join(COMPARISONS)
            raise ValueError(f"{self.what}: comparison must be one of {known}, got {self.comparison!r}")

    def met(self, value: float | None) -> bool | None:
        """Whether value meets the goal; None when it was not measured."""
        return None if value is None else COMPARISONS[self.comparison][1](value, self.threshold)

    @property
    def label(self) -> str:
        symbol = COMPARISONS[self.comparison][0]
        unit = f" {self.unit}" if self.unit and not self.unit.startswith("×") else self.unit
        return f"{self.what} {symbol} {self.threshold:,}{unit}"


def all_met(*verdicts: bool | None) -> bool | None:
    """The verdict on a goal of several parts: None when any part was not measured, else whether all are met."""
    return None if any(v is None for v in verdicts) else all(verdicts)


# The goals set for the service on the 2-core target, with the scenario each is measured on.
SINGLE_P50 = Goal("p50", "<=", 1.0, "ms")  # single
SINGLE_P99 = Goal("p99", "<=", 2.5, "ms")  # single
WORLD_P50 = Goal("p50", "<=", 1.2, "× the road-aligned p50")  # single_world: the conversion's cost
CONCURRENT_THROUGHPUT = Goal("throughput", ">=", 2500, "req/s")  # c32
CONCURRENT_P99 = Goal("p99", "<=", 20, "ms")  # c32
BATCHED_THROUGHPUT = Goal("throughput", ">=", 5000, "track predictions/s")  # batch64
STREAM_P99 = Goal("frame-to-answer p99", "<=", 50, "ms")  # ws200 (and compact), with STREAM_LOST
MANY_STREAMS_P99 = Goal("frame-to-answer p99", "<=", 40, "ms")  # ws10x20, with STREAM_LOST
STREAM_BESIDE_REST_P99 = Goal("frame-to-answer p99", "<=", 100, "ms")  # mixed200, with STREAM_LOST
STREAM_LOST = Goal("frames late, dropped or skipped", "==", 0)
REST_SHARE = Goal("REST throughput", ">=", 0.6, "× the 32-client throughput alone")  # mixed200 against c32
MEMORY = Goal("peak PSS", "<=", 250, "MB")  # the whole service, all its processes: the largest PSS sum sampled
BASELINE_THROUGHPUT = Goal("throughput", ">=", 3, "× the baseline's")  # per scenario, at an equal or lower p99
