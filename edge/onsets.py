"""Grasp-onset detection from EMG (paper III-A): RMS envelope, AvgRmsEmg and Bollinger bands; rule dispatch.

Rules (``OnsetParams.rule``; docs/onsets.md compares them on real and synthetic EMG):
- ``rest`` (the default): AvgRmsEmg against the user's rest level, hysteresis, minimum durations, slow tracking
  and a rest floor, active for the rise only (``trigger_s``) (:mod:`edge.onset_rules`); ``hodges`` (Hodges &
  Bui 1996) and ``tkeo`` (Li 2007) there too.
- ``paper``: the paper's Bollinger rule exactly (below; ``min_relative_std`` ignored, i.e. 0).
- ``gated``: the Bollinger rule with the relative-width gate ``min_relative_std`` (the previous default).

- Per channel, RMS over the trailing tau_rms = 300 ms of (powerline-filtered) EMG samples;
  AvgRmsEmg = mean of the channel RMS values (volts).
- Bollinger score b_t = (x_t - mean) / std over the trailing tau_boll = 300 ms of AvgRmsEmg (population std,
  the window includes x_t); an onset is active while b_t >= eta = 2.

Choices where the paper is silent (documented, tested):
- Evaluation grid: the RMS is exact over the EMG samples, but AvgRmsEmg and b are evaluated once per 10 ms
  tick (:mod:`edge.ticks`), not at every EMG sample: the 300 ms RMS is already smooth at that scale, fixations
  and commands are produced per tick anyway, and it costs 20x less. The Bollinger window is therefore
  round(tau_boll / step_s) = 30 tick values.
- Warm-up: no value until tau_rms of samples has been seen (AvgRmsEmg NaN), and no Bollinger score (NaN,
  inactive) until the Bollinger window holds only defined values.
- std == 0 (a constant window, e.g. a disconnected armband streaming zeros): b = 0, no onset.
- Relative-width gate (an extension, not in the paper; rule ``gated``, the default before the rest rule):
  ``min_relative_std`` > 0 also requires
  the Bollinger window's std to be at least that fraction of its mean. At rest AvgRmsEmg is flat, so b >= 2 is
  reached by noise (several times a second); the gate keeps only real rises. Default 0.05, chosen by the
  ablation ``gazegrasp evaluate --variant paper="--min-relative-std 0" --variant gated=`` on 5 synthetic
  subjects (README, "Onset rule"): higher EMG+CNN accuracy and lower MER at every vote length than the paper's
  rule. ``rule="paper"`` (or "gated" with ``min_relative_std=0``) is the paper's rule exactly.
- Onset ids count rising edges of the active state from 1; the id stays on the ticks after the onset ends
  (the "latest onset"), 0 before the first.

Exactness: sums of squares are float64 prefix sums (``cumsum``, sequential), means/variances are prefix sums
along the window too, so the online detector (any chunking) and the vectorized offline twin give bit-identical
results. Prefix sums grow with the stream: in float64 the absolute error is ~1e-16 x (sum so far), far below
the squares of a quiet 300 ms window for any realistic session length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from edge.onset_params import OnsetParams
from edge.onset_rules import RestReference, RuleDetector, rule_offline
from edge.ticks import SignalError, TickCounter, tick_ends


@dataclass
class OnsetTrack:
    """Per-tick onset values, shapes (K,): the rule's envelope (AvgRmsEmg, volts, for "paper"/"gated"/"rest";
    the low-passed rectified mean for "hodges", its TKE for "tkeo"), the score (Bollinger b, or rest standard
    deviations above the rest level), active flag, onset id; ``threshold``: the envelope's onset threshold
    (upper Bollinger band, or the rest rule's), NaN where undefined."""

    avg_rms: np.ndarray
    bollinger: np.ndarray
    active: np.ndarray
    onset_id: np.ndarray
    threshold: np.ndarray | None = None

    def __post_init__(self) -> None:
        if self.threshold is None:
            self.threshold = np.full(len(self.avg_rms), np.nan)

    @staticmethod
    def concatenate(parts: list[OnsetTrack]) -> OnsetTrack:
        if not parts:
            return OnsetTrack(np.zeros(0), np.zeros(0), np.zeros(0, bool), np.zeros(0, np.int64))
        return OnsetTrack(*(np.concatenate([getattr(p, f) for p in parts])
                            for f in ("avg_rms", "bollinger", "active", "onset_id", "threshold")))


def _prefix_mean(a: np.ndarray) -> np.ndarray:
    """Mean along the last axis by a sequential prefix sum (same rounding for one row or many)."""
    return np.cumsum(a, axis=-1)[..., -1] / a.shape[-1]


def avg_rms_from_prefix(cs_end: np.ndarray, cs_start: np.ndarray, n: int) -> np.ndarray:
    """AvgRmsEmg (K,) from prefix sums of squares at window ends and starts (K, C)."""
    rms = np.sqrt(np.maximum(cs_end - cs_start, 0.0) / n)
    return _prefix_mean(rms)


def bollinger_stats(windows: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(score, mean, std) of the last value of each window (K, n) against the window's mean and population
    std. Score NaN where the window has undefined values, 0 where the std is 0."""
    mean = _prefix_mean(windows)
    var = _prefix_mean((windows - mean[:, None]) ** 2)
    std = np.sqrt(var)
    with np.errstate(invalid="ignore", divide="ignore"):
        b = np.where(std > 0, (windows[:, -1] - mean) / np.where(std > 0, std, 1.0), 0.0)
    return np.where(np.isfinite(windows).all(axis=1), b, np.nan), mean, std


def onset_active(b: np.ndarray, mean: np.ndarray, std: np.ndarray, p: OnsetParams) -> np.ndarray:
    """b >= eta, and (extension, when ``min_relative_std`` > 0) a band at least that wide relative to the mean."""
    active = b >= p.eta
    if p.gate > 0:
        active &= std >= p.gate * mean
    return active


def _onset_ids(active: np.ndarray, last_id: int, was_active: bool) -> np.ndarray:
    prev = np.concatenate([[was_active], active[:-1]]) if len(active) else np.zeros(0, bool)
    rising = active & ~prev
    return last_id + np.cumsum(rising)


def onsets_offline(emg: np.ndarray, fs: float, params: OnsetParams | None = None,
                   last_id: int = 0, reference: RestReference | None = None) -> tuple[np.ndarray, OnsetTrack]:
    """Vectorized twin of :class:`OnsetDetector` over one continuous segment of filtered EMG (T, C) volts.

    Returns the tick end indices (K,) (exclusive, :func:`edge.ticks.tick_ends`) and the track; onset ids
    continue from ``last_id`` (the previous segment's last id). ``reference``: the rest reference of a
    referenced rule (None: learned from the segment's first ``init_s``).
    """
    p = params or OnsetParams()
    x = np.asarray(emg, dtype=np.float64)
    if x.ndim != 2:
        raise SignalError(f"EMG must be (T, C), got shape {x.shape}")
    if not np.isfinite(x).all():
        raise SignalError("EMG contains NaN or inf")
    if p.referenced:
        offs, env, score, thr, active = rule_offline(x, fs, p, reference)
        return offs, OnsetTrack(env, score, active, _onset_ids(active, last_id, False), thr)
    e = tick_ends(len(x), fs, p.step_s)
    n = p.rms_len(fs)
    cs = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x * x, axis=0)])
    ready = e >= n
    avg = np.full(len(e), np.nan)
    avg[ready] = avg_rms_from_prefix(cs[e[ready]], cs[e[ready] - n], n)
    m = p.boll_len()
    b, mean, std = (np.full(len(e), np.nan) for _ in range(3))
    if len(e) >= m:
        b[m - 1:], mean[m - 1:], std[m - 1:] = bollinger_stats(np.lib.stride_tricks.sliding_window_view(avg, m))
    active = onset_active(b, mean, std, p)
    return e, OnsetTrack(avg, b, active, _onset_ids(active, last_id, False), mean + p.eta * std)


class OnsetDetector:
    """Online onset detector over filtered EMG chunks; one value per tick (see module docstring).

    ``push(chunk (n, C)) -> (tick end offsets in 1..n, OnsetTrack)``. Constant work per sample and per tick.
    """

    def __init__(self, fs: float, n_channels: int, params: OnsetParams | None = None,
                 reference: RestReference | None = None) -> None:
        self.params = params or OnsetParams()
        # a referenced rule (edge.onset_rules): its own stages; the Bollinger state below is then unused
        self.rule = RuleDetector(fs, n_channels, self.params, reference) if self.params.referenced else None
        self.fs = float(fs)
        self.n_channels = int(n_channels)
        self.n_rms = self.params.rms_len(self.fs)
        self.n_boll = self.params.boll_len()
        self._ticks = TickCounter(self.fs, self.params.step_s)
        self._last_id = 0
        self.reset()

    def reset(self) -> None:
        """Restart the windows (after a gap). Onset ids keep counting (and a learned rest level is kept)."""
        if self.rule is not None:
            self.rule.reset()
        self._ticks.reset()
        self._cs_hist = np.zeros((self.n_rms + 1, self.n_channels))  # prefix sums at counts count-n_rms..count
        self._avg_hist = np.full(self.n_boll - 1, np.nan)  # the AvgRmsEmg of the previous n_boll - 1 ticks
        self._was_active = False

    def push(self, chunk: np.ndarray) -> tuple[np.ndarray, OnsetTrack]:
        x = np.asarray(chunk, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_channels:
            raise SignalError(f"OnsetDetector: expected (n, {self.n_channels}) samples, got {x.shape}")
        if not np.isfinite(x).all():
            raise SignalError("OnsetDetector: samples contain NaN or inf")
        return self.push_checked(x)

    def push_checked(self, x: np.ndarray) -> tuple[np.ndarray, OnsetTrack]:
        """:meth:`push` of an already validated float64 (n, C) chunk."""
        if self.rule is not None:
            offs, env, score, thr, active = self.rule.push(x)
            ids = _onset_ids(active, self._last_id, self._was_active)
            if len(ids):
                self._last_id, self._was_active = int(ids[-1]), bool(active[-1])
            return offs, OnsetTrack(env, score, active, ids, thr)
        before = self._ticks.count
        offs = self._ticks.advance(len(x))
        cs_chunk = np.cumsum(np.concatenate([self._cs_hist[-1:], x * x]), axis=0)[1:]
        combined = np.concatenate([self._cs_hist, cs_chunk])  # row r <-> count before - n_rms + r
        self._cs_hist = combined[-(self.n_rms + 1):]
        k = len(offs)
        if not k:
            return offs, OnsetTrack(np.zeros(0), np.zeros(0), np.zeros(0, bool), np.zeros(0, np.int64))
        avg = np.full(k, np.nan)
        ready = before + offs >= self.n_rms
        rows = self.n_rms + offs[ready]
        avg[ready] = avg_rms_from_prefix(combined[rows], combined[rows - self.n_rms], self.n_rms)
        series = np.concatenate([self._avg_hist, avg])
        windows = series[None, :] if k == 1 else np.lib.stride_tricks.sliding_window_view(series, self.n_boll)
        b, mean, std = bollinger_stats(windows)
        self._avg_hist = series[-(self.n_boll - 1):]
        active = onset_active(b, mean, std, self.params)
        ids = _onset_ids(active, self._last_id, self._was_active)
        self._last_id, self._was_active = int(ids[-1]), bool(active[-1])
        return offs, OnsetTrack(avg, b, active, ids, mean + self.params.eta * std)
