"""Min/max decimation of multichannel traces for display (the dashboard's EMG traces at a bounded rate).

Samples are grouped into consecutive buckets of ``bucket = max(1, round(fs / out_hz))`` samples; each full
bucket yields one point: its centre time (s) and the per-channel minimum and maximum (the envelope a screen
pixel would show, so a spike is never averaged away). Causal and incremental: a bucket is emitted as soon as
its last sample arrives, a partial bucket waits for the next chunk; any chunking gives the same points as
:func:`minmax_offline` on the concatenated samples. A chunk that does not continue the previous one (its
``t0`` differs from the expected next sample time by more than half a bucket: a gap, a restart) drops the
partial bucket and starts again from that chunk.
"""

from __future__ import annotations

import numpy as np


def minmax_offline(t0: float, fs: float, x: np.ndarray, bucket: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(times (m,) s, lo (m, C), hi (m, C)) of the full buckets of ``x`` (n, C) sampled at ``fs`` Hz from ``t0``."""
    x = np.asarray(x, np.float64)
    m = len(x) // bucket
    blocks = x[:m * bucket].reshape(m, bucket, x.shape[1])
    times = t0 + (np.arange(m) * bucket + (bucket - 1) / 2.0) / fs
    return times, blocks.min(axis=1), blocks.max(axis=1)


class MinMaxDecimator:
    """``push(t0 s, samples (n, C)) -> (times (m,), lo (m, C), hi (m, C))``; at most ``out_hz`` points/s."""

    def __init__(self, fs: float, n_channels: int, out_hz: float) -> None:
        if not (fs > 0 and out_hz > 0 and n_channels >= 1):
            raise ValueError(f"need fs > 0, out_hz > 0, n_channels >= 1 (got {fs}, {out_hz}, {n_channels})")
        self.fs, self.n_channels = float(fs), int(n_channels)
        self.bucket = max(1, int(round(self.fs / out_hz)))
        self.resets = 0
        self._pending = np.zeros((0, self.n_channels))
        self._pending_t0 = 0.0  # time of the first pending sample
        self._next_t: float | None = None  # expected time of the next sample

    def push(self, t0: float, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        x = np.asarray(samples, np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_channels:
            raise ValueError(f"expected (n, {self.n_channels}) samples, got {x.shape}")
        if self._next_t is None or abs(t0 - self._next_t) > 0.5 * self.bucket / self.fs:
            if self._next_t is not None:
                self.resets += 1
            self._pending, self._pending_t0 = np.zeros((0, self.n_channels)), float(t0)
        self._next_t = float(t0) + len(x) / self.fs
        if len(self._pending):
            x = np.concatenate([self._pending, x])
        else:
            self._pending_t0 = float(t0)
        times, lo, hi = minmax_offline(self._pending_t0, self.fs, x, self.bucket)
        used = len(times) * self.bucket
        self._pending = x[used:]
        self._pending_t0 += used / self.fs
        return times, lo, hi
