"""Scoring onset detectors on files: false onsets on rest, detection and delay on rest -> movement transitions.

- Onset times: the tick ends (s from the file's start) where the active state rises (:func:`onset_times`).
- Rest: every onset in a rest file is false; the rate is onsets per minute of *scored* rest, the time where the
  detector had a defined envelope (warm-up excluded), summed over files (:class:`RestTally`).
- Transition: a movement file that begins at rest (or a rest file followed by a movement file, spliced when the
  dataset's files are holds; the docs say which). Its reference onset (:func:`reference_onset`) is offline and
  non-causal, the baseline-threshold rule of Hodges & Bui with a zero-phase low-pass: the full-wave rectified,
  high-passed EMG low-passed at 50 Hz forward-backward, channel mean; the reference is the first sample where it
  stays above baseline mean + ``h`` x SD (baseline = the calibration rest's values of the same signal) for at
  least ``hold_s``. A detection is the first detector onset at or after reference - 0.1 s; it counts when its
  delay is within [``early_s``, ``late_s``] = [-0.1, +0.3] s. Files with no reference onset (the movement never
  rises clearly above rest) are counted apart, not scored.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy import signal


def onset_times(ends: np.ndarray, active: np.ndarray, fs: float) -> np.ndarray:
    """Seconds from the segment start of every rising edge of ``active`` (tick end ``ends`` (K,) samples)."""
    a = np.asarray(active, bool)
    rising = a & ~np.concatenate([[False], a[:-1]])
    return np.asarray(ends, np.float64)[rising] / fs


@dataclass(frozen=True)
class ReferenceParams:
    highpass_hz: float = 20.0
    lowpass_hz: float = 50.0
    h: float = 3.0
    smooth_s: float = 0.05
    hold_s: float = 0.05
    early_s: float = -0.1
    late_s: float = 0.3
    min_rest_s: float = 0.2  # a reference onset earlier than this after the search start: no rest before it


def reference_signal(emg: np.ndarray, fs: float, p: ReferenceParams = ReferenceParams()) -> np.ndarray:
    """The reference's envelope (T,): high-pass, full-wave rectify, zero-phase low-pass, channel mean, centred
    moving mean over ``smooth_s``."""
    x = np.asarray(emg, np.float64)
    if p.highpass_hz > 0 and p.highpass_hz < 0.5 * fs:
        x = signal.sosfiltfilt(signal.butter(2, p.highpass_hz, "highpass", fs=fs, output="sos"), x, axis=0)
    lp = min(p.lowpass_hz, 0.45 * fs)
    m = signal.sosfiltfilt(signal.butter(2, lp, fs=fs, output="sos"), np.abs(x), axis=0).mean(axis=1)
    w = max(int(round(p.smooth_s * fs)), 1)
    return np.convolve(m, np.ones(w) / w, "same")


def reference_onset(emg: np.ndarray, fs: float, base_mean: float, base_sd: float,
                    p: ReferenceParams = ReferenceParams(), search_from_s: float = 0.0) -> float:
    """Reference onset (s from the segment start) or NaN when the envelope never holds above the threshold;
    the search starts at ``search_from_s`` (a spliced trial's movement start: its rest part is rest)."""
    if len(emg) < 32:
        return float("nan")
    above = reference_signal(emg, fs, p) > base_mean + p.h * base_sd
    hold = max(int(round(p.hold_s * fs)), 1)
    if len(above) < hold:
        return float("nan")
    # runs of `hold` consecutive samples above: a window sum equal to hold
    full = np.convolve(above.astype(np.int64), np.ones(hold, np.int64), "valid") == hold
    idx = np.flatnonzero(full)
    idx = idx[idx >= int(round(search_from_s * fs))]
    return float(idx[0] / fs) if len(idx) else float("nan")


@dataclass
class RestTally:
    """False onsets on rest files: counts and scored minutes."""

    onsets: int = 0
    seconds: float = 0.0
    files: int = 0

    def add(self, n_onsets: int, scored_s: float) -> None:
        self.onsets += int(n_onsets)
        self.seconds += float(scored_s)
        self.files += 1

    @property
    def per_minute(self) -> float:
        return self.onsets / (self.seconds / 60.0) if self.seconds > 0 else float("nan")


@dataclass
class TransitionTally:
    """Rest -> movement transitions: detected within the window, delays (s) of the detected ones."""

    early_s: float = -0.1
    late_s: float = 0.3
    scored: int = 0
    detected: int = 0
    no_reference: int = 0
    early_false: int = 0  # onsets before reference + early_s (false alarms in the rest part)
    delays: list[float] = field(default_factory=list)

    def add(self, onsets_s: np.ndarray, ref_s: float) -> float:
        """Score one file; returns its delay (s) or NaN (missed / no reference)."""
        if not np.isfinite(ref_s):
            self.no_reference += 1
            return float("nan")
        self.scored += 1
        o = np.asarray(onsets_s, np.float64)
        self.early_false += int(np.sum(o < ref_s + self.early_s))
        later = o[o >= ref_s + self.early_s]
        if len(later) and later[0] <= ref_s + self.late_s:
            self.detected += 1
            d = float(later[0] - ref_s)
            self.delays.append(d)
            return d
        return float("nan")

    @property
    def rate(self) -> float:
        return self.detected / self.scored if self.scored else float("nan")

    @property
    def median_delay_s(self) -> float:
        return float(np.median(self.delays)) if self.delays else float("nan")

    def summary(self) -> dict:
        return {"scored": self.scored, "detected": self.detected, "detection_rate": _r(self.rate),
                "median_delay_ms": _r(self.median_delay_s * 1e3), "no_reference": self.no_reference,
                "early_false_onsets": self.early_false}


def _r(v: float, nd: int = 4) -> float | None:
    return round(float(v), nd) if np.isfinite(v) else None
