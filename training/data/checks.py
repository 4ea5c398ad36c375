"""The value rules the dataset readers share: what a number in a column must be, and how a broken
rule is worded.

A rule's text completes "<column> must be ...", so that every reader reports a bad value alike
("Frame_ID must be a positive integer, got 0", "width must be a positive number, got 0"). These
functions say which value breaks which rule; each reader says where it is, in its own error (file,
line, column).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from enum import StrEnum

import numpy as np

MAX_EXACT_INT = 2.0**53
"""Floats above this are no longer exact integers: an id or a frame beyond it is refused."""


class Rule(StrEnum):
    """What a value must be; its text completes "<column> must be ..."."""

    FINITE = "a finite number"
    POSITIVE = "a positive number"
    NON_NEGATIVE_INT = "a non-negative integer"
    POSITIVE_INT = "a positive integer"

    def holds(self, values: np.ndarray) -> np.ndarray:
        """Boolean mask, shape of values: the values that obey this rule (NaN never does)."""
        with np.errstate(invalid="ignore"):
            if self is Rule.FINITE:
                return np.isfinite(values)
            if self is Rule.POSITIVE:
                return np.isfinite(values) & (values > 0)
            low = 1.0 if self is Rule.POSITIVE_INT else 0.0
            return (values >= low) & (values <= MAX_EXACT_INT) & (values == np.floor(values))

    def holds_for(self, value: float) -> bool:
        """Whether one value obeys this rule: holds() for a scalar, without numpy's per-call cost."""
        if self is Rule.FINITE:
            return math.isfinite(value)
        if self is Rule.POSITIVE:
            return math.isfinite(value) and value > 0
        low = 1.0 if self is Rule.POSITIVE_INT else 0.0
        return low <= value <= MAX_EXACT_INT and value == math.floor(value)


def first_broken(values: Mapping[str, np.ndarray], rules: Mapping[str, Rule]) -> tuple[int, str] | None:
    """(row, column) of the first row where a column of values (N,) breaks its rule; of several
    columns broken on that row, the first in values' order. None when every value obeys. Columns
    without a rule are not checked."""
    first: tuple[int, str] | None = None
    for name, v in values.items():
        if name not in rules:
            continue
        bad = np.flatnonzero(~rules[name].holds(v))
        if bad.size and (first is None or bad[0] < first[0]):
            first = (int(bad[0]), name)
    return first


def broken(column: str, rule: Rule, got: float | str) -> str:
    """The problem to report: "<column> must be <rule>, got <got>", a number to 10 significant
    digits, a token as read (quoted, at most 40 characters)."""
    shown = repr(got[:40]) if isinstance(got, str) else f"{got:.10g}"
    return f"{column} must be {rule}, got {shown}"


def not_a_number(column: str, token: str) -> str:
    """The problem to report for a token that does not parse as a number (at most 40 characters shown)."""
    return f"{column} is not a number: {token[:40]!r}"
