"""Surrounding vehicles hidden at random while training, so that a model expects missing ones.

A sensor misses vehicles (occlusion behind a truck, range, a REST client that sends one track), so
a missing neighbour must read as "not seen", never as "no vehicle there, the gap is free" learnt
from a recording that always had it. Each training batch is drawn afresh: every neighbour slot of
a window is emptied with probability slot_p, and every slot of a window with probability
scene_p (a lone track); an emptied slot reads exactly as the core writes an empty one
(gap NEIGHBOUR_RANGE_M, dv 0, seen 0) over the whole history. The lanes' existence is road
knowledge and stays.

Hiding a slot does not reveal the vehicle behind the hidden one, as a real occlusion would: the
model learns that a slot can be empty whatever is beyond it, which is the cautious reading.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from app.core.contract import NEIGHBOUR_QUANTITIES, NEIGHBOUR_RANGE_M, NEIGHBOUR_SLOTS

_PER_SLOT = len(NEIGHBOUR_QUANTITIES)
_GAP, _DV, _SEEN = (NEIGHBOUR_QUANTITIES.index(q) for q in ("gap", "dv", "seen"))


@dataclass(frozen=True)
class NeighbourHiding:
    """How often neighbours are hidden in a training batch (probabilities per window)."""

    slot_p: float = 0.2  # each of the six slots, independently
    scene_p: float = 0.1  # all six at once: the window's vehicle as a lone track

    def __post_init__(self) -> None:
        for name in ("slot_p", "scene_p"):
            if not 0.0 <= getattr(self, name) <= 1.0:
                raise ValueError(f"{name} must lie in [0, 1], got {getattr(self, name)}")

    def apply(self, surroundings: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A copy of surroundings (B, T, N_SURROUNDING) with slots hidden at random."""
        out = np.array(surroundings, dtype=np.float32, copy=True)
        batch = out.shape[0]
        hidden = rng.random((batch, len(NEIGHBOUR_SLOTS))) < self.slot_p  # (B, 6)
        hidden |= (rng.random(batch) < self.scene_p)[:, None]
        for slot in range(len(NEIGHBOUR_SLOTS)):
            rows = hidden[:, slot]
            base = slot * _PER_SLOT
            out[rows, :, base + _GAP] = NEIGHBOUR_RANGE_M
            out[rows, :, base + _DV] = 0.0
            out[rows, :, base + _SEEN] = 0.0
        return out
