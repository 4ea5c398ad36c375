"""A sparse uniform grid over axis-aligned boxes: which items may contain a point.

app.core.reference_line asks, for every point of every history, which of a reference line's
segments may hold it. Testing every segment costs points x segments (a 1,024-track request on a
5,000-point line: 256 million pairs); the grid narrows each point down to the segments whose
boxes overlap its cell. Cells are kept sparse (sorted keys of the occupied cells only), so a line
100 km long costs memory in proportion to its length, not to the area of its bounding box.

Every function is vectorised over points; nothing here knows what the items are.
"""

from __future__ import annotations

import numpy as np


class BoxGrid:
    """Items registered by boxes; `candidates` lists, per point, every item whose box may hold it.

    lo, hi: (B, 2) m, the lower and upper corners of B boxes; owner: (B,) int, the item each box
    belongs to (an item may have several boxes, e.g. the pieces of a long segment); cell_m: the
    cell's side, m. Items are ints in [0, n_items).
    """

    def __init__(self, lo: np.ndarray, hi: np.ndarray, owner: np.ndarray, n_items: int, cell_m: float):
        lo = np.asarray(lo, dtype=np.float64)
        hi = np.asarray(hi, dtype=np.float64)
        owner = np.asarray(owner, dtype=np.int64)
        if not cell_m > 0:
            raise ValueError(f"cell_m must be > 0, got {cell_m}")
        self.cell_m = float(cell_m)
        self.n_items = int(n_items)
        self.origin = lo.min(axis=0)  # (2,) m; cell (0, 0) starts here
        first = self._cell_xy(lo)  # (B, 2) int64
        last = self._cell_xy(hi)
        nx, ny = (int(n) for n in last.max(axis=0) + 1)
        self.shape = (nx, ny)  # cells along x and y
        # Keys of cells run over a grid one cell wider on every side: a query point outside the
        # grid is clipped onto that rim, whose cells hold nothing, instead of being tested for it.
        self._rim_ny = ny + 2
        self._ox, self._oy = float(self.origin[0]), float(self.origin[1])
        span = last - first + 1  # (B, 2) cells each box covers
        count = span[:, 0] * span[:, 1]
        box = np.repeat(np.arange(len(lo)), count)
        # Position of each registration within its box's block of cells, row by row.
        local = np.arange(count.sum()) - np.repeat(np.cumsum(count) - count, count)
        ix = first[box, 0] + local % span[box, 0]
        iy = first[box, 1] + local // span[box, 0]
        # One key per (cell, item); np.unique sorts by cell, then item, and drops repeats (the
        # pieces of one segment share cells).
        pairs = np.unique(((ix + 1) * self._rim_ny + iy + 1) * self.n_items + owner[box])
        cell_of_pair = pairs // self.n_items
        self._items = pairs % self.n_items  # items, grouped by cell
        self._cells, self._starts, self._counts = np.unique(cell_of_pair, return_index=True, return_counts=True)

    @property
    def max_per_cell(self) -> int:
        """Most items in one cell: the widest row `candidates` can return."""
        return int(self._counts.max())

    @property
    def registrations(self) -> int:
        """Number of (cell, item) pairs held: the grid's memory, in entries."""
        return int(self._items.size)

    def _cell_xy(self, xy: np.ndarray) -> np.ndarray:
        return np.floor((xy - self.origin) / self.cell_m).astype(np.int64)

    def candidates(self, px: np.ndarray, py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(items (P, K) int64, held (P, K) bool): row p lists the items whose boxes share point p's
        cell, padded to the longest row of this query and to at least one column (held False in
        the padding, whose items are 0). px, py: (P,) m, finite. Padded rather than ragged: a
        handful of array operations on (P, K) cost less than building ragged index arrays for the
        50 points of one history."""
        px = np.asarray(px, dtype=np.float64).ravel()
        py = np.asarray(py, dtype=np.float64).ravel()
        # Clipped as floats before the cast: a point a world away (1e300 m) lands on the rim.
        # (np.minimum / np.maximum: np.clip costs several times more on arrays this small.)
        ix = np.minimum(np.maximum(np.floor((px - self._ox) / self.cell_m), -1.0), self.shape[0])
        iy = np.minimum(np.maximum(np.floor((py - self._oy) / self.cell_m), -1.0), self.shape[1])
        key = ((ix + 1) * self._rim_ny + iy + 1).astype(np.int64)
        where = np.minimum(np.searchsorted(self._cells, key), self._cells.size - 1)
        count = np.where(self._cells[where] == key, self._counts[where], 0)
        k = np.arange(max(1, int(count.max(initial=0))))  # at least one column, if all False
        held = k < count[:, None]
        items = self._items[np.where(held, self._starts[where][:, None] + k, 0)]
        return items, held
