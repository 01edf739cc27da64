"""Gaze volatility, adaptive threshold and fixation events (paper III-A).

Volatility of the gaze over the trailing tau_gaze = 300 ms, as the paper writes it: the mean Euclidean distance
of the gaze points (normalized scene coordinates) to their centroid. A fixation is when the volatility is below
a threshold during a grasp onset (:mod:`edge.onsets`); the threshold is the 40th percentile of the volatility,
recomputed every 0.5 s.

Choices where the paper is silent (documented, tested):
- Evaluation: once per 10 ms tick (the onset grid), on the raw gaze samples with time in (t - tau_gaze, t],
  at the gaze's own rate. The paper upsamples (holds) gaze to the EMG rate; with a uniform gaze rate the held
  series weights every gaze sample equally, so this is the same statistic up to the window edges (one gaze
  sample), without 20x repeated work.
- Invalid gaze: only valid samples enter the statistic; a window counts only if its newest sample is valid,
  it has >= ``min_samples`` valid samples and a valid share >= ``min_valid_fraction``. Otherwise the volatility
  is NaN and no fixation can start (or continue). Non-finite coordinates are treated as invalid.
- Threshold history: the 40th percentile of the finite volatility values of the last ``history_s`` = 30 s of
  ticks (causal, trailing), recomputed on every ``update_s`` = 0.5 s tick (global tick count); undefined (no
  fixations) until ``min_history_s`` = 1 s of finite values exist. Before the first update: undefined.
- Events: a fixation STARTS at the first tick where volatility < threshold while an onset is active, once per
  run of consecutive below-threshold ticks (a fixation that began before the onset is reported when the onset
  arrives, with the time it has already lasted). One start event per fixation (what the fusion peer needs to
  fetch the frame and compute the CNN feature); one end event (same id, ``ended=True``, final duration) at
  the first tick the condition fails or when the stream is reset after a gap.
- ``t`` is the detection tick time; ``duration`` the time the volatility has been below threshold so far
  (tick time minus ``start``, the first tick of the run); ``x, y`` the window centroid and
  ``dispersion`` the volatility at detection; ``confidence`` the valid share of the window.

The online :class:`FixationDetector` and the vectorized :func:`fixations_offline` use the same arithmetic
(sequential prefix sums) and give identical values and events.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from edge.ticks import SignalError


@dataclass(frozen=True)
class FixationParams:
    """Fixation detection settings: windows in seconds, ``percentile`` in percent, normalized gaze units."""

    gaze_s: float = 0.3
    percentile: float = 40.0
    update_s: float = 0.5
    history_s: float = 30.0
    min_history_s: float = 1.0
    min_samples: int = 3
    min_valid_fraction: float = 0.5
    step_s: float = 0.01

    def update_ticks(self) -> int:
        return max(int(round(self.update_s / self.step_s)), 1)

    def history_ticks(self) -> int:
        return max(int(round(self.history_s / self.step_s)), 1)

    def min_history_ticks(self) -> int:
        return max(int(round(self.min_history_s / self.step_s)), 1)


@dataclass(frozen=True)
class Fixation:
    """A fixation event (Pupil-like). Times in seconds, positions normalized [0, 1]^2, origin top-left."""

    id: int
    t: float  # detection time (tick time)
    start: float  # first tick time of the below-threshold run
    duration: float  # below-threshold time so far (start event) or in total (end event)
    x: float
    y: float
    dispersion: float  # volatility at detection: mean distance to the centroid, normalized units
    onset_id: int
    threshold: float
    confidence: float  # valid share of the gaze window
    ended: bool = False
    method: str = "bollinger-volatility"

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class GazeTrack:
    """Per-tick gaze values (K,): volatility, threshold in force, centroid x/y, valid share of the window."""

    volatility: np.ndarray
    threshold: np.ndarray
    x: np.ndarray
    y: np.ndarray
    confidence: np.ndarray

    @staticmethod
    def concatenate(parts: list[GazeTrack]) -> GazeTrack:
        names = ("volatility", "threshold", "x", "y", "confidence")
        if not parts:
            return GazeTrack(*(np.zeros(0) for _ in names))
        return GazeTrack(*(np.concatenate([getattr(p, f) for p in parts]) for f in names))


def window_volatility(vxy: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, ...]:
    """Volatility and centroid of the valid gaze points vxy[lo_k:hi_k] for each k -> (v, cx, cy), each (K,).

    Sums are sequential prefix sums along the window, so one window or many give the same rounding.
    Windows with no point give NaN.
    """
    lo = np.asarray(lo, dtype=np.int64)
    counts = np.asarray(hi, dtype=np.int64) - lo
    k = len(lo)
    w = int(counts.max()) if k else 0
    if w <= 0:
        nan = np.full(k, np.nan)
        return nan, nan.copy(), nan.copy()
    idx = np.minimum(lo[:, None] + np.arange(w)[None, :], max(len(vxy) - 1, 0))
    pts = vxy[idx]  # (K, W, 2); entries past the count are ignored: only prefix sums up to count-1 are read
    last = np.maximum(counts - 1, 0)
    rows = np.arange(k)
    n = np.maximum(counts, 1).astype(np.float64)
    csum = np.cumsum(pts, axis=1)[rows, last]  # (K, 2)
    cx, cy = csum[:, 0] / n, csum[:, 1] / n
    dist = np.sqrt((pts[:, :, 0] - cx[:, None]) ** 2 + (pts[:, :, 1] - cy[:, None]) ** 2)
    v = np.cumsum(dist, axis=1)[rows, last] / n
    empty = counts <= 0
    v[empty], cx[empty], cy[empty] = np.nan, np.nan, np.nan
    return v, cx, cy


def _window_ok(n_all: np.ndarray, n_valid: np.ndarray, newest_valid: np.ndarray, p: FixationParams) -> np.ndarray:
    return (n_all > 0) & newest_valid & (n_valid >= p.min_samples) & (n_valid >= p.min_valid_fraction * n_all)


def _percentile_threshold(values: np.ndarray, p: FixationParams) -> float:
    finite = values[np.isfinite(values)]
    if len(finite) < p.min_history_ticks():
        return float("nan")
    return float(np.percentile(finite, p.percentile))


def _check_gaze(t: np.ndarray, xy: np.ndarray, valid: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    xy = np.asarray(xy, dtype=np.float64)
    valid = np.asarray(valid).reshape(-1).astype(bool)
    if xy.shape != (len(t), 2) or valid.shape != (len(t),):
        raise SignalError(f"gaze shapes disagree: t {t.shape}, xy {xy.shape}, valid {valid.shape}")
    if not np.isfinite(t).all():
        raise SignalError("gaze times contain NaN or inf")
    if len(t) > 1 and np.any(np.diff(t) <= 0):
        raise SignalError("gaze times must be strictly increasing")
    valid = valid & np.isfinite(xy).all(axis=1)
    return t, xy, valid


def fixations_offline(gaze_t: np.ndarray, gaze_xy: np.ndarray, gaze_valid: np.ndarray, tick_t: np.ndarray,
                      active: np.ndarray, onset_id: np.ndarray, segment_start: np.ndarray | None = None,
                      params: FixationParams | None = None, chunk: int = 50_000,
                      ) -> tuple[GazeTrack, list[Fixation], list[Fixation]]:
    """Vectorized twin of :class:`FixationDetector` over a whole recording.

    ``tick_t`` (K,) tick times, ``active``/``onset_id`` (K,) from the onset stage, ``segment_start`` (K,) True
    on the first tick after a reset (gap). Returns the per-tick track, the start events and the end events.
    """
    p = params or FixationParams()
    gt, gxy, gv = _check_gaze(gaze_t, gaze_xy, gaze_valid)
    tick_t = np.asarray(tick_t, dtype=np.float64)
    k = len(tick_t)
    seg = np.zeros(k, bool) if segment_start is None else np.asarray(segment_start, bool)
    vt, vxy = gt[gv], gxy[gv]
    lo_all = np.searchsorted(gt, tick_t - p.gaze_s, side="right")
    hi_all = np.searchsorted(gt, tick_t, side="right")
    vlo = np.searchsorted(vt, tick_t - p.gaze_s, side="right")
    vhi = np.searchsorted(vt, tick_t, side="right")
    newest_valid = np.where(hi_all > 0, gv[np.maximum(hi_all - 1, 0)] if len(gv) else False, False)
    ok = _window_ok(hi_all - lo_all, vhi - vlo, newest_valid, p)
    v, cx, cy = (np.full(k, np.nan) for _ in range(3))
    widest = int((vhi - vlo).max()) if k else 0
    chunk = max(64, min(chunk, 2_000_000 // max(widest, 1)))  # bounds the (chunk, widest, 2) temporary
    for i in range(0, k, chunk):
        s = slice(i, i + chunk)
        v[s], cx[s], cy[s] = window_volatility(vxy, vlo[s], vhi[s])
    v[~ok], cx[~ok], cy[~ok] = np.nan, np.nan, np.nan
    n_all = np.maximum(hi_all - lo_all, 1)
    conf = np.where(ok, (vhi - vlo) / n_all, 0.0)
    # threshold: recomputed on global ticks g = 1, 2, ... with g % n_update == 0, held in between
    n_up, n_hist = p.update_ticks(), p.history_ticks()
    thr = np.full(k, np.nan)
    current = float("nan")
    last = 0
    for g in range(n_up, k + 1, n_up):
        thr[last:g - 1] = current
        current = _percentile_threshold(v[max(g - n_hist, 0):g], p)
        last = g - 1
    thr[last:] = current
    with np.errstate(invalid="ignore"):
        cond = ok & (v < thr)
    track = GazeTrack(v, thr, cx, cy, conf)
    starts, ends = _events(tick_t, cond, np.asarray(active, bool), np.asarray(onset_id), seg, track)
    return track, starts, ends


def _events(tick_t, cond, active, onset_id, seg, track: GazeTrack) -> tuple[list[Fixation], list[Fixation]]:
    k = len(tick_t)
    if k == 0:
        return [], []
    # runs of cond, broken at segment starts
    prev = np.concatenate([[False], cond[:-1]]) & ~seg
    run_start = np.flatnonzero(cond & ~prev)
    nxt = np.concatenate([cond[1:] & ~seg[1:], [False]])
    run_end = np.flatnonzero(cond & ~nxt)  # inclusive
    starts, ends = [], []
    fid = 0
    for r0, r1 in zip(run_start, run_end, strict=True):
        act = np.flatnonzero(active[r0:r1 + 1])
        if not len(act):
            continue
        i = r0 + int(act[0])
        fid += 1
        fix = Fixation(fid, float(tick_t[i]), float(tick_t[r0]), float(tick_t[i] - tick_t[r0]),
                       float(track.x[i]), float(track.y[i]),
                       float(track.volatility[i]), int(onset_id[i]), float(track.threshold[i]),
                       float(track.confidence[i]))
        starts.append(fix)
        after = r1 + 1
        if after < k:  # ended by the condition failing, or by a reset (segment start) at tick ``after``
            ends.append(_ended(fix, float(tick_t[r1] - tick_t[r0])))
    return starts, ends


def _ended(fix: Fixation, duration: float) -> Fixation:
    d = {f: getattr(fix, f) for f in fix.__dataclass_fields__}
    d.update(duration=duration, ended=True)
    return Fixation(**d)


class FixationDetector:
    """Online fixation detector: ``push_gaze`` samples as they arrive, ``tick`` once per 10 ms tick.

    Gaze for a tick must be pushed before the tick (samples up to the tick time). Constant work per tick
    (one window of ~30 gaze samples; a percentile of the 30 s history every 0.5 s). The gaze buffer keeps
    ``RETENTION_S`` behind the newest gaze sample (and nothing older than a window before the last tick),
    so it stays small even when the EMG stream stalls.
    """

    RETENTION_S = 5.0

    def __init__(self, params: FixationParams | None = None) -> None:
        self.params = params or FixationParams()
        p = self.params
        self._t = np.zeros(0)
        self._valid = np.zeros(0, bool)
        self._vt = np.zeros(0)
        self._vxy = np.zeros((0, 2))
        self._hist = np.full(p.history_ticks(), np.nan)
        self._g = 0  # global tick count (not reset by gaps)
        self._thr = float("nan")
        self._last_gaze_t = -np.inf
        self._next_id = 1
        self.rejected_gaze = 0  # non-finite coordinates marked invalid
        self._clear_run()

    def _clear_run(self) -> None:
        self._run_t0: float | None = None  # first tick time of the current below-threshold run
        self._open: Fixation | None = None
        self._run_last_t = 0.0

    def reset(self) -> list[Fixation]:
        """Break the current run (after a gap); returns the end event of an open fixation, if any."""
        out = []
        if self._open is not None:
            out.append(_ended(self._open, self._run_last_t - self._run_t0))
        self._clear_run()
        return out

    def push_gaze(self, t: np.ndarray, xy: np.ndarray, valid: np.ndarray) -> None:
        t, xy, valid_ok = _check_gaze(t, xy, valid)
        if not len(t):
            return
        if t[0] <= self._last_gaze_t:
            raise SignalError(f"gaze time went backwards: {t[0]:.6f} after {self._last_gaze_t:.6f}")
        self.rejected_gaze += int(np.sum(np.asarray(valid, bool).reshape(-1) & ~valid_ok))
        self._last_gaze_t = float(t[-1])
        self._t = np.concatenate([self._t, t])
        self._valid = np.concatenate([self._valid, valid_ok])
        self._vt = np.concatenate([self._vt, t[valid_ok]])
        self._vxy = np.concatenate([self._vxy, xy[valid_ok]])
        self._trim(self._last_gaze_t - self.RETENTION_S)

    def _trim(self, t_now: float) -> None:
        # keep a margin of one window before the oldest point any tick at or after t_now can need
        keep_after = t_now - 2 * self.params.gaze_s
        if len(self._t) > 256 and self._t[0] < keep_after:
            i = int(np.searchsorted(self._t, keep_after))
            self._t, self._valid = self._t[i:], self._valid[i:]
            j = int(np.searchsorted(self._vt, keep_after))
            self._vt, self._vxy = self._vt[j:], self._vxy[j:]

    def _window_track(self, tick_t: np.ndarray, track: GazeTrack) -> np.ndarray:
        """Fill ``track``'s volatility, centroid and confidence of the ticks whose window is usable; -> that
        mask (k,). :func:`window_volatility` sums in window order, so one tick per call or many give the same
        numbers, and equal :func:`fixations_offline` (tested)."""
        p = self.params
        lo_all = np.searchsorted(self._t, tick_t - p.gaze_s, side="right")
        hi_all = np.searchsorted(self._t, tick_t, side="right")
        vlo = np.searchsorted(self._vt, tick_t - p.gaze_s, side="right")
        vhi = np.searchsorted(self._vt, tick_t, side="right")
        n_all, n_valid = hi_all - lo_all, vhi - vlo
        newest = (self._valid[np.maximum(hi_all - 1, 0)] & (hi_all > 0) if len(self._valid)
                  else np.zeros(len(tick_t), bool))
        ok = _window_ok(n_all, n_valid, newest, p)
        if ok.any():
            v, cx, cy = window_volatility(self._vxy, vlo[ok], vhi[ok])
            track.volatility[ok], track.x[ok], track.y[ok] = v, cx, cy
            track.confidence[ok] = n_valid[ok] / np.maximum(n_all[ok], 1)
        return ok

    def tick(self, tick_t: np.ndarray, active: np.ndarray, onset_id: np.ndarray,
             ) -> tuple[GazeTrack, list[Fixation], list[Fixation]]:
        """Evaluate ticks (k,) in order. Returns their track values, start events and end events."""
        p = self.params
        tick_t = np.asarray(tick_t, dtype=np.float64)
        k = len(tick_t)
        track = GazeTrack(*(np.full(k, np.nan) for _ in range(4)), np.zeros(k))
        starts, ends = [], []
        # the windows of all k ticks at once (the gaze they read is already here), with the operations of
        # the per-window formulas (same rounding); the threshold and the fixation state then advance tick by tick
        ok = self._window_track(tick_t, track)
        for i, t in enumerate(tick_t):
            v = track.volatility[i]
            self._g += 1
            self._hist[(self._g - 1) % len(self._hist)] = v
            if self._g % p.update_ticks() == 0:
                n = min(self._g, len(self._hist))
                self._thr = _percentile_threshold(self._hist[:n] if self._g < len(self._hist) else self._hist, p)
            track.threshold[i] = self._thr
            cond = bool(ok[i]) and v < self._thr
            if cond:
                if self._run_t0 is None:
                    self._run_t0 = float(t)
                self._run_last_t = float(t)
                if self._open is None and bool(active[i]):
                    self._open = Fixation(self._next_id, float(t), self._run_t0, float(t) - self._run_t0,
                                          float(track.x[i]), float(track.y[i]), float(v), int(onset_id[i]),
                                          float(self._thr), float(track.confidence[i]))
                    self._next_id += 1
                    starts.append(self._open)
            else:
                if self._open is not None:
                    ends.append(_ended(self._open, self._run_last_t - self._run_t0))
                self._clear_run()
        if k:
            self._trim(float(tick_t[-1]))
        return track, starts, ends
