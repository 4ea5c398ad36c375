"""World coordinates <-> the contract's road-aligned frame, along a reference line.

The contract wants x lateral (m, growing to the right) and y longitudinal (m, along the direction
of travel) on straight, parallel lane lines. A perception stack has positions in a world frame
(m, right-handed, y to the left of x as in ROS) on roads that curve. A reference line, a polyline
of world points along the direction of travel, links the two: a world point's road coordinates
are (d, s), s its arc length along the line from its first point (the contract's y) and d its
signed offset, positive to the right of the direction of travel (the contract's x, so lane
markings read as they always have). The line is taken as given, straight between its points:
on a curve of radius R, points L apart stand off the arc by L^2 / (8 R) (2.5 cm for 10 m on
500 m), so curves should be sampled every few metres.

The construction, and why not the nearest segment. Projecting a point onto its nearest segment
jumps at every vertex: outside a bend a whole wedge of points projects onto the vertex itself (s
stands still while the point moves), inside a bend two segments claim the same points. Here each
segment i owns a quadrilateral between the *miter lines* at its two ends, the bisectors of the
vertex angles, across a lateral band d_min..d_max:

    world(i, u, d) = (1 - u) (P_i + d M_i) + u (P_i+1 + d M_i+1),   0 <= u <= 1,
    s = s_i + u L_i,

with M_k the miter vector at vertex k, scaled so that its component along either neighbouring
segment's unit normal is 1 (M = (n_a + n_b) / (1 + n_a . n_b); the segment's own normal at the
two ends of the line). So the offset line at d is the segment's parallel at distance d: a point's
d is its exact signed distance from its segment's line, and its s runs linearly along that
parallel from s_i on one miter line to s_i+1 on the next. Neighbouring quadrilaterals share their
miter line, so the frame is continuous across vertices, with no gap outside a bend and no overlap
inside it; its inverse (world -> road) is closed form, linear in the point. As in any Frenet
frame, s runs slower than the world distance outside a bend and faster inside it (outer lanes are
longer): by 1 / (1 + d / R), here spread evenly over each segment, so that a vertex's turn
stretches s along both of its segments (a reason more to sample curves finely). Like any Frenet
frame it is one-to-one only in a band narrower than the curvature radius, which the checks below
make sure of: an offset segment may shrink to no less than MIN_STRETCH of its length inside a bend,
and the band must not overlap itself anywhere along the line (a loop, a crossing, a hairpin).

Beyond its ends the line is continued straight along its first and last segments, for the
predicted futures only: a history must lie within the line (ReferenceLine.to_road marks points
outside it).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from app.core.box_grid import BoxGrid
from app.core.road import RoadGeometryError

MAX_POINTS = 5000
"""Most points in a reference line: 5 km at 1 m spacing, or a whole motorway at coarser spacing.
Bounds the work of one request (checking the line is linear in its points and length)."""

MAX_LENGTH_M = 100_000.0
"""Longest reference line, m. The checks sample the line every half band width; 100 km is more
than any sensor sees and keeps that bounded."""

MIN_SEGMENT_M = 0.01
"""Consecutive points closer than this (1 cm) are a repeated point: they have no direction."""

MAX_TURN_DEG = 90.0
"""Largest turn of the line at one point. A road turns a few degrees between points sampled a few
metres apart; a turn past a right angle at one point is a line that folds back on itself."""

BAND_MARGIN_M = 7.5
"""How far beyond the outer lane markings the road frame reaches, m: two lane widths. A track up
to that far out is placed in the frame (and then refused as off the road by app.core.road if it is
more than OFF_ROAD_MARGIN_M past the markings); further out it is too far from the line to have a
road position at all. The curvature and self-overlap checks hold over this whole band."""

MIN_STRETCH = 0.5
"""Inside a bend the offset lines shrink by (1 - d / R); at most to half their length, i.e. the
curvature radius must be at least twice the band's reach on the inner side, so that the frame
stays well conditioned (at R = d it would fold into a point)."""

MAX_POINTS_PER_BAND = 200
"""Most points within any stretch of the line as long as its road frame is wide (d_max - d_min):
a point every 13 cm at the least for the narrowest band (three lanes around the line, 26 m), a
tenth of the spacing a map needs. Every point within reach is a segment each position is tested
against (app.core.box_grid), so this bounds the work per position: a line of 5,000 points 1 cm
apart would cost a 1,024-track request seconds."""

U_EPS = 1e-9
"""Tolerance on the fraction along a segment: a point on a shared miter line belongs to both of
its quadrilaterals despite rounding, so that none falls between them."""

GRID_STRIPS = 4
"""Strips across the band that the index cuts each segment's quadrilateral into, and cells per
band width (see _build_grid): a point then meets about a band width of line's segments, not two."""

MAX_PAIRS = 1 << 16
"""Most (point, candidate segment) pairs worked on at once: bounds memory on dense lines, and keeps
the arrays of one pass within a core's cache (1 << 20 pairs at once ran 4 times slower)."""

S_TOL_M = 1e-6
"""Two road positions of one point further apart than this along the line are two different
places: the band overlaps itself there."""

INSIDE, OUTSIDE, AMBIGUOUS = 0, 1, 2
"""Status of a converted point: in the frame; outside it (beyond the band or the line's ends);
where the band overlaps itself (the constructor refuses such lines; this is the safety net for
an overlap smaller than its samples)."""


class ReferenceLineError(RoadGeometryError):
    """A reference line that describes no road frame; field names the bad part of it."""

    def __init__(self, message: str, field: str = "reference_line"):
        super().__init__(message, field=field)


def band_of(markings: np.ndarray) -> tuple[float, float]:
    """(d_min, d_max) m, the lateral band the road frame of a road with these markings (M,) m
    spans: the outer markings and BAND_MARGIN_M beyond, and always the line itself."""
    return min(float(markings[0]) - BAND_MARGIN_M, 0.0), max(float(markings[-1]) + BAND_MARGIN_M, 0.0)


@dataclass(frozen=True)
class RoadPoints:
    """Points in the road frame; every array has the shape of the world points given."""

    s: np.ndarray  # m, arc length along the line (the contract's y); NaN where status != INSIDE
    d: np.ndarray  # m, signed offset, positive to the right (the contract's x); NaN likewise
    status: np.ndarray  # int8, INSIDE / OUTSIDE / AMBIGUOUS


class ReferenceLine:
    """A checked reference line and its road frame over the band d_min..d_max (m).

    points: (P, 2) world [x, y] m, along the direction of travel. Raises ReferenceLineError (its
    field names the point, e.g. 'reference_line[7]') for a line that is no road frame.
    """

    def __init__(self, points, d_min: float, d_max: float):
        if not (math.isfinite(d_min) and math.isfinite(d_max) and d_min <= 0.0 <= d_max and d_min < d_max):
            raise ValueError(f"the band must contain the line: need d_min <= 0 <= d_max, got {d_min}, {d_max}")
        self.d_min, self.d_max = float(d_min), float(d_max)
        p = _checked_points(points)
        edge, seg_len, tangent, cos_turn = _segments(p)
        _check_spacing(seg_len, self.d_max - self.d_min)
        _check_turns(tangent, cos_turn)
        normal = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)  # right of the direction of travel
        miter = np.empty_like(p)
        miter[0], miter[-1] = normal[0], normal[-1]
        miter[1:-1] = (normal[:-1] + normal[1:]) / (1.0 + cos_turn)[:, None]

        self.points = p  # (P, 2) m
        self.tangent = tangent  # (S, 2) unit, S = P - 1 segments
        self.normal = normal  # (S, 2) unit, to the right
        self.miter = miter  # (P, 2), M . n = 1 for each neighbouring segment's normal n
        self.seg_len = seg_len  # (S,) m
        self.s_at = np.concatenate(([0.0], np.cumsum(seg_len)))  # (P,) m, arc length at each point
        # Components of the miter vectors at either end of each segment along it: the offset
        # segment at d runs from s_i's miter line to s_i+1's and is L + d (m1 - m0) long.
        self._m0 = np.sum(miter[:-1] * tangent, axis=1)  # (S,)
        self._m1 = np.sum(miter[1:] * tangent, axis=1)  # (S,)
        # What the forward conversion gathers per candidate, as contiguous arrays (S,).
        self._px0, self._py0 = np.ascontiguousarray(p[:-1, 0]), np.ascontiguousarray(p[:-1, 1])
        self._tx, self._ty = np.ascontiguousarray(tangent[:, 0]), np.ascontiguousarray(tangent[:, 1])
        self._dm = self._m1 - self._m0
        self._len, self._s0 = seg_len, np.ascontiguousarray(self.s_at[:-1])
        # ... and the inverse, packed so that one gather fetches it all: per segment P_i, M_i,
        # E_i = P_i+1 - P_i, M_i+1 - M_i, s_i and 1 / L_i. Two straight segments of 1 m with the
        # end normals for miters (so M does not change along them) continue the line before its
        # first point and past its last; linear in u, they reach any s.
        head = [*(p[0] - tangent[0]), *normal[0], *tangent[0], 0.0, 0.0, -1.0, 1.0]
        tail = [*p[-1], *normal[-1], *tangent[-1], 0.0, 0.0, self.s_at[-1], 1.0]
        body = np.concatenate(
            [p[:-1], miter[:-1], edge, miter[1:] - miter[:-1], self.s_at[:-1, None], 1.0 / seg_len[:, None]], axis=1
        )
        self._inverse = np.vstack([head, body, tail])  # (S + 2, 10)
        self._inverse_s = self._inverse[:, 8].copy()  # (S + 2,) m, where each row starts
        self._check_curvature()
        self._grid = self._build_grid()
        self._chunk_points = max(1, MAX_PAIRS // self._grid.max_per_cell)
        self._check_no_overlap()

    @property
    def length(self) -> float:
        """Arc length of the whole line, m."""
        return float(self.s_at[-1])

    # world -> road ---------------------------------------------------------------------------

    def to_road(self, x, y) -> RoadPoints:
        """World points x, y (any one shape, m) in the road frame; see RoadPoints."""
        x = np.asarray(x, dtype=np.float64)
        y = np.asarray(y, dtype=np.float64)
        if x.shape != y.shape:
            raise ValueError(f"x has shape {x.shape} but y has {y.shape}")
        px, py = x.reshape(-1), y.reshape(-1)
        chunk = self._chunk_points
        if px.size <= chunk:
            s, d, status = self._to_road_flat(px, py)
        else:  # in chunks, so that the (points, candidates) arrays stay bounded on dense lines
            parts = [self._to_road_flat(px[i : i + chunk], py[i : i + chunk]) for i in range(0, px.size, chunk)]
            s, d, status = (np.concatenate(column) for column in zip(*parts, strict=True))
        return RoadPoints(s=s.reshape(x.shape), d=d.reshape(x.shape), status=status.reshape(x.shape))

    def _to_road_flat(self, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, d, status), each (P,), of world points px, py (P,) m."""
        seg, u, d, held = self._candidates(px, py)
        rows = np.arange(px.size)
        first = held.argmax(axis=1)  # the first candidate holding each point (0 if none does)
        seg1 = seg[rows, first]
        s = self._s0[seg1] + np.minimum(np.maximum(u[rows, first], 0.0), 1.0) * self._len[seg1]
        d = d[rows, first]
        count = held.sum(axis=1)
        status = np.where(count == 0, OUTSIDE, INSIDE).astype(np.int8)
        # Neighbouring quadrilaterals meet on their shared miter line and never overlap, so a
        # point held twice lies on that line, between two neighbours, at one s and d. Held by
        # segments further apart, it lies where the band overlaps itself: the constructor's check
        # samples every half band width, and this catches what falls between its samples.
        twice = np.flatnonzero(count > 1)
        if twice.size:
            both = held[twice]
            spread = np.where(both, seg[twice], -1).max(axis=1) - np.where(both, seg[twice], self._len.size).min(axis=1)
            status[twice[spread > 1]] = AMBIGUOUS
        ok = status == INSIDE
        return np.where(ok, s, np.nan), np.where(ok, d, np.nan), status

    def _candidates(self, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, ...]:
        """(segment, u, d, held), each (P, K): for world points px, py (P,) m and each of up to K
        candidate segments (app.core.box_grid), the point's fraction u along that segment's
        quadrilateral and its offset d, and whether the quadrilateral holds it at all."""
        seg, held = self._grid.candidates(px, py)
        rx = px[:, None] - self._px0[seg]
        ry = py[:, None] - self._py0[seg]
        tx, ty = self._tx[seg], self._ty[seg]
        d = rx * ty - ry * tx  # along the right normal (ty, -tx)
        m0 = self._m0[seg]
        # The denominator, the offset segment's length, is > 0 inside the band (MIN_STRETCH);
        # outside it, where it may be 0, held is False whatever u is.
        with np.errstate(divide="ignore", invalid="ignore"):
            u = (rx * tx + ry * ty - d * m0) / (self._len[seg] + d * self._dm[seg])
        held &= (d >= self.d_min) & (d <= self.d_max) & (u >= -U_EPS) & (u <= 1.0 + U_EPS)
        return seg, u, d, held

    # road -> world ---------------------------------------------------------------------------

    def to_world(self, s, d) -> tuple[np.ndarray, np.ndarray]:
        """Road coordinates s, d (any one shape, m) in world coordinates (x, y), of that shape.

        Defined for any s and d: beyond the line's ends it is continued straight along its first
        and last segments; outside the band the formula goes on (one-to-one only inside it)."""
        t, u, d = self._inverse_terms(s, d)
        xy = t[..., 0:2] + d * t[..., 2:4] + u * (t[..., 4:6] + d * t[..., 6:8])
        return xy[..., 0], xy[..., 1]

    def world_axes(self, s, d) -> tuple[np.ndarray, np.ndarray]:
        """The derivatives of to_world at road points s, d (any one shape, m): (along, across),
        each (..., 2), d(x, y)/ds and d(x, y)/dd, unitless.

        They carry a small road-frame displacement into the world's: a Gaussian of standard
        deviations (sigma_s, sigma_d) on the road has, to first order, the world covariance
        sigma_s^2 along along^T + sigma_d^2 across across^T. On a straight line they are the
        unit tangent and normal; on a bend they stretch or shrink off the line, as the frame does.
        """
        t, u, d = self._inverse_terms(s, d)
        along = t[..., 9][..., None] * (t[..., 4:6] + d * t[..., 6:8])
        across = t[..., 2:4] + u * t[..., 6:8]
        return along, across

    def _inverse_terms(self, s, d) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """For road points s, d (any one shape, m): each one's segment row of the inverse table
        (..., 10), its fraction u along that segment (..., 1) and d (..., 1)."""
        s = np.asarray(s, dtype=np.float64)
        d = np.asarray(d, dtype=np.float64)
        s, d = np.broadcast_arrays(s, d)
        seg = np.maximum(np.searchsorted(self._inverse_s, s, side="right") - 1, 0)  # row 0 for s before it
        t = self._inverse[seg]
        return t, ((s - t[..., 8]) * t[..., 9])[..., None], d[..., None]

    def _world(self, seg: np.ndarray, u: np.ndarray, d: np.ndarray) -> np.ndarray:
        """(..., 2) world points at fraction u along segment seg and offset d (module docstring):
        P_i + d M_i + u (E_i + d (M_i+1 - M_i)), E_i = P_i+1 - P_i."""
        t = self._inverse[seg + 1]  # row 0 is the straight continuation before the line
        u, d = u[..., None], d[..., None]
        return t[..., 0:2] + d * t[..., 2:4] + u * (t[..., 4:6] + d * t[..., 6:8])

    # words for refusals ----------------------------------------------------------------------

    def describe(self, x: float, y: float) -> tuple[str, str]:
        """Why the world point (x, y) m has no single road position: (reason, words), the reason
        one of 'overlap', 'before', 'after' (the line's ends), 'far' (outside the band). For
        refusals only: it tests every segment."""
        seg, u, _, held = self._candidates(np.array([float(x)]), np.array([float(y)]))
        s = (self.s_at[seg] + np.clip(u, 0.0, 1.0) * self.seg_len[seg])[held]
        if s.size and np.ptp(seg[held]) > 1:
            return "overlap", (
                f"lies where the line's road frame overlaps itself (arc lengths {s.min():.1f} and {s.max():.1f} m): "
                "the line must not cross or come back near itself"
            )
        r = np.array([x, y]) - self.points[:-1]  # (S, 2)
        along = np.sum(r * self.tangent, axis=1)
        offset = r[:, 0] * self.tangent[:, 1] - r[:, 1] * self.tangent[:, 0]
        u = np.clip(along / self.seg_len, 0.0, 1.0)
        gap = np.hypot(*(r - u[:, None] * (self.points[1:] - self.points[:-1])).T)
        nearest = int(np.argmin(gap))
        in_band = self.d_min <= offset[nearest] <= self.d_max
        if nearest == 0 and along[0] < 0 and in_band:
            return "before", f"lies {-along[0]:.1f} m before the reference line's first point"
        if nearest == self.seg_len.size - 1 and along[-1] > self.seg_len[-1] and in_band:
            return "after", f"lies {along[-1] - self.seg_len[-1]:.1f} m past the reference line's last point"
        side = "right" if offset[nearest] > 0 else "left"
        return "far", (
            f"is {gap[nearest]:.1f} m to the {side} of the reference line, outside the band from "
            f"{self.d_min:.1f} to {self.d_max:.1f} m across it that the road frame spans (the lane markings and "
            f"{BAND_MARGIN_M} m beyond)"
        )

    # checks and the index --------------------------------------------------------------------

    def _check_curvature(self) -> None:
        curvature = (self._m1 - self._m0) / self.seg_len  # (S,) 1/m, > 0 where the line turns left
        stretch = np.minimum(1.0 + self.d_min * curvature, 1.0 + self.d_max * curvature)
        bad = np.flatnonzero(stretch < MIN_STRETCH)
        if bad.size == 0:
            return
        i = int(bad[0])
        a, b = i, i + 1
        left = curvature[i] > 0  # the inner side of a left bend is the left, where d < 0
        reach = -self.d_min if left else self.d_max
        raise ReferenceLineError(
            f"the line bends too sharply between reference_line[{a}] and reference_line[{b}]: a radius of about "
            f"{1.0 / abs(curvature[i]):.1f} m, but its road frame reaches {reach:.1f} m to the "
            f"{'left' if left else 'right'} (the lane markings and {BAND_MARGIN_M} m beyond), which needs a radius "
            f"of at least {reach / (1.0 - MIN_STRETCH):.1f} m there",
            field=f"reference_line[{b}]",
        )

    def _build_grid(self) -> BoxGrid:
        """Each segment's quadrilateral as boxes: cut along the segment into pieces no longer than
        a cell, and across the band into GRID_STRIPS strips, so that the boxes of a line lying
        diagonally in the world stay close to the quadrilaterals (one box around a long thin
        quadrilateral at 45 degrees covers a square the size of the whole band)."""
        cell = (self.d_max - self.d_min) / GRID_STRIPS
        curvature = (self._m1 - self._m0) / self.seg_len
        longest = self.seg_len * np.maximum(1.0 + self.d_min * curvature, 1.0 + self.d_max * curvature)
        pieces = np.maximum(1, np.ceil(longest / cell)).astype(np.int64)  # (S,)
        seg = np.repeat(np.arange(self.seg_len.size), pieces)
        j = np.arange(seg.size) - np.repeat(np.cumsum(pieces) - pieces, pieces)
        u0, u1 = j / pieces[seg], (j + 1) / pieces[seg]
        edges = np.linspace(self.d_min, self.d_max, GRID_STRIPS + 1)
        lo, hi = [], []
        for d0, d1 in zip(edges[:-1], edges[1:], strict=True):
            corners = np.stack([self._world(seg, u, np.full(seg.size, d)) for u in (u0, u1) for d in (d0, d1)])
            lo.append(corners.min(axis=0))
            hi.append(corners.max(axis=0))
        owner = np.tile(seg, GRID_STRIPS)
        return BoxGrid(np.concatenate(lo), np.concatenate(hi), owner, self.seg_len.size, cell)

    def _check_no_overlap(self) -> None:
        """Samples the band (its edges, the line and between) every half band width along the
        line and refuses the line if any sample has a second road position far along the line:
        a loop, a crossing, or a line coming back within the band's width of itself."""
        spacing = 0.5 * (self.d_max - self.d_min)
        along = np.append(np.arange(0.0, self.length, spacing), self.length)  # and the line's last point
        seg = np.clip(np.searchsorted(self.s_at, along, side="right") - 1, 0, self.seg_len.size - 1)
        u = (along - self.s_at[seg]) / self.seg_len[seg]
        across = np.unique(np.append(np.linspace(self.d_min, self.d_max, 5), 0.0))
        seg_s = np.tile(seg, across.size)
        u_s = np.tile(u, across.size)
        d_s = np.repeat(across, seg.size)
        xy = self._world(seg_s, u_s, d_s)
        own_s = self.s_at[seg_s] + u_s * self.seg_len[seg_s]
        for start in range(0, own_s.size, self._chunk_points):  # bounded memory, as in to_road
            part = slice(start, start + self._chunk_points)
            cand, u_c, _, held = self._candidates(xy[part, 0], xy[part, 1])
            s = self.s_at[cand] + np.clip(u_c, 0.0, 1.0) * self.seg_len[cand]
            clash = np.argwhere(held & (np.abs(s - own_s[part, None]) > S_TOL_M))
            if clash.size:
                p, k = clash[0]
                self._refuse_overlap(float(own_s[part][p]), float(s[p, k]))

    def _refuse_overlap(self, s_a: float, s_b: float) -> None:
        """Refuses a line whose band holds one place at arc lengths s_a and s_b (m)."""
        s1, s2 = sorted((s_a, s_b))
        i1, i2 = (int(np.searchsorted(self.s_at, v)) for v in (s1, s2))
        raise ReferenceLineError(
            f"the line comes back near itself: its road frame (from {self.d_min:.1f} to {self.d_max:.1f} m across "
            f"it: the lane markings and {BAND_MARGIN_M} m beyond) overlaps itself between arc lengths {s1:.1f} m "
            f"(near reference_line[{i1}]) and {s2:.1f} m (near reference_line[{i2}]); a reference line must not "
            "cross itself or come back within that width of itself"
        )


def _checked_points(points) -> np.ndarray:
    try:
        p = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ReferenceLineError(f"reference line must be a list of [x, y] points: {exc}") from exc
    if p.ndim != 2 or p.shape[1] != 2:
        raise ReferenceLineError(f"reference line must be a list of [x, y] points, got shape {p.shape}")
    if len(p) < 2:
        raise ReferenceLineError(f"reference line needs at least 2 points, got {len(p)}")
    if len(p) > MAX_POINTS:
        raise ReferenceLineError(f"reference line has {len(p)} points, at most {MAX_POINTS}")
    finite = np.all(np.isfinite(p), axis=1)
    if not finite.all():
        k = int(np.argmin(finite))
        raise ReferenceLineError(f"reference_line[{k}] is not finite: {p[k].tolist()}", field=f"reference_line[{k}]")
    return p


def _segments(p: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(edge (S, 2) m, length (S,) m, unit tangent (S, 2), cos of the turn at each inner point
    (S - 1,)) of the polyline p (P, 2) m, S = P - 1; lengths may be 0 (checked after)."""
    edge = np.diff(p, axis=0)
    length = np.hypot(edge[:, 0], edge[:, 1])
    with np.errstate(divide="ignore", invalid="ignore"):  # a repeated point: refused by _check_spacing
        tangent = edge / length[:, None]
    return edge, length, tangent, np.sum(tangent[:-1] * tangent[1:], axis=1)


def _check_spacing(seg_len: np.ndarray, band_m: float) -> None:
    """Refuses repeated points, lines too long, and lines too dense for a road frame band_m wide."""
    short = np.flatnonzero(seg_len < MIN_SEGMENT_M)
    if short.size:
        k = int(short[0]) + 1
        raise ReferenceLineError(
            f"reference_line[{k}] repeats reference_line[{k - 1}]: {seg_len[k - 1]:.3g} m apart, at least "
            f"{MIN_SEGMENT_M} m between consecutive points",
            field=f"reference_line[{k}]",
        )
    if seg_len.sum() > MAX_LENGTH_M:
        km = seg_len.sum() / 1000
        raise ReferenceLineError(f"reference line is {km:.1f} km long, at most {MAX_LENGTH_M / 1000:g} km")
    # Along the line, so that the rule is the same however the line lies in the world.
    s_at = np.concatenate(([0.0], np.cumsum(seg_len)))
    within = np.searchsorted(s_at, s_at + band_m, side="right") - np.arange(s_at.size)
    k = int(np.argmax(within))
    if within[k] > MAX_POINTS_PER_BAND:
        raise ReferenceLineError(
            f"reference line too dense: {within[k]} points within {band_m:.1f} m along it from reference_line[{k}] "
            f"on, at most {MAX_POINTS_PER_BAND} (a point every {band_m / MAX_POINTS_PER_BAND:.2f} m; one every "
            "0.5 to 2 m follows any road)",
            field=f"reference_line[{k}]",
        )


def _check_turns(tangent: np.ndarray, cos_turn: np.ndarray) -> None:
    sin_turn = tangent[:-1, 0] * tangent[1:, 1] - tangent[:-1, 1] * tangent[1:, 0]
    turn = np.degrees(np.arctan2(sin_turn, cos_turn))  # (S - 1,), > 0 to the left
    folds = np.flatnonzero(np.abs(turn) > MAX_TURN_DEG)
    if folds.size:
        k = int(folds[0]) + 1
        raise ReferenceLineError(
            f"the line folds back at reference_line[{k}]: it turns by {abs(turn[k - 1]):.0f} degrees there, at most "
            f"{MAX_TURN_DEG:g} at one point",
            field=f"reference_line[{k}]",
        )
