"""Rest-referenced onset rules (the default ``rest`` rule, and Hodges & Bui 1996 / Teager-Kaiser as options).

The paper's Bollinger rule (:mod:`edge.onsets`, rules ``paper`` and ``gated``) compares AvgRmsEmg with its own
trailing 300 ms: on real rest (wandering baseline, small bursts) it fires 16-112 times a minute. The rules here
compare an EMG envelope with the *user's rest level* instead, learned once from calibration rest
(:func:`fit_reference`, or the model file's ``info["onset_reference"]``) or, without one, from an initial rest
period of the stream (``init_s``). All are causal and incremental; one tick per ``step_s`` (:mod:`edge.ticks`).

Common conditioning: a causal 2nd-order Butterworth high-pass at ``highpass_hz`` (20 Hz, the usual sEMG band
edge) removes electrode offsets (Myo armbands stream a DC of about -1 count) and motion wander below it; its
state starts at the steady state of the first sample (no start-up transient).

Rules (``OnsetParams.rule``):
- ``rest`` (default): envelope = AvgRmsEmg of the high-passed EMG over ``env_s``; rest level mu and relative
  spread cv = sd / mu of that envelope at rest. Onset threshold ``mu x max(on_ratio, 1 + h x cv)``, release
  threshold ``off_ratio x mu`` (hysteresis). An onset is declared after ``min_on_s`` above the onset threshold
  (causal: the onset time is the confirming tick), it ends after ``min_off_s`` below the release threshold,
  or after ``max_low_s`` below the onset threshold.
  Tracking: while inactive and below the onset threshold, mu follows the envelope with time constant
  ``track_s`` (exponential smoothing per tick), so a slowly drifting rest level (sweat, electrode settling) is
  followed but a contraction is not learned. Rest floor: the thresholds use max(mu, the envelope's minimum over
  the last ``floor_s``), once ``floor_s`` of ticks exist: a rest level that steps up (the arm raised: tonic
  activity; measured on the synthetic generator's postures, 1.5-2x) lifts the minimum within ``floor_s``, a
  contraction shorter than ``floor_s`` does not. Without the floor and ``max_low_s`` such a step above the
  release threshold held the first onset for ever (no later onset; tests/test_onsets_rules.py).
  Trigger: the paper looks for the fixation "when EMG activity rises"; the Bollinger rules are active only
  during the rise (~0.1-0.3 s), this rule for the whole contraction, so its ``active`` flag (what the fixation
  stage reads) is limited to ``trigger_s`` from the onset (0: the whole contraction). Measured on the demo's
  synthetic subject: with the whole contraction 82 fixations, 44 on the grasped object (gaze moves on during the
  grasp); with 0.5 s, 14 of 14. Score = (envelope - mu) / (cv x mu): rest standard deviations.
- ``hodges`` (Hodges & Bui 1996, "A comparison of computer-based methods for the determination of onset of
  muscle activity using surface electromyography", EEG Clin. Neurophysiol. 101:511-519): full-wave rectified
  EMG, low-pass ``lowpass_hz`` = 50 Hz (2nd-order Butterworth), channel mean; onset while the mean over the
  last ``window_s`` = 25 ms exceeds the baseline mean + ``h`` x SD (h = 3), baseline = the rest reference of
  the low-passed signal. No hysteresis and no minimum duration: the published rule, as an anchor.
- ``tkeo`` (Li, Zhou & Aruin 2007, "Teager-Kaiser energy operation of surface EMG improves muscle activity
  onset detection", Ann. Biomed. Eng. 35:1532-1538): the same threshold pipeline on the Teager-Kaiser energy
  psi(n) = x(n)^2 - x(n+1) x(n-1) of the high-passed EMG (evaluated one sample late to stay causal), rectified.

Settling: for ``settle_s`` after the stream starts or restarts (a gap) the referenced rules neither fire nor
learn: the causal powerline notch (Q = 30: time constant ~0.16 s at 60 Hz) and the high-pass start from the
first sample's steady state, so mains interference rings at first (measured: on ContractionIntensity's rest files,
2/3 of the false onsets fell in the first 0.2 s without it).

Reference: a :class:`RestReference` (rule, level mu, sd, ticks it was learned from) in the rule's envelope units
(volts for ``rest`` / ``hodges``, volts^2 for ``tkeo``). A level <= 0 or non-finite (a dead armband: every
channel zero) is refused by :func:`fit_reference` (``ReferenceError``); learned online from the initial rest it
makes the detector inert (never active) and sets ``dead`` rather than firing on every tick. Channels whose rest
RMS is zero are listed in ``dead_channels`` (the others still work).

Exactness: the offline twin (:func:`rule_offline`) pushes the whole segment through the same stateful stages;
the filters carry their state (``lfilter`` with ``zi``) and the window sums are sequential prefix sums, so any
chunking gives bit-identical output (tested).
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy import signal

from edge.onset_params import REFERENCED_RULES, OnsetParams
from edge.ticks import SignalError, TickCounter


class ReferenceError(SignalError):
    """A rest reference cannot be learned (no rest data, a dead channel set, non-finite values)."""


@dataclass(frozen=True)
class RestReference:
    """The user's rest level for one rule: ``level`` and ``sd`` of the rule's baseline signal (its units),
    learned over ``n_ticks`` ticks; ``dead_channels``: channels silent at rest."""

    rule: str
    level: float
    sd: float
    n_ticks: int
    dead_channels: tuple[int, ...] = ()

    def __post_init__(self) -> None:
        if not (math.isfinite(self.level) and self.level > 0 and math.isfinite(self.sd) and self.sd >= 0):
            raise ReferenceError(f"rest reference for rule {self.rule!r}: level {self.level} and sd {self.sd} "
                                 "must be finite, level > 0 (a zero rest level is a dead channel set)")

    def to_dict(self) -> dict[str, Any]:
        return {"rule": self.rule, "level": self.level, "sd": self.sd, "n_ticks": self.n_ticks,
                "dead_channels": list(self.dead_channels)}

    @staticmethod
    def from_dict(d: dict[str, Any]) -> RestReference:
        try:
            return RestReference(str(d["rule"]), float(d["level"]), float(d["sd"]), int(d["n_ticks"]),
                                 tuple(int(c) for c in d.get("dead_channels", ())))
        except (KeyError, TypeError, ValueError) as e:
            raise ReferenceError(f"malformed rest reference {d!r}: {e}") from None


def _steady_zi(b: np.ndarray, a: np.ndarray, x0: np.ndarray) -> np.ndarray:
    return signal.lfilter_zi(b, a)[:, None] * x0[None, :]


class _Envelope:
    """Causal envelope of one rule over (n, C) chunks: per tick ``base`` (the signal whose rest mean/SD is the
    reference) and ``det`` (the value compared with the threshold); NaN during warm-up."""

    def __init__(self, fs: float, n_channels: int, p: OnsetParams) -> None:
        self.p, self.fs, self.c = p, float(fs), int(n_channels)
        if p.highpass_hz > 0 and p.highpass_hz < 0.5 * self.fs:
            self._hp = signal.butter(2, p.highpass_hz, "highpass", fs=self.fs)
        else:
            self._hp = None
        lp = min(p.lowpass_hz, 0.45 * self.fs)
        self._lp = signal.butter(2, lp, fs=self.fs) if p.rule != "rest" else None
        self.n = max(int(round((p.env_s if p.rule == "rest" else p.window_s) * self.fs)), 1)
        self._ticks = TickCounter(self.fs, p.step_s)
        self.reset()

    def reset(self) -> None:
        self._ticks.reset()
        self._hp_zi = self._lp_zi = None
        self._prev = np.zeros((0, self.c))  # tkeo: the last two high-passed samples
        width = self.c if self.p.rule == "rest" else 1
        self._cs_hist = np.zeros((self.n + 1, width))

    def push(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(tick offsets in 1..n, base (K,), det (K,), per-channel squared sums (K, C) or None)."""
        before = self._ticks.count
        offs = self._ticks.advance(len(x))
        if len(x) == 0:
            return offs, np.zeros(0), np.zeros(0), np.zeros((0, self.c))
        y = x
        if self._hp is not None:
            b, a = self._hp
            if self._hp_zi is None:
                self._hp_zi = _steady_zi(b, a, x[0])
            y, self._hp_zi = signal.lfilter(b, a, x, axis=0, zi=self._hp_zi)
        if self.p.rule == "rest":
            v = y * y
        else:
            if self.p.rule == "tkeo":
                z = np.concatenate([self._prev, y])
                psi = z[1:-1] ** 2 - z[2:] * z[:-2] if len(z) >= 3 else np.zeros((0, self.c))
                # psi of sample n-1 arrives with sample n: pad the stream's first two samples with zeros
                pad = max(len(y) - len(psi), 0)
                r = np.abs(np.concatenate([np.zeros((pad, self.c)), psi]))
                self._prev = z[-2:]
            else:
                r = np.abs(y)
            b, a = self._lp
            if self._lp_zi is None:
                self._lp_zi = _steady_zi(b, a, r[0])
            lp, self._lp_zi = signal.lfilter(b, a, r, axis=0, zi=self._lp_zi)
            v = lp.mean(axis=1, keepdims=True)
        cs_chunk = np.cumsum(np.concatenate([self._cs_hist[-1:], v]), axis=0)[1:]
        combined = np.concatenate([self._cs_hist, cs_chunk])  # row r <-> count before - n + r
        self._cs_hist = combined[-(self.n + 1):]
        k = len(offs)
        base, det = np.full(k, np.nan), np.full(k, np.nan)
        ready = before + offs >= self.n
        rows = self.n + offs[ready]
        win = np.maximum(combined[rows] - combined[rows - self.n], 0.0) / self.n
        if self.p.rule == "rest":
            env = np.cumsum(np.sqrt(win), axis=1)[:, -1] / self.c if len(win) else np.zeros(0)
            base[ready] = det[ready] = env
            sq = np.full((k, self.c), np.nan)
            sq[ready] = win
            return offs, base, det, sq
        det[ready] = win[:, 0]
        base[ready] = v[offs[ready] - 1, 0]
        return offs, base, det, np.full((k, self.c), np.nan)


class _Decider:
    """Per-tick threshold logic (a plain loop: a handful of float operations per 10 ms tick)."""

    def __init__(self, p: OnsetParams, reference: RestReference | None) -> None:
        self.p = p
        self.min_on = max(int(round(p.min_on_s / p.step_s)), 1) if p.rule == "rest" else 1
        self.min_off = max(int(round(p.min_off_s / p.step_s)), 1) if p.rule == "rest" else 1
        self.max_low = int(round(p.max_low_s / p.step_s)) if p.rule == "rest" and p.max_low_s > 0 else 0
        self.init_n = max(int(round(p.init_s / p.step_s)), 2)
        self.settle_n = int(round(p.settle_s / p.step_s))
        # ticks an onset of rule "rest" stays active from its start (0: until it is released)
        self.trigger_n = int(round(p.trigger_s / p.step_s)) if p.rule == "rest" and p.trigger_s > 0 else 0
        self._on_ticks = 0  # ticks since the current onset was declared
        # running minimum of the envelope over floor_s (a monotonic deque of (tick, value)): a raised rest
        # level (arm posture, sweat) lifts it, a contraction shorter than the window does not
        self.floor_n = int(round(p.floor_s / p.step_s)) if p.rule == "rest" and p.floor_s > 0 else 0
        self._floor: deque[tuple[int, float]] = deque()
        self._scored = 0  # ticks evaluated since the (re)start
        self._since = 0  # ticks since the stream (re)started
        self.alpha = p.step_s / p.track_s if p.track_s > 0 else 0.0
        self.dead = False
        self.reference = reference
        self._set(reference)
        self._sum = self._sq = 0.0
        self._count = 0
        self.active = False
        self._above = self._below = self._low = 0

    def _set(self, ref: RestReference | None) -> None:
        if ref is None:
            self.mu = self.sd = math.nan
            return
        self.mu, self.sd = ref.level, ref.sd
        self.cv = ref.sd / ref.level

    def restart(self) -> None:
        """After a gap: the hysteresis counters restart (the reference and tracked level are kept)."""
        self.active = False
        self._above = self._below = self._low = 0
        self._on_ticks = 0
        self._since = 0
        self._floor.clear()
        self._scored = 0

    def run(self, base: np.ndarray, det: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = len(det)
        score, thr = np.full(k, np.nan), np.full(k, np.nan)
        active = np.zeros(k, bool)
        p = self.p
        for i in range(k):
            d = det[i]
            self._since += 1
            if d != d or self._since <= self.settle_n:  # warm-up, or the filters settling after a (re)start
                continue
            if self.mu != self.mu:  # no reference yet: learn it from the initial rest period
                bv = base[i]
                self._sum += bv
                self._sq += bv * bv
                self._count += 1
                if self._count >= self.init_n:
                    mean = self._sum / self._count
                    sd = math.sqrt(max(self._sq / self._count - mean * mean, 0.0))
                    if mean > 0:
                        self.reference = RestReference(p.rule, mean, sd, self._count)
                        self._set(self.reference)
                    else:
                        self.dead = True
                continue
            if self.dead:
                continue
            if p.rule == "rest":
                mu = self.mu
                if self.floor_n:
                    self._scored += 1
                    fl = self._floor
                    while fl and fl[-1][1] >= d:
                        fl.pop()
                    fl.append((self._scored, d))
                    if fl[0][0] <= self._scored - self.floor_n:
                        fl.popleft()
                    if self._scored >= self.floor_n and fl[0][1] > mu:
                        mu = fl[0][1]
                on = mu * max(p.on_ratio, 1.0 + p.h * self.cv)
                off = mu * p.off_ratio
                sd = self.cv * mu
                if self.active:
                    self._below = self._below + 1 if d < off else 0
                    # a rest level that rose above the release threshold must not hold the onset forever
                    self._low = self._low + 1 if d < on else 0
                    if self._below >= self.min_off or (self.max_low and self._low >= self.max_low):
                        self.active, self._below, self._low = False, 0, 0
                else:
                    self._above = self._above + 1 if d >= on else 0
                    if self._above >= self.min_on:
                        self.active, self._above, self._on_ticks = True, 0, 0
                    elif d < on:  # at rest: follow a slowly drifting rest level
                        self.mu += self.alpha * (d - self.mu)
            else:
                mu = self.mu
                on = mu + p.h * self.sd
                sd = self.sd
                self.active = bool(d > on)
            thr[i] = on
            score[i] = (d - mu) / sd if sd > 0 else (math.inf if d > mu else 0.0)
            if self.trigger_n and self.active:
                # the contraction goes on (hysteresis), but the trigger of the visual cue is its rise only
                self._on_ticks += 1
                active[i] = self._on_ticks <= self.trigger_n
            else:
                active[i] = self.active
        return score, thr, active


class RuleDetector:
    """Online detector of one referenced rule: ``push(x (n, C) float64) -> (offs, avg, score, thr, active)``."""

    def __init__(self, fs: float, n_channels: int, p: OnsetParams, reference: RestReference | None = None) -> None:
        if p.rule not in REFERENCED_RULES:
            raise ValueError(f"RuleDetector: rule {p.rule!r} is not one of {REFERENCED_RULES}")
        if reference is not None and reference.rule != p.rule:
            raise ReferenceError(f"rest reference was learned for rule {reference.rule!r}, not {p.rule!r}")
        self.p = p
        self.env = _Envelope(fs, n_channels, p)
        self.decider = _Decider(p, reference)

    def reset(self) -> None:
        self.env.reset()
        self.decider.restart()

    def push(self, x: np.ndarray):
        offs, base, det, _ = self.env.push(x)
        score, thr, active = self.decider.run(base, det)
        return offs, det, score, thr, active


def rule_offline(emg: np.ndarray, fs: float, p: OnsetParams, reference: RestReference | None = None):
    """Offline twin of :class:`RuleDetector` over one continuous segment (T, C): same values, any chunking."""
    return RuleDetector(fs, emg.shape[1], p, reference).push(emg)


def fit_reference(segments: list[np.ndarray], fs: float, p: OnsetParams) -> RestReference:
    """Rest reference of rule ``p.rule`` from rest EMG segments (each (T, C) volts, filtered like the stream):
    mean and SD of the rule's baseline signal over every defined tick of every segment (each segment run from
    its own start, never glued). Raises :class:`ReferenceError` when there is no rest tick or the level is 0."""
    if p.rule not in REFERENCED_RULES:
        raise ReferenceError(f"rule {p.rule!r} uses no rest reference")
    vals, sq_all = [], []
    for x in segments:
        x = np.asarray(x, np.float64)
        if x.ndim != 2 or not np.isfinite(x).all():
            raise ReferenceError("rest segment is not a finite (T, C) array")
        _, base, _, sq = _Envelope(fs, x.shape[1], p).push(x)
        ok = np.isfinite(base)
        vals.append(base[ok])
        sq_all.append(sq[ok] if p.rule == "rest" else np.zeros((0, x.shape[1])))
    v = np.concatenate(vals) if vals else np.zeros(0)
    if len(v) < 2:
        raise ReferenceError(f"no rest to learn the rest level from ({len(segments)} rest segments, {len(v)} "
                             "ticks long enough for the envelope window)")
    level, sd = float(v.mean()), float(v.std())
    if not level > 0:
        raise ReferenceError("rest level is zero: every channel is silent (dead armband or disconnected)")
    sq = np.concatenate(sq_all) if sq_all and len(np.concatenate(sq_all)) else None
    dead = tuple(int(c) for c in np.flatnonzero(sq.mean(axis=0) <= 0)) if sq is not None else ()
    return RestReference(p.rule, level, sd, len(v), dead)


def fit_reference_masked(emg: np.ndarray, fs: float, rest: np.ndarray, p: OnsetParams,
                         guard_s: float = 1.0) -> RestReference:
    """:func:`fit_reference` over the runs of a recording's rest samples (``rest`` (T,) bool, e.g. repetition 0),
    each run shrunk by ``guard_s`` at both ends (reaction and release excluded). ``emg`` (T, C) filtered volts."""
    r = np.asarray(rest, bool)
    g = int(round(guard_s * fs))
    edges = np.flatnonzero(np.diff(np.concatenate([[0], r.astype(np.int8), [0]])))
    runs = [(a + g, b - g) for a, b in zip(edges[::2], edges[1::2], strict=True) if b - a > 2 * g]
    return fit_reference([np.asarray(emg[a:b], np.float64) for a, b in runs], fs, p)
