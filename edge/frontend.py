"""The combined online signal front end (paper III-A + IV-B) and its vectorized offline twin.

Per EMG chunk: powerline notch (causal) -> RMS / AvgRmsEmg / Bollinger onsets -> gaze volatility, adaptive
threshold and fixation events -> mDWT feature vectors, all on the shared 10 ms tick grid (:mod:`edge.ticks`).
Input is ALREADY TIME-ALIGNED (one clock for EMG and gaze; the fusion pipeline aligns devices first).

Online: ``FrontEnd.push_gaze(t, xy, valid)`` as gaze arrives, ``FrontEnd.push_emg(t_first, samples)`` per EMG
chunk; gaze up to the chunk's last sample time must have been pushed before the chunk. A live caller can split
``push_emg`` into ``begin_emg`` (filter + mDWT: what the grasp decision needs) and ``finish_emg`` (onsets, gaze
volatility, fixations), pushing the chunk's gaze in between, so its command goes out before the tracking work.
Offline:
``process_recording(rec, config)`` gives the same :class:`FrontEndOutput` for the whole recording.

Time and bad input (documented, tested):
- Sample i of a chunk is at ``t_first + i / fs``; a tick's time is the time of its last EMG sample.
  The offline twin reads ``rec.emg_t``; both agree when timestamps are regular within chunks.
- A gap (next chunk later than the previous chunk's last sample + ``max_gap_s``, default 2.5 sample periods)
  resets every window (filter state, RMS, Bollinger, mDWT, the gaze run; an open fixation ends), and
  ``reset`` counts it; the offline twin splits the recording at the same gaps. The volatility threshold
  history and the onset/fixation ids continue across gaps.
- Time going backwards (a chunk starting before previous last sample + half a period), a channel-count change,
  NaN/inf samples, malformed gaze: :class:`edge.ticks.SignalError`, raised before any state changes, so the
  caller can count and drop the chunk and continue.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from edge.fixations import Fixation, FixationDetector, FixationParams, GazeTrack, fixations_offline
from edge.mdwt import MdwtParams, MdwtStream, mdwt_batch, tick_end_indices
from edge.onsets import OnsetDetector, OnsetParams, OnsetTrack, onsets_offline
from edge.powerline import PowerlineFilter, PowerlineParams, causal_powerline
from edge.recording import Recording
from edge.ticks import SignalError


@dataclass(frozen=True)
class FrontEndConfig:
    """Per-stage parameters (paper defaults) and the gap tolerance (seconds; None = 2.5 sample periods)."""

    powerline: PowerlineParams = field(default_factory=PowerlineParams)
    onsets: OnsetParams = field(default_factory=OnsetParams)
    fixations: FixationParams = field(default_factory=FixationParams)
    mdwt: MdwtParams = field(default_factory=MdwtParams)
    max_gap_s: float | None = None

    def __post_init__(self) -> None:
        steps = {self.onsets.step_s, self.fixations.step_s, self.mdwt.step_s}
        if len(steps) != 1:
            raise ValueError(f"onsets, fixations and mdwt must share one tick step_s, got {sorted(steps)}")

    def gap_s(self, fs: float) -> float:
        return 2.5 / fs if self.max_gap_s is None else float(self.max_gap_s)


def config_from_json(d: dict | None) -> FrontEndConfig:
    """The :class:`FrontEndConfig` of ``dataclasses.asdict(config)`` (a model's ``feature_settings["frontend"]``),
    so the online front end computes the features the model was trained on (mDWT window/wavelet/levels, notch
    frequency); missing stages or fields keep their defaults, unknown fields are ignored."""
    d = d or {}
    kinds = {"powerline": PowerlineParams, "onsets": OnsetParams, "fixations": FixationParams, "mdwt": MdwtParams}
    parts = {}
    for name, cls in kinds.items():
        given = d.get(name) or {}
        parts[name] = cls(**{k: v for k, v in given.items() if k in cls.__dataclass_fields__})
    return FrontEndConfig(**parts, max_gap_s=d.get("max_gap_s"))


@dataclass
class FrontEndOutput:
    """Everything the front end produced for some ticks (one push, or a whole recording).

    ``tick_t`` (K,) tick times s; ``segment_start`` (K,) True on the first tick after a start or reset;
    ``onsets``/``gaze`` per-tick tracks; ``features`` (M, 4C) mDWT vectors (volts) with their tick times
    ``feature_t`` (M,) and absolute exclusive end sample indices ``feature_end`` (M,) (counted over all samples
    pushed); ``fixations`` start events and ``fixation_ends`` end events; ``resets`` the gaps seen.
    """

    tick_t: np.ndarray
    segment_start: np.ndarray
    onsets: OnsetTrack
    gaze: GazeTrack
    features: np.ndarray
    feature_t: np.ndarray
    feature_end: np.ndarray
    fixations: list[Fixation]
    fixation_ends: list[Fixation]
    resets: int = 0

    @staticmethod
    def concatenate(parts: list[FrontEndOutput], n_features: int) -> FrontEndOutput:
        def cat(name: str, empty: np.ndarray) -> np.ndarray:
            return np.concatenate([getattr(p, name) for p in parts]) if parts else empty

        return FrontEndOutput(
            cat("tick_t", np.zeros(0)), cat("segment_start", np.zeros(0, bool)),
            OnsetTrack.concatenate([p.onsets for p in parts]), GazeTrack.concatenate([p.gaze for p in parts]),
            np.concatenate([p.features for p in parts]) if parts else np.zeros((0, n_features)),
            cat("feature_t", np.zeros(0)), cat("feature_end", np.zeros(0, np.int64)),
            [f for p in parts for f in p.fixations], [f for p in parts for f in p.fixation_ends],
            sum(p.resets for p in parts))


@dataclass(frozen=True)
class EmgFeatures:
    """The mDWT vectors of one chunk: ``vectors`` (M, 4C) volts, tick times ``t`` (M,) s, absolute exclusive end
    sample indices ``end`` (M,)."""

    vectors: np.ndarray
    t: np.ndarray
    end: np.ndarray


class FrontEnd:
    """Online, causal front end for one user (see the module docstring)."""

    def __init__(self, emg_fs: float, n_channels: int, config: FrontEndConfig | None = None) -> None:
        self.config = config or FrontEndConfig()
        self.fs = float(emg_fs)
        self.n_channels = int(n_channels)
        c = self.config
        self.powerline = PowerlineFilter(self.fs, self.n_channels, c.powerline)
        self.onsets = OnsetDetector(self.fs, self.n_channels, c.onsets)
        self.mdwt = MdwtStream(self.fs, self.n_channels, c.mdwt)
        self.fixations = FixationDetector(c.fixations)
        self.n_features = c.mdwt.n_bands() * self.n_channels
        self._last_t: float | None = None  # time of the last EMG sample pushed
        self._total = 0  # samples pushed since creation
        self._fresh = True  # next tick is a segment start
        self.resets = 0
        self._pending: tuple | None = None  # (t_first, filtered chunk, features, fixation ends, reset) begun

    def push_gaze(self, t: np.ndarray, xy: np.ndarray, valid: np.ndarray) -> None:
        """Gaze samples: times (m,) s, positions (m, 2) normalized, validity (m,). Strictly increasing times."""
        self.fixations.push_gaze(t, xy, valid)

    def push_emg(self, t_first: float, samples: np.ndarray) -> FrontEndOutput:
        """One EMG chunk (n, C) volts whose first sample is at ``t_first`` s. Returns this chunk's ticks."""
        self.begin_emg(t_first, samples)
        return self.finish_emg()

    def begin_emg(self, t_first: float, samples: np.ndarray) -> EmgFeatures:
        """First half of :meth:`push_emg`: validate, filter and compute the chunk's mDWT vectors (what a grasp
        decision needs); :meth:`finish_emg` then tracks onsets and fixations on the same filtered samples and
        returns the full output. Splitting lets a live caller publish its command before the tracking work.
        Raises SignalError (no state changed) on bad input, RuntimeError if the previous chunk is unfinished."""
        if self._pending is not None:
            raise RuntimeError("FrontEnd.begin_emg: finish_emg() the previous chunk first")
        x = np.asarray(samples)
        if x.ndim != 2 or x.shape[1] != self.n_channels:
            raise SignalError(f"EMG chunk must be (n, {self.n_channels}), got shape {x.shape}")
        if not np.isfinite(x).all():
            raise SignalError("EMG chunk contains NaN or inf")
        t_first = float(t_first)
        if not np.isfinite(t_first):
            raise SignalError(f"EMG chunk time is not finite: {t_first}")
        ends: list[Fixation] = []
        reset = 0
        if self._last_t is not None and len(x):
            dt = t_first - self._last_t
            if dt < 0.5 / self.fs:
                raise SignalError(f"EMG time went backwards: chunk at {t_first:.6f} s, "
                                  f"last sample {self._last_t:.6f} s")
            if dt > self.config.gap_s(self.fs):
                ends += self._reset()
                reset = 1
        y = self.powerline.process_checked(np.asarray(x, dtype=np.float64))
        vecs, foffs = self.mdwt.push_checked(y)
        features = EmgFeatures(vecs, t_first + (foffs - 1) / self.fs, self._total + foffs)
        self._pending = (t_first, y, features, ends, reset)
        if len(x):
            self._total += len(x)
            self._last_t = t_first + (len(x) - 1) / self.fs
        return features

    def finish_emg(self) -> FrontEndOutput:
        """Second half of :meth:`push_emg` for the chunk given to :meth:`begin_emg`: onsets, gaze volatility and
        fixations (gaze up to the chunk's last sample must have been pushed). Returns the chunk's full output."""
        if self._pending is None:
            raise RuntimeError("FrontEnd.finish_emg: no chunk begun")
        t_first, y, features, ends, reset = self._pending
        self._pending = None
        offs, track = self.onsets.push_checked(y)
        tick_t = t_first + (offs - 1) / self.fs
        seg = np.zeros(len(offs), bool)
        if len(offs) and self._fresh:
            seg[0] = True
            self._fresh = False
        gaze, starts, more_ends = self.fixations.tick(tick_t, track.active, track.onset_id)
        return FrontEndOutput(tick_t, seg, track, gaze, features.vectors, features.t, features.end,
                              starts, ends + more_ends, reset)

    @property
    def emg_pending(self) -> bool:
        """True between :meth:`begin_emg` and :meth:`finish_emg`."""
        return self._pending is not None

    def _reset(self) -> list[Fixation]:
        self.powerline.reset()
        self.onsets.reset()
        self.mdwt.reset()
        self.resets += 1
        self._fresh = True
        return self.fixations.reset()


def segments(emg_t: np.ndarray, fs: float, config: FrontEndConfig | None = None) -> list[tuple[int, int]]:
    """Continuous pieces [a, b) of a recording's EMG, split where the time steps by more than the gap tolerance.
    Raises SignalError where time goes backwards."""
    cfg = config or FrontEndConfig()
    t = np.asarray(emg_t, dtype=np.float64)
    if len(t) == 0:
        return []
    if not np.isfinite(t).all():
        raise SignalError("EMG times contain NaN or inf")
    dt = np.diff(t)
    back = np.flatnonzero(dt < 0.5 / fs)
    if len(back):
        raise SignalError(f"EMG time goes backwards at sample {int(back[0]) + 1} ({t[back[0] + 1]:.6f} s)")
    cuts = np.flatnonzero(dt > cfg.gap_s(fs)) + 1
    bounds = np.concatenate([[0], cuts, [len(t)]])
    return [(int(a), int(b)) for a, b in zip(bounds[:-1], bounds[1:], strict=True)]


def process_recording(rec: Recording, config: FrontEndConfig | None = None) -> FrontEndOutput:
    """Offline, vectorized twin of :class:`FrontEnd` over a whole recording (same ticks, values and events)."""
    cfg = config or FrontEndConfig()
    fs = rec.emg_fs
    n_feat = cfg.mdwt.n_bands() * rec.n_channels
    window = cfg.mdwt.window_len(fs)
    tick_t, seg_start, tracks, feats, feat_t, feat_end = [], [], [], [], [], []
    last_id = 0
    pieces = segments(rec.emg_t, fs, cfg)
    for a, b in pieces:
        y = causal_powerline(np.asarray(rec.emg[a:b]), fs, cfg.powerline)
        ends, track = onsets_offline(y, fs, cfg.onsets, last_id)
        if len(track.onset_id):
            last_id = int(track.onset_id[-1])
        tick_t.append(rec.emg_t[a + ends - 1])
        s = np.zeros(len(ends), bool)
        s[:1] = True
        seg_start.append(s)
        tracks.append(track)
        fe = tick_end_indices(b - a, fs, cfg.mdwt)
        feats.append(mdwt_batch(y, fe, window, cfg.mdwt) if len(fe) else np.zeros((0, n_feat)))
        feat_t.append(rec.emg_t[a + fe - 1])
        feat_end.append(a + fe)
    def cat(parts: list[np.ndarray], empty: np.ndarray) -> np.ndarray:
        return np.concatenate(parts) if parts else empty

    tick_t_all = cat(tick_t, np.zeros(0))
    onsets = OnsetTrack.concatenate(tracks)
    segs = cat(seg_start, np.zeros(0, bool))
    gaze, starts, ends_ = fixations_offline(rec.gaze_t, rec.gaze_xy, rec.gaze_valid, tick_t_all, onsets.active,
                                            onsets.onset_id, segs, cfg.fixations)
    return FrontEndOutput(tick_t_all, segs, onsets, gaze, cat(feats, np.zeros((0, n_feat))),
                          cat(feat_t, np.zeros(0)), cat(feat_end, np.zeros(0, np.int64)), starts, ends_,
                          max(len(pieces) - 1, 0))
