"""Powerline interference removal for EMG (paper IV-A: "we filtered powerline interference").

The paper does not say how. We use a cascade of second-order IIR notches (``scipy.signal.iirnotch``) at the
mains frequency and its harmonics, as second-order sections:
- :class:`PowerlineFilter` — causal and stateful for the online front end (``sosfilt`` with carried state);
  feeding a signal in chunks of any size gives the same output as one call on the whole signal.
- :func:`remove_powerline` — zero-phase (``sosfiltfilt``, forward-backward) for offline training data.
- :func:`causal_powerline` — the causal filter over a whole array at once (the online filter's offline twin).

Defaults: 50 Hz mains (set ``mains_hz=60`` for the Americas), harmonics 1..10 (50-500 Hz, the main sEMG band)
that lie below 0.95 x Nyquist, constant quality factor Q = 30 (bandwidth 1.7 Hz at 50 Hz, growing with the
harmonic like the mains' own frequency deviation does). Filtering is in float64; the output dtype follows the
input for :func:`remove_powerline` (float32 stays float32) and is float64 for the causal filter.

State start: the causal filter's state is initialised to the steady state for the first sample it sees
(``sosfilt_zi`` x first sample), which removes the start-up transient of an EMG offset without looking ahead.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np
from scipy import signal

from edge.ticks import SignalError

try:  # sosfilt's C kernel: on a 10 ms chunk the public wrapper's argument checks cost more than the filtering
    # (benchmarks/bench_signal.py: powerline chunk vs sosfilt)
    from scipy.signal._sosfilt import _sosfilt
except ImportError:  # pragma: no cover - other SciPy layouts
    _sosfilt = None


class PowerlineError(SignalError):
    """Bad input to the powerline filters (shape, channel count, NaN/inf)."""


@dataclass(frozen=True)
class PowerlineParams:
    """Notch cascade settings: mains frequency (Hz), number of harmonics (1 = fundamental only), quality
    factor of every notch. ``enabled=False`` passes the signal through unchanged."""

    mains_hz: float = 50.0
    n_harmonics: int = 10
    quality: float = 30.0
    enabled: bool = True


def notch_sos(fs: float, params: PowerlineParams | None = None) -> np.ndarray:
    """Second-order sections (S, 6) of the notch cascade at sample rate ``fs`` (Hz); (0, 6) when disabled."""
    return _notch_sos(float(fs), params or PowerlineParams()).copy()


@lru_cache(maxsize=32)  # the design costs ~25 ms; a dataset of short files filters thousands of them
def _notch_sos(fs: float, p: PowerlineParams) -> np.ndarray:
    if not fs > 0:
        raise PowerlineError(f"sample rate must be positive, got {fs}")
    freqs = [k * p.mains_hz for k in range(1, p.n_harmonics + 1) if k * p.mains_hz < 0.95 * fs / 2]
    if not p.enabled or not freqs:
        return np.zeros((0, 6))
    return np.concatenate([signal.tf2sos(*signal.iirnotch(f, p.quality, fs)) for f in freqs])


def _check(x: np.ndarray, n_channels: int | None = None) -> np.ndarray:
    if x.ndim != 2:
        raise PowerlineError(f"EMG must be (T, C), got shape {x.shape}")
    if n_channels is not None and x.shape[1] != n_channels:
        raise PowerlineError(f"expected {n_channels} channels, got {x.shape[1]}")
    if not np.isfinite(x).all():
        raise PowerlineError("EMG contains NaN or inf")
    return x


def remove_powerline(emg: np.ndarray, fs: float, params: PowerlineParams | None = None) -> np.ndarray:
    """Zero-phase powerline removal of a whole recording's EMG (T, C) volts; same shape and dtype."""
    x = _check(np.asarray(emg))
    sos = notch_sos(fs, params)
    if len(sos) == 0:
        return x.copy()
    padlen = min(3 * (2 * len(sos) + 1), len(x) - 1)
    if padlen < 1:
        return x.copy()
    y = signal.sosfiltfilt(sos, x.astype(np.float64), axis=0, padlen=padlen)
    return y.astype(x.dtype if np.issubdtype(x.dtype, np.floating) else np.float64)


def causal_powerline(emg: np.ndarray, fs: float, params: PowerlineParams | None = None) -> np.ndarray:
    """The causal filter over a whole array in one call: equals :class:`PowerlineFilter` fed in chunks (the same
    per-sample recursion and start state). Returns float64 (T, C), a transposed (column-major) array."""
    x = _check(np.asarray(emg))
    sos = notch_sos(fs, params)
    if len(sos) == 0 or len(x) == 0:
        return x.astype(np.float64)
    xt = np.ascontiguousarray(x.T, dtype=np.float64)  # (C, T): filter along contiguous rows
    zi = signal.sosfilt_zi(sos)[:, None, :] * xt[:, 0][None, :, None]  # (S, C, 2)
    y, _ = signal.sosfilt(sos, xt, axis=-1, zi=zi)
    return y.T


class PowerlineFilter:
    """Causal, stateful notch cascade for the online front end: ``process(chunk (n, C)) -> (n, C) float64``."""

    def __init__(self, fs: float, n_channels: int, params: PowerlineParams | None = None) -> None:
        self.fs = float(fs)
        self.n_channels = int(n_channels)
        self.params = params or PowerlineParams()
        self.sos = notch_sos(self.fs, self.params)
        self._zi_unit = signal.sosfilt_zi(self.sos) if len(self.sos) else np.zeros((0, 2))
        self._sos64 = np.ascontiguousarray(self.sos, dtype=np.float64)
        self._zi: np.ndarray | None = None

    def reset(self) -> None:
        """Forget the filter state (after a gap); the next sample re-initialises it."""
        self._zi = None

    def process(self, chunk: np.ndarray) -> np.ndarray:
        return self.process_checked(_check(np.asarray(chunk), self.n_channels).astype(np.float64))

    def process_checked(self, x: np.ndarray) -> np.ndarray:
        """:meth:`process` of an already validated float64 (n, C) chunk (the front end validates once).
        Returns (n, C) float64, a transposed view of a (C, n) array (filtered along contiguous rows)."""
        if len(self.sos) == 0 or len(x) == 0:
            return x
        if self._zi is None:  # (C, S, 2): the layout of scipy's kernel, kept between chunks
            self._zi = np.ascontiguousarray(self._zi_unit[None, :, :] * x[0][:, None, None])
        y = np.array(x.T, dtype=np.float64, order="C")  # filtered in place
        if _sosfilt is not None:
            _sosfilt(self._sos64, y, self._zi)  # the kernel signal.sosfilt calls, without its per-call checks
        else:  # pragma: no cover - other SciPy layouts
            y, zi = signal.sosfilt(self.sos, y, axis=-1, zi=self._zi.transpose(1, 0, 2))
            self._zi = np.ascontiguousarray(zi.transpose(1, 0, 2))
        return y.T
