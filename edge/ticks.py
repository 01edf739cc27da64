"""The 10 ms tick grid shared by every signal stage, and the common signal error.

Ticks are counted in EMG samples since the stream started (or was reset after a gap): tick k >= 1 ends just
after sample ``e_k = floor(k * step_s * fs + 0.5)`` (exclusive end index). So there is exactly one tick per
``step_s`` on average even when ``step_s * fs`` is not an integer (1926 Hz: 19 or 20 samples apart), and the
online counter and the offline index arithmetic agree exactly.
"""

from __future__ import annotations

import math

import numpy as np


class SignalError(ValueError):
    """Bad input to a signal-processing stage: shape, channel count, NaN/inf, time running backwards."""


def tick_ends(n_samples: int, fs: float, step_s: float) -> np.ndarray:
    """Exclusive end indices (K,) int64 of all ticks within ``n_samples`` samples (k = 1, 2, ...)."""
    step = step_s * fs
    if not step > 0:
        raise SignalError(f"tick step must be positive, got {step_s} s at {fs} Hz")
    k_max = int(math.floor(n_samples / step)) + 2
    ends = np.floor(np.arange(1, k_max + 1) * step + 0.5).astype(np.int64)
    return ends[ends <= n_samples]


class TickCounter:
    """Online twin of :func:`tick_ends`: counts samples and reports where ticks end inside each chunk."""

    def __init__(self, fs: float, step_s: float) -> None:
        self.step = step_s * fs
        if not self.step > 0:
            raise SignalError(f"tick step must be positive, got {step_s} s at {fs} Hz")
        self.reset()

    def reset(self) -> None:
        self.count = 0  # samples since start/reset
        self.k = 1  # next tick index

    def next_end(self) -> int:
        return int(math.floor(self.k * self.step + 0.5))

    def advance(self, n: int) -> np.ndarray:
        """Consume ``n`` samples; return the tick ends that fell inside, as end offsets in 1..n (the tick's
        last sample is chunk[offset - 1]), and the matching absolute end counts are ``count_before + offset``."""
        start = self.count
        self.count += int(n)
        offs = []
        while self.next_end() <= self.count:
            offs.append(self.next_end() - start)
            self.k += 1
        return np.asarray(offs, dtype=np.int64)
