"""What a replay measured about itself: does it keep up?

- frame lag, as the page measures it: from a frame's send to the service to the page having drawn
  that frame's predictions (the page's Date.now() after drawing minus the replay's time.time()
  at sending: one machine, one wall clock), ms; only frames with predictions have one; and its
  relay part, from the answer's arrival at the replay to drawn (the replay's scoring and
  forwarding, and the page), which the service's time does not include;
- service time: from the send to the answer's arrival at the replay, ms;
- schedule slip: how much later than its real-time schedule a frame went out, ms;
- frames the page never drew: dropped for a page too slow to take them (the replay keeps only
  the newest PAGE_QUEUE_FRAMES per page) or skipped by the page between two of its paints;
- the page's own work per frame, ms: taking a message in (parse, update its scene), drawing the
  canvas, updating the side panel.
"""

from __future__ import annotations

import numpy as np


def percentiles(values: list[float]) -> dict:
    """{"n", "p50", "p95", "p99", "max"} of values (ms), rounded to 0.1; None when empty."""
    if not values:
        return {"n": 0, "p50": None, "p95": None, "p99": None, "max": None}
    a = np.asarray(values, dtype=np.float64)
    p50, p95, p99 = np.percentile(a, [50, 95, 99])
    return {
        "n": int(a.size),
        "p50": round(float(p50), 1),
        "p95": round(float(p95), 1),
        "p99": round(float(p99), 1),
        "max": round(float(a.max()), 1),
    }


class ReplayStats:
    """Measurements of one replay, from the player (sent, answered) and the pages (drawn)."""

    def __init__(self, frames: int):
        self.frames = frames
        self.answered = 0
        self.refused = 0  # frames the service answered with an error
        self.track_errors = 0  # per-track errors (a track off the road, too many tracks)
        self.service_ms: list[float] = []
        self.slip_ms: list[float] = []
        self.lag_ms: list[float] = []  # one per frame with predictions drawn, from every page
        self.drawn = 0  # frames drawn, with predictions or without
        self.skipped = 0  # frames a page received but painted over before showing them
        self.dropped = 0  # frames not delivered to a slow page
        self.relay_ms: list[float] = []
        self.page_ms: dict[str, list[float]] = {"receive_ms": [], "draw_ms": [], "panel_ms": []}

    def add_answer(self, sent_ms: float, answered_ms: float, slip_ms: float, refused: bool, track_errors: int) -> None:
        self.answered += 1
        self.refused += int(refused)
        self.track_errors += track_errors
        self.service_ms.append(answered_ms - sent_ms)
        self.slip_ms.append(slip_ms)

    def add_page_report(self, report: dict) -> None:
        """A page's {"lag_ms": [...], "drawn": int, "skipped": int}, sent about once a second."""
        lags = [float(v) for v in report.get("lag_ms", []) if isinstance(v, int | float)]
        self.lag_ms.extend(lags)
        drawn = report.get("drawn", 0)
        self.drawn += int(drawn) if isinstance(drawn, int) else 0
        self.relay_ms.extend(float(v) for v in report.get("relay_ms", []) if isinstance(v, int | float))
        for key, values in self.page_ms.items():
            values.extend(float(v) for v in report.get(key, []) if isinstance(v, int | float))
        skipped = report.get("skipped", 0)
        self.skipped += int(skipped) if isinstance(skipped, int) else 0

    def summary(self) -> dict:
        return {
            "frames": self.frames,
            "answered": self.answered,
            "refused": self.refused,
            "track_errors": self.track_errors,
            "service_ms": percentiles(self.service_ms),
            "slip_ms": percentiles(self.slip_ms),
            "lag_ms": percentiles(self.lag_ms),
            "relay_ms": percentiles(self.relay_ms),
            "drawn": self.drawn,
            "skipped": self.skipped,
            "dropped": self.dropped,
            "page": {key.removesuffix("_ms"): percentiles(values) for key, values in self.page_ms.items()},
        }
