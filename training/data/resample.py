"""Resampling of tracks sampled at another rate to the contract's 10 Hz grid, vectorised.

Tracks are stored back to back in flat arrays (N,) of samples, track j in rows
starts[j] .. starts[j] + counts[j] - 1, spaced h = 1 / rate seconds apart. The rule, and why
(training/data/highd.py, its only user so far, says where it is applied):

- upsampling (rate <= 10 Hz): cubic Hermite interpolation between source samples, with the recorded
  velocities as slopes, or finite-difference slopes (`slopes`) where there are none;
- downsampling (rate > 10 Hz): first an anti-aliasing low-pass (`low_pass`, a Hann-windowed sinc
  with cutoff LOW_PASS_CUTOFF_HZ below the 5 Hz Nyquist frequency of 10 Hz), then the same
  interpolation.
"""

from __future__ import annotations

import numpy as np

from app.core.contract import DT_S

LOW_PASS_CUTOFF_HZ = 3.0
"""Cutoff of the anti-aliasing FIR applied before decimating to 10 Hz (Nyquist 5 Hz)."""

LOW_PASS_HALF_WIDTH_S = 0.4
"""Half-length of that FIR: long enough that its stopband starts below 5 Hz."""

GRID_EPS = 1e-6
"""Grid points within this many 0.1 s frames of a track's ends count as inside it: 5 / 5 / 0.1 is
2.0000000000000004 in floating point, and that grid point must not be lost."""


def grid(first: np.ndarray, last: np.ndarray, rate: float) -> tuple[np.ndarray, np.ndarray]:
    """Per track, from its first and last source frames: the first 10 Hz frame at or after its
    start, and how many 10 Hz frames lie inside its span (may be 0)."""
    per_frame = 1.0 / (rate * DT_S)  # 10 Hz frames per source frame
    k0 = np.ceil(first * per_frame - GRID_EPS).astype(np.int64)
    k1 = np.floor(last * per_frame + GRID_EPS).astype(np.int64)
    return k0, np.maximum(k1 - k0 + 1, 0)


def hermite(p: np.ndarray, m: np.ndarray, i: np.ndarray, s: np.ndarray, h: float) -> np.ndarray:
    """Cubic Hermite between samples i and i + 1 of p (values) and m (slopes per s), at fraction s."""
    s2 = s * s
    s3 = s2 * s
    return (
        (2 * s3 - 3 * s2 + 1) * p[i]
        + (s3 - 2 * s2 + s) * h * m[i]
        + (3 * s2 - 2 * s3) * p[i + 1]
        + (s3 - s2) * h * m[i + 1]
    )


def slopes(p: np.ndarray, starts: np.ndarray, counts: np.ndarray, h: float) -> np.ndarray:
    """Finite-difference slopes (N,) of each track's samples p spaced h apart: central inside,
    second-order one-sided at the ends (first-order for a 2-sample track). Every count >= 2."""
    slope = np.empty_like(p)
    slope[1:-1] = (p[2:] - p[:-2]) / (2 * h)
    ends = starts + counts - 1
    two = counts == 2
    s, e = starts[two], ends[two]
    slope[s] = slope[e] = (p[e] - p[s]) / h
    s, e = starts[~two], ends[~two]
    slope[s] = (-3 * p[s] + 4 * p[s + 1] - p[s + 2]) / (2 * h)
    slope[e] = (3 * p[e] - 4 * p[e - 1] + p[e - 2]) / (2 * h)
    return slope


def low_pass_kernel(rate: float) -> np.ndarray:
    """The anti-aliasing FIR (2M + 1,) at rate Hz: a Hann-windowed sinc summing to 1."""
    half = int(np.floor(LOW_PASS_HALF_WIDTH_S * rate + 1e-9))
    t = np.arange(-half, half + 1) / rate  # s
    w = np.sinc(2 * LOW_PASS_CUTOFF_HZ * t) * 0.5 * (1 + np.cos(np.pi * t / LOW_PASS_HALF_WIDTH_S))
    return w / w.sum()


def low_pass(p: np.ndarray, starts: np.ndarray, counts: np.ndarray, kernel: np.ndarray) -> np.ndarray:
    """p (N,) filtered by kernel within each track, continued past each end by the least-squares
    line through the track's samples within the kernel's half-length of that end.

    The line keeps constant-speed motion (and, for velocities, constant acceleration) exact. Both
    simpler continuations do worse at the end sample: repeating it or reflecting about it leaves
    that sample's own noise in full (it is a fixed point of the filter), a line damps it.
    """
    n = np.repeat(counts, counts)  # (N,) length of each row's track
    first = np.repeat(starts, counts)  # (N,) first row of each row's track
    j = np.arange(p.size) - first  # (N,) index within the track
    half = kernel.size // 2
    head, head_slope, tail, tail_slope = (np.repeat(v, counts) for v in end_lines(p, starts, counts, half + 1))
    out = np.zeros_like(p)
    for offset, weight in zip(range(-half, half + 1), kernel.tolist(), strict=True):
        r = j + offset  # index within the track of the sample this tap weighs
        beyond = r - (n - 1)
        inside = p[first + np.clip(r, 0, n - 1)]
        value = np.where(r < 0, head + head_slope * r, np.where(beyond > 0, tail + tail_slope * beyond, inside))
        out += weight * value
    return out


def end_lines(
    p: np.ndarray, starts: np.ndarray, counts: np.ndarray, k: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per track, the least-squares line through its first (and its last) min(k, count) samples:
    its value at the first (last) sample and its slope per sample, forwards in time."""
    head, head_slope = np.zeros(starts.size), np.zeros(starts.size)
    tail, tail_slope = np.zeros(starts.size), np.zeros(starts.size)
    ends = starts + counts - 1
    size = np.minimum(counts, k)
    for m in np.unique(size).tolist():
        mine = size == m
        i = np.arange(m, dtype=np.float64)  # steps from the end sample, inwards
        centred = i - i.mean()
        spread = float((centred**2).sum())
        forward = p[starts[mine, None] + np.arange(m)]  # (tracks, m)
        backward = p[ends[mine, None] - np.arange(m)]
        for values, at, slope, sign in ((forward, head, head_slope, 1.0), (backward, tail, tail_slope, -1.0)):
            b = values @ centred / spread if spread > 0 else np.zeros(values.shape[0])
            at[mine] = values.mean(axis=1) - b * i.mean()
            slope[mine] = sign * b
    return head, head_slope, tail, tail_slope
