"""Savitzky-Golay smoothing and differentiation of fixed-length sequences, as matrices.

Why this filter: NGSIM positions carry 0.1-0.3 m of noise; plain finite differences at 10 Hz turn
that into metres per second of velocity noise and tens of m/s^2 of acceleration noise. A local
quadratic least-squares fit over a window of WINDOW_STEPS samples (2.1 s) smooths the position and
gives its first and second derivatives analytically. Near the ends of a sequence the window is
shifted inwards and the fit evaluated off-centre, so every output, including the most recent
step, uses exactly WINDOW_STEPS samples and no sample from outside the sequence (no look-ahead
past the last observation).

Each operator is a (T, T) matrix D with smoothed = values @ D.T, so a batch of N tracks of
shape (N, T) is filtered by one matrix product.
"""

from __future__ import annotations

from functools import lru_cache
from math import factorial

import numpy as np

WINDOW_STEPS = 21
"""Samples per local fit (2.1 s at 10 Hz). With 0.3 m position noise the last step's velocity error
is about 0.4 m/s RMS, against 4.2 m/s from finite differences (checked, with a bound of 0.5 m/s, by
tests/core/test_features_kinematics.py::test_derivatives_stay_stable_under_position_noise)."""

POLY_ORDER = 2
"""Quadratic: the lowest order that has a second derivative."""


@lru_cache(maxsize=32)
def derivative_matrices(
    length: int, dt: float, window: int = WINDOW_STEPS, order: int = POLY_ORDER
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(D0, D1, D2), each (length, length) float64: smoothed value, first and second derivative.

    values (N, length) sampled every dt seconds -> values @ Dk.T is the k-th derivative
    (units of values per second**k). Read-only arrays; shared between callers.
    """
    if length < order + 1:
        raise ValueError(f"need at least {order + 1} samples to fit order {order}, got {length}")
    window = min(window, length)
    half = window // 2
    mats = np.zeros((3, length, length))
    for t in range(length):
        start = min(max(t - half, 0), length - window)
        offsets = np.arange(start, start + window) - t  # window positions relative to t, steps
        vander = offsets[:, None] ** np.arange(order + 1)[None, :]  # (window, order + 1)
        coeffs = np.linalg.pinv(vander)  # (order + 1, window): polynomial coefficients
        for k in range(3):
            if k <= order:
                mats[k, t, start : start + window] = coeffs[k] * factorial(k) / dt**k
    mats.setflags(write=False)
    return mats[0], mats[1], mats[2]
