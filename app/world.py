"""Roads in world coordinates, for the service: a request's or a stream's `road` checked into the
core's reference line, world histories into its road frame, predictions back out.

The model runs unchanged in the road frame (app/core/reference_line.py builds it); this module
turns the core's refusals into 422s that name the field, and remembers the last few roads it
checked, so that a client sending the same road with every request pays for its checks once.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from typing import TypeVar

import numpy as np

from app.core import road as road_geometry
from app.core.reference_line import INSIDE, ReferenceLine, ReferenceLineError, band_of
from app.errors import InvalidInput
from app.predictor import Predictions
from app.schemas import Road

T = TypeVar("T")

ROAD_CACHE_SIZE = 32
"""Checked roads kept. Building one (its index and the self-overlap check) costs 1 to 2 ms for a
few hundred points, about 20 ms for 5,000; converting one history, some 50 microseconds."""


@dataclass(frozen=True, eq=False)
class WorldRoad:
    """A checked road: its reference line's frame and the lane markings measured from it."""

    line: ReferenceLine
    markings: np.ndarray | None  # (M,) m validated, or None for the model's road
    given: Road  # as the client sent it, to tell a repeat from another road


@lru_cache(maxsize=ROAD_CACHE_SIZE)
def _checked(
    points: tuple[tuple[float, float], ...], markings: tuple[float, ...], given_markings: bool
) -> tuple[ReferenceLine, np.ndarray | None]:
    """(line, markings or None) of a road, its markings the road's own or (given_markings False)
    the model's. Keyed by the values as parsed: hashing them costs a fifth of making arrays of
    them. Refusals raise RoadGeometryError (a ReferenceLineError for the line), never cached."""
    m = road_geometry.validate_markings(markings)
    line = ReferenceLine(np.asarray(points, dtype=np.float64).reshape(-1, 2), *band_of(m))
    return line, (m if given_markings else None)


def check_road(road: Road, default_markings: np.ndarray, field: str = "road") -> WorldRoad:
    """The road of a request or a stream, checked; InvalidInput naming `field`'s bad part."""
    given = road.lane_markings is not None
    markings = tuple(road.lane_markings) if given else tuple(default_markings.tolist())
    try:
        line, checked_markings = _checked(tuple(road.reference_line), markings, given)
    except ReferenceLineError as exc:
        where = f"{field}.{exc.field}"
        raise InvalidInput(f"{where}: {exc}", field=where) from exc
    except road_geometry.RoadGeometryError as exc:  # the markings (the model's are valid)
        raise InvalidInput(f"{field}.lane_markings: {exc}", field=f"{field}.lane_markings") from exc
    return WorldRoad(line=line, markings=checked_markings, given=road)


def histories_to_road(
    road: WorldRoad,
    x: np.ndarray,
    y: np.ndarray,
    default_markings: np.ndarray,
    track_ids: list[str],
    field: str = "tracks",
) -> tuple[np.ndarray, np.ndarray]:
    """World histories x, y (N, T) m as (lateral, longitudinal) (N, T) m in the road frame.

    NaN positions (a context track's steps before it was seen, field "context") stay NaN. Raises
    InvalidInput for the first position that has no road position or lies off the road: naming
    `road.reference_line` when the line is at fault (it does not reach that far, or overlaps
    itself there), else `{field}[i]`; track_id is set either way, and the step is counted in the
    positions the client sent."""
    seen = np.isfinite(x) & np.isfinite(y)
    if seen.all():  # every track's whole history: no copies
        points = road.line.to_road(x, y)
        d, s, status = points.d, points.s, points.status
    else:
        flat = road.line.to_road(x[seen], y[seen])
        d, s = np.full(x.shape, np.nan), np.full(x.shape, np.nan)
        status = np.full(x.shape, INSIDE, dtype=flat.status.dtype)
        d[seen], s[seen], status[seen] = flat.d, flat.s, flat.status
    markings = default_markings if road.markings is None else road.markings
    bad = status != INSIDE
    bad |= road_geometry.off_road(d, markings)  # False where d is NaN: unseen, or refused just above
    if bad.any():
        i, k = (int(v) for v in np.argwhere(bad)[0])
        message, at_fault = _refusal(road, d[i, k], float(x[i, k]), float(y[i, k]), markings)
        step = k - int(np.count_nonzero(~seen[i]))  # seen steps are a suffix: the index in what was sent
        where = f"{field}[{i}]"
        refused = "road.reference_line" if at_fault else where
        subject = f"{where} at step {step}" if at_fault else f"step {step}"
        raise InvalidInput(
            f"{refused}: {subject}, ({x[i, k]:.2f}, {y[i, k]:.2f}) m, {message}",
            field=refused,
            track_id=track_ids[i],
        )
    return d, s


def samples_to_road(
    road: WorldRoad, x: np.ndarray, y: np.ndarray, markings: np.ndarray
) -> tuple[np.ndarray, np.ndarray, dict[int, str]]:
    """One stream frame's world positions x, y (R,) m as (lateral, longitudinal) (R,) m, and the
    reason each refused sample (no road position, or off the road) was refused, by index."""
    points = road.line.to_road(x, y)
    bad = (points.status != INSIDE) | road_geometry.off_road(points.d, markings)
    reasons = {int(i): _refusal(road, points.d[i], float(x[i]), float(y[i]), markings)[0] for i in np.flatnonzero(bad)}
    return points.d, points.s, reasons


def _refusal(road: WorldRoad, d: float, x: float, y: float, markings: np.ndarray) -> tuple[str, bool]:
    """(why the world point (x, y) m with road offset d m is refused, whether the line is at fault)."""
    if np.isfinite(d):  # it has a road position: off the road
        return (
            f"is {d:.2f} m from the reference line, outside the road [{markings[0]:.2f}, {markings[-1]:.2f}] m "
            f"(margin {road_geometry.OFF_ROAD_MARGIN_M} m)",
            False,
        )
    reason, words = road.line.describe(x, y)
    if reason in ("before", "after"):
        return words + ": the line must cover every history", True
    return words, reason == "overlap"


def predictions_to_world(road: WorldRoad, predictions: Predictions) -> Predictions:
    """Predictions in the road frame (mode_x lateral, mode_y longitudinal) as world positions;
    spreads, if any, as world standard deviations and the x-y correlation (to first order: the
    road-frame Gaussian carried by the frame's derivatives at each predicted point)."""
    s, d = predictions.mode_y, predictions.mode_x
    x, y = road.line.to_world(s, d)
    if predictions.sigma_x is None or predictions.sigma_y is None:
        return Predictions(probabilities=predictions.probabilities, mode_x=x, mode_y=y, time_s=predictions.time_s)
    along, across = road.line.world_axes(s, d)  # (N, 3, H, 2) each
    sigma_s, sigma_d = predictions.sigma_y[..., None], predictions.sigma_x[..., None]
    a, c = along * sigma_s, across * sigma_d  # the covariance's two factors: cov = a a^T + c c^T
    var_x = a[..., 0] ** 2 + c[..., 0] ** 2
    var_y = a[..., 1] ** 2 + c[..., 1] ** 2
    cov_xy = a[..., 0] * a[..., 1] + c[..., 0] * c[..., 1]
    sigma_x, sigma_y = np.sqrt(var_x), np.sqrt(var_y)
    with np.errstate(invalid="ignore", divide="ignore"):
        rho = np.where(sigma_x * sigma_y > 0, cov_xy / (sigma_x * sigma_y), 0.0)
    return Predictions(
        probabilities=predictions.probabilities,
        mode_x=x,
        mode_y=y,
        time_s=predictions.time_s,
        sigma_x=sigma_x,
        sigma_y=sigma_y,
        rho_xy=np.clip(rho, -1.0, 1.0),
    )
