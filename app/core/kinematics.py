"""From the trajectory network's outputs back to positions (paper eq. 9-11).

The network predicts, per future step k = 0..H-1 (time (k + 1) * dt after the last observation),
a longitudinal acceleration a_y and a lateral deviation x_dev from the target lane's centre.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=8)
def longitudinal_integration(horizon: int, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 9-10 as a linear map: (time_s (H,), K (H, H)).

    With v(k) = v(k-1) + a(k) dt and y(k) = y(k-1) + v(k) dt, starting from y0 and v0:
        y(k) = y0 + v0 * time_s[k] + (K @ a)[k],   K[k, j] = dt^2 (k - j + 1) for j <= k.
    Training uses the same matrices (as torch buffers) to put its loss on positions, so the
    two integrations cannot differ.
    """
    k = np.arange(horizon)
    time_s = (k + 1) * dt
    steps = k[:, None] - k[None, :] + 1
    K = np.where(steps > 0, steps, 0) * dt**2
    time_s.setflags(write=False)
    K.setflags(write=False)
    return time_s, K


def integrate_longitudinal(y0: np.ndarray, v0: np.ndarray, a_y: np.ndarray, dt: float) -> np.ndarray:
    """Future longitudinal positions (N, H) m from y0 (N,) m, v0 (N,) m/s and a_y (N, H) m/s^2.

    a_y may have leading axes of its own, e.g. (K, N, H) for K modes: y0 and v0 broadcast.
    """
    time_s, K = longitudinal_integration(a_y.shape[-1], dt)
    return y0[..., None] + v0[..., None] * time_s + a_y @ K.T


def lateral_positions(x_dev: np.ndarray, target_centre: np.ndarray) -> np.ndarray:
    """Eq. 11: future lateral positions (N, H) m from x_dev (N, H) m and target centres (N,) m."""
    return x_dev + target_centre[..., None]
