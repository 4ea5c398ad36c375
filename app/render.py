"""Predictions as the API's JSON, built straight from numpy.

The HTTP/JSON path, not the model, is the cost to beat (a minimal FastAPI route took about 2.2 ms
per one-track request here, its networks 0.3 ms; docs/PERFORMANCE.md): arrays are
turned into Python lists once per call with .tolist() and serialised by pydantic-core's Rust
encoder (as fast as orjson here, and already a dependency), instead of building one pydantic
model per track. The shapes are those of app/schemas.py (TrackPrediction); a test checks it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from pydantic_core import to_json

from app.core.contract import DT_S, HORIZON_STEPS, INTENTIONS
from app.predictor import Predictions

ANSWER_DECIMALS = 3
"""Positions (m) and times (s) in answers are rounded to this many decimals (a millimetre, far
below the model's error: decimetres at 1 s). Full float64 digits made a 200-track stream answer
1.6 MB; rounded it is 0.7 MB, which a client parses in 9.5 ms rather than 21.5 ms (json.loads,
measured here), and the times read 0.3 rather than 0.30000000000000004. Probabilities are not
rounded."""


def _rounded(values: np.ndarray) -> list:
    """values rounded to ANSWER_DECIMALS, as nested lists; + 0.0 turns a rounded -0.0 into 0.0."""
    return (values.round(ANSWER_DECIMALS) + 0.0).tolist()


def prediction_dicts(
    track_ids: Sequence[str], history_steps: np.ndarray, predictions: Predictions, compact: bool = False
) -> list[dict[str, Any]]:
    """One TrackPrediction dict per track, in the given order (compact: CompactTrackPrediction,
    without `trajectory`).

    history_steps: (N,) int, the steps of history each track was predicted from (Scene.history_steps);
    predictions: probabilities (N, 3), mode_x / mode_y (N, 3, H) m in INTENTIONS order, time_s (H,);
    with spreads, sigma_x / sigma_y (N, 3, H) m (and rho_xy in world coordinates), which every
    mode then carries; without, those keys are absent.
    """
    # Most probable first; a stable sort keeps the contract's class order between equal ones.
    order = np.argsort(-predictions.probabilities, axis=1, kind="stable").tolist()
    probabilities = predictions.probabilities.tolist()
    mode_x = _rounded(predictions.mode_x)
    mode_y = _rounded(predictions.mode_y)
    t = _rounded(predictions.time_s)
    steps = np.asarray(history_steps).tolist()
    # Per track and mode, the spread keys to add: {name: (3, H) lists}, empty without spreads.
    # Bounded before rounding so that a client can always invert the covariance: no sigma rounds to
    # 0 and no correlation to +-1 (a world sigma 45 x the other one at 45 degrees would).
    resolution = 10.0**-ANSWER_DECIMALS
    spread_arrays = {
        name: _rounded(bound(values))
        for name, values, bound in (
            ("sigma_x", predictions.sigma_x, lambda v: np.maximum(v, resolution)),
            ("sigma_y", predictions.sigma_y, lambda v: np.maximum(v, resolution)),
            ("rho_xy", predictions.rho_xy, lambda v: np.clip(v, resolution - 1.0, 1.0 - resolution)),
        )
        if values is not None
    }
    out = []
    for i, track_id in enumerate(track_ids):
        p, xs, ys = probabilities[i], mode_x[i], mode_y[i]
        spreads = [{name: values[i][k] for name, values in spread_arrays.items()} for k in range(len(INTENTIONS))]
        modes = [
            {"intention": INTENTIONS[k], "probability": p[k], "x": xs[k], "y": ys[k], **spreads[k]} for k in order[i]
        ]
        prediction = {
            "track_id": track_id,
            "history_steps": steps[i],
            "intention": dict(zip(INTENTIONS, p, strict=True)),
        }
        if not compact:
            best = order[i][0]
            # The spreads go with the modes only: modes[0] is this trajectory's, with them. Sent
            # here too they were 100 more numbers per track to render and send
            # (docs/PERFORMANCE.md, "Spreads: what they cost").
            prediction["trajectory"] = {"t": t, "x": xs[best], "y": ys[best]}
        prediction["modes"] = modes
        out.append(prediction)
    return out


HORIZON_T = [round(DT_S * (k + 1), ANSWER_DECIMALS) for k in range(HORIZON_STEPS)]
"""s after the last observed step, as every answer's trajectory.t (Predictions.time_s, rounded)."""


class PieceRenderer:
    """An answer rendered piece by piece: the batcher renders each batch's rows on the worker
    thread that predicted them, while the other workers still run the networks on theirs, and
    joins the pieces once the last one is done (app/batcher.py). Rendering a 200-track answer
    took 15-18 ms here, most of a 10 Hz frame's budget if done after the last batch.

    Called with every row's predictions at once (a lone request run inline, a scene on several
    roads), it renders the same bytes in one go. convert: applied to each piece's predictions
    first (world coordinates: app.world.predictions_to_world)."""

    def __init__(
        self,
        track_ids: Sequence[str],
        history_steps: np.ndarray,
        convert: Callable[[Predictions], Predictions] | None = None,
        compact: bool = False,
    ):
        self.track_ids = tuple(track_ids)  # (N,)
        self.history_steps = np.asarray(history_steps)  # (N,) int
        self.convert = convert
        self.compact = compact

    def rows(self, rows: slice, predictions: Predictions) -> bytes:
        """The JSON of rows `rows` (a contiguous slice of the N tracks), whose predictions these
        are, as comma-separated TrackPrediction objects (an array's inside)."""
        if self.convert is not None:
            predictions = self.convert(predictions)
        dicts = prediction_dicts(self.track_ids[rows], self.history_steps[rows], predictions, self.compact)
        return to_json(dicts)[1:-1]

    def whole(self, pieces: Sequence[bytes]) -> bytes:
        """The answer from every row's pieces, in row order."""
        raise NotImplementedError

    def __call__(self, predictions: Predictions) -> bytes:
        return self.whole([self.rows(slice(0, len(self.track_ids)), predictions)])


class PredictResponseRenderer(PieceRenderer):
    """The POST /v1/predict body (PredictResponse), piece by piece."""

    def __init__(self, model: dict[str, str], track_ids: Sequence[str], history_steps: np.ndarray, **kwargs: Any):
        super().__init__(track_ids, history_steps, **kwargs)
        self.model = model

    def whole(self, pieces: Sequence[bytes]) -> bytes:
        return b'{"model":' + to_json(self.model) + b',"predictions":[' + b",".join(pieces) + b"]}"


class StreamAnswerRenderer(PieceRenderer):
    """One frame's answer on WS /v1/stream (StreamAnswer, or compact CompactStreamAnswer), piece by piece."""

    def __init__(
        self, t: float, track_ids: Sequence[str], history_steps: np.ndarray, warming_up: Sequence[str], **kwargs: Any
    ):
        super().__init__(track_ids, history_steps, **kwargs)
        self.t = t
        self.warming_up = list(warming_up)

    def whole(self, pieces: Sequence[bytes]) -> bytes:
        head = b'{"t":' + to_json(self.t)
        if self.compact:
            head += b',"horizon_t":' + to_json(HORIZON_T)
        return head + b',"predictions":[' + b",".join(pieces) + b'],"warming_up":' + to_json(self.warming_up) + b"}"
