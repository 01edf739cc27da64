"""Marginal discrete wavelet transform (mDWT) EMG features, as NinaPro defines them (paper IV-B).

Definition (NinaPro ``getmDWTfeat.m``): for each channel of a window of N samples,
``C = wavedec(x, 3, 'db7')`` (MATLAB's default extension 'sym' = pywt's default ``'symmetric'``), and for each
of the 4 bands in the order (cA3, cD3, cD2, cD1), with s = (0, 3, 2, 1) the band's level as NinaPro's
``sReal`` lists it, the marginal ``sum(|c[:min(ceil(N / (2**s - 1)), len(c))]|)``.

Our exact reading (documented because the source is terse):
- N is the window length in samples (NinaPro's code reads ``size(x, 1)``, which is the window when its feature
  extractor calls it per window);
- for cA3 (s = 0) MATLAB divides by 2**0 - 1 = 0, giving Inf, so the approximation is never truncated;
- with N = 400 (200 ms at 2 kHz) only cD3 is truncated (58 of its 61 coefficients).

Output ordering is channel-major, as NinaPro's ``m_xk(:)'``: ``[ch0: A3, D3, D2, D1, ch1: A3, ...]``, shape
(4*C,). Features are sums of absolute values (volts), hence >= 0. Computations are float64.

Three entry points compute the same numbers:
- :func:`mdwt` — one window, directly with pywt;
- :class:`MdwtStream` — online: a ring buffer of the last N samples, one vector every ``step_s``;
- :func:`mdwt_batch` — offline over a whole recording, vectorized. It uses that the DWT is linear and
  translation-equivariant away from the window edges: interior coefficients of every window are read from
  one decimated wavelet pyramid of the whole signal per needed phase, summed with cumulative sums; the few
  edge coefficients touched by the symmetric extension come from small dense matrices derived from pywt.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import numpy as np
import pywt

from edge.ticks import SignalError, TickCounter, tick_ends

#: NinaPro's level of each band, in output order (cA3, cD3, cD2, cD1).
_BAND_LEVELS = (0, 3, 2, 1)
#: a chunk with at least this many windows is computed from its wavelet pyramid (:meth:`MdwtStream.push_checked`):
#: measured cheaper from ~7 windows of 200 ms at 2 kHz x 12 channels on, 2.5-3.8x at 30 windows
BATCH_MIN_WINDOWS = 8


class MdwtError(SignalError):
    """Bad input to the mDWT extractors (shape, non-finite values, window too short)."""


@dataclass(frozen=True)
class MdwtParams:
    """mDWT settings. Paper/NinaPro defaults: 200 ms window, one vector every 10 ms, db7, 3 levels."""

    window_s: float = 0.2
    step_s: float = 0.01
    wavelet: str = "db7"
    level: int = 3
    mode: str = "symmetric"

    def window_len(self, fs: float) -> int:
        """Window length in samples at sample rate ``fs`` (Hz)."""
        return int(round(self.window_s * fs))

    def n_bands(self) -> int:
        return self.level + 1


def band_levels(level: int) -> tuple[int, ...]:
    """NinaPro's ``sReal`` for ``level`` levels: (0, level, level - 1, ..., 1)."""
    return (0, *range(level, 0, -1))


def _keep_counts(n: int, band_lengths: list[int], level: int) -> list[int]:
    keep = []
    for s, length in zip(band_levels(level), band_lengths, strict=True):
        keep.append(length if s == 0 else min(math.ceil(n / (2**s - 1)), length))
    return keep


try:  # pywt.dwt's own kernel, without the wrapper's per-call argument handling (~40 % of a tick's mDWT)
    from pywt._extensions._dwt import dwt_axis as _dwt_axis
except ImportError:  # pragma: no cover - other PyWavelets layouts
    _dwt_axis = None


@lru_cache(maxsize=8)
def _wavelet(name: str) -> pywt.Wavelet:
    return pywt.Wavelet(name)


@lru_cache(maxsize=8)
def _mode(name: str):
    return pywt.Modes.from_object(name)


def _dwt_last_axis(a: np.ndarray, w: pywt.Wavelet, mode: str) -> tuple[np.ndarray, np.ndarray]:
    if _dwt_axis is not None and a.dtype == np.float64:
        return _dwt_axis(a, w, _mode(mode), axis=a.ndim - 1)
    return pywt.dwt(a, w, mode=mode, axis=-1)


def _mdwt_rows(x: np.ndarray, p: MdwtParams) -> np.ndarray:
    """mDWT of windows laid out along the last axis: x (..., N) float64 -> (..., bands). Same calls as
    ``pywt.wavedec`` (one ``dwt`` per level), without its per-call checks."""
    n = x.shape[-1]
    w = _wavelet(p.wavelet)
    details = []
    a = x
    for _ in range(p.level):
        a, d = _dwt_last_axis(a, w, p.mode)
        details.append(d)
    bands = [a, *details[::-1]]
    keep = _keep_counts(n, [b.shape[-1] for b in bands], p.level)
    return np.stack([np.abs(b[..., :k]).sum(axis=-1) for b, k in zip(bands, keep, strict=True)], axis=-1)


def mdwt(window: np.ndarray, params: MdwtParams | None = None) -> np.ndarray:
    """mDWT of one window (N, C) -> (4*C,) float64, channel-major. Direct pywt computation."""
    p = params or MdwtParams()
    x = np.asarray(window, dtype=np.float64)
    if x.ndim != 2 or x.shape[0] < 2:
        raise MdwtError(f"mdwt window must be (N, C) with N >= 2, got {x.shape}")
    if not np.isfinite(x).all():
        raise MdwtError("mdwt window contains NaN or inf")
    return _mdwt_rows(np.ascontiguousarray(x.T), p).reshape(-1)


def tick_end_indices(n_samples: int, fs: float, params: MdwtParams | None = None) -> np.ndarray:
    """End indices (exclusive) of the feature windows over ``n_samples`` samples: the ticks of
    :func:`edge.ticks.tick_ends` (one per ``step_s``) at which a full window of N samples exists."""
    p = params or MdwtParams()
    ends = tick_ends(n_samples, fs, p.step_s)
    return ends[ends >= p.window_len(fs)]


@dataclass(frozen=True)
class _BandPlan:
    level: int  # pyramid level of the band (cA3 and cD3: 3)
    approx: bool  # approximation (cA) or detail (cD) band
    first_row: int  # first interior coefficient index within the window's band
    n_interior: int


@dataclass(frozen=True)
class _Plan:
    bands: tuple[_BandPlan, ...]
    left_cols: int  # left edge rows use window samples [0, left_cols)
    left_matrix: np.ndarray  # (left_cols, R_left)
    left_band: np.ndarray  # (R_left,) band index of each left edge row
    right_cols: int  # right edge rows use window samples [N - right_cols, N)
    right_matrix: np.ndarray  # (right_cols, R_right)
    right_band: np.ndarray


@lru_cache(maxsize=16)
def _plan(n: int, wavelet: str, level: int, mode: str) -> _Plan | None:
    """Split each band's (kept) coefficient rows into shift-invariant interior rows and edge rows.

    None when the fast path does not apply (window too short for interior coefficients at every level) or
    fails its self-check against the direct transform; :func:`mdwt_batch` then transforms window by window."""
    try:
        plan = _build_plan(n, wavelet, level, mode)
    except MdwtError:
        return None
    p = MdwtParams(window_s=1.0, wavelet=wavelet, level=level, mode=mode)
    rng = np.random.default_rng(0)
    x = rng.standard_normal((n + 37, 2))
    starts = np.array([0, 5, 16, 37])
    fast = _batch_chunk(x, starts, n, plan, p)
    direct = np.stack([_mdwt_rows(np.ascontiguousarray(x[s:s + n].T), p) for s in starts])
    return plan if np.allclose(fast, direct, rtol=1e-10, atol=0) else None


def _build_plan(n: int, wavelet: str, level: int, mode: str) -> _Plan:
    rows_per_band = pywt.wavedec(np.eye(n), wavelet, mode=mode, level=level, axis=0)
    keep = _keep_counts(n, [b.shape[0] for b in rows_per_band], level)
    levels = [level] + list(range(level, 0, -1))
    bands, left_rows, left_band, right_rows, right_band = [], [], [], [], []
    for b, (rows, k, lev) in enumerate(zip(rows_per_band, keep, levels, strict=True)):
        dec = 2**lev
        rows = rows[:k]
        scale = np.abs(rows).max()
        mid = rows[len(rows) // 2]
        nz = np.nonzero(np.abs(mid) > 1e-14 * scale)[0]
        a0, length = int(nz[0]), int(nz[-1] - nz[0] + 1)
        g = mid[a0:a0 + length]
        if length != (pywt.Wavelet(wavelet).dec_len - 1) * (2**lev - 1) + 1:
            raise MdwtError(f"mdwt plan: band {b} has no interior coefficient (N={n})")
        interior = np.zeros(len(rows), dtype=bool)
        for j, row in enumerate(rows):
            start = a0 + dec * (j - len(rows) // 2)
            if start < 0 or start + length > n:
                continue
            expected = np.zeros(n)
            expected[start:start + length] = g
            interior[j] = np.abs(row - expected).max() <= 1e-12 * scale
        idx = np.nonzero(interior)[0]
        if len(idx) == 0 or not np.array_equal(idx, np.arange(idx[0], idx[-1] + 1)):
            raise MdwtError(f"mdwt plan: no contiguous interior for band {b} (N={n}); window too short")
        j0, j1 = int(idx[0]), int(idx[-1]) + 1
        bands.append(_BandPlan(lev, b == 0, j0, j1 - j0))
        for j in range(j0):
            left_rows.append(rows[j])
            left_band.append(b)
        for j in range(j1, len(rows)):
            right_rows.append(rows[j])
            right_band.append(b)
    left = np.array(left_rows).reshape(-1, n)
    right = np.array(right_rows).reshape(-1, n)
    left_cols = int(np.nonzero(np.abs(left).max(axis=0) > 0)[0].max() + 1) if len(left) else 0
    right_first = int(np.nonzero(np.abs(right).max(axis=0) > 0)[0].min()) if len(right) else n
    return _Plan(tuple(bands), left_cols, np.ascontiguousarray(left[:, :left_cols].T), np.array(left_band, int),
                 n - right_first, np.ascontiguousarray(right[:, right_first:].T), np.array(right_band, int))


def _batch_chunk(seg: np.ndarray, starts: np.ndarray, n: int, plan: _Plan, p: MdwtParams) -> np.ndarray:
    """mDWT of windows seg[s:s+n] for each s in ``starts`` (relative to seg). Returns (K, C, B).

    Interior coefficients: the DWT is translation-equivariant by 2 per level, so a window's interior
    level-l coefficient j is coefficient o_l + j of the whole segment's pyramid taken at the window's phases
    (o_0 = start, phase_i = o_{i-1} mod 2, o_i = (o_{i-1} - phase_i) / 2). Each needed phase pyramid is one
    ``pywt.dwt`` per level on the segment; band sums come from cumulative sums of |coefficients|.
    """
    k, c = len(starts), seg.shape[1]
    nb = len(plan.bands)
    out = np.zeros((k, c, nb))
    wav = _wavelet(p.wavelet)
    pyramid: dict[tuple[int, ...], tuple[np.ndarray, np.ndarray]] = {}

    def level(phases: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
        if phases not in pyramid:
            parent = seg if len(phases) == 1 else level(phases[:-1])[0]
            pyramid[phases] = pywt.dwt(parent[phases[-1]:], wav, mode=p.mode, axis=0)
        return pyramid[phases]

    offsets = [np.asarray(starts, dtype=np.int64)]
    phase_bits = []
    for _ in range(p.level):
        ph = offsets[-1] % 2
        phase_bits.append(ph)
        offsets.append((offsets[-1] - ph) // 2)
    for b, bp in enumerate(plan.bands):
        lev = bp.level
        code = sum(phase_bits[i] << i for i in range(lev))
        o = offsets[lev]
        for key in np.unique(code):
            sel = np.flatnonzero(code == key)
            phases = tuple(int((key >> i) & 1) for i in range(lev))
            approx, detail = level(phases)
            coef = approx if bp.approx else detail
            cs = np.concatenate([np.zeros((1, c)), np.cumsum(np.abs(coef), axis=0)])
            first = o[sel] + bp.first_row
            out[sel, :, b] = cs[first + bp.n_interior] - cs[first]
    view = np.lib.stride_tricks.sliding_window_view(seg, n, axis=0)  # (P, C, n)
    for cols, matrix, band, left in ((plan.left_cols, plan.left_matrix, plan.left_band, True),
                                     (plan.right_cols, plan.right_matrix, plan.right_band, False)):
        if not cols:
            continue
        edge = view[starts, :, :cols] if left else view[starts, :, n - cols:]  # (K, C, cols)
        vals = np.abs(edge @ matrix)  # (K, C, R); small batched products (no BLAS threads)
        for b in range(nb):
            sel = band == b
            if sel.any():
                out[:, :, b] += vals[:, :, sel].sum(axis=2)
    return out


def mdwt_batch(emg: np.ndarray, end_indices: np.ndarray, window_len: int,
               params: MdwtParams | None = None, chunk: int = 512) -> np.ndarray:
    """mDWT of the windows ``emg[e - window_len:e]`` for each ``e`` in ``end_indices`` -> (K, 4*C) float64.

    ``emg`` is (T, C) volts; end indices are exclusive and need ``window_len <= e <= T``. Equal to
    :func:`mdwt` on each window (float64 rounding), computed in chunks of ``chunk`` windows.
    """
    p = params or MdwtParams()
    x = np.asarray(emg)
    ends = np.asarray(end_indices, dtype=np.int64).reshape(-1)
    n = int(window_len)
    if x.ndim != 2:
        raise MdwtError(f"mdwt_batch: emg must be (T, C), got shape {x.shape}")
    c = x.shape[1]
    nb = p.n_bands()
    if len(ends) == 0:
        return np.zeros((0, nb * c))
    if ends.min() < n or ends.max() > len(x):
        raise MdwtError(f"mdwt_batch: end indices must lie in [{n}, {len(x)}], got [{ends.min()}, {ends.max()}]")
    plan = _plan(n, p.wavelet, p.level, p.mode)
    out = np.empty((len(ends), c, nb))
    for i in range(0, len(ends), chunk):
        e = ends[i:i + chunk]
        lo, hi = int(e.min()) - n, int(e.max())
        seg = np.asarray(x[lo:hi], dtype=np.float64)
        if not np.isfinite(seg).all():
            raise MdwtError(f"mdwt_batch: NaN or inf in emg rows [{lo}, {hi})")
        if plan is None:
            view = np.lib.stride_tricks.sliding_window_view(seg, n, axis=0)  # (P, C, n)
            out[i:i + chunk] = _mdwt_rows(np.ascontiguousarray(view[e - n - lo]), p)
        else:
            out[i:i + chunk] = _batch_chunk(seg, e - n - lo, n, plan, p)
    return out.reshape(len(ends), nb * c)


class MdwtStream:
    """Online mDWT: keeps the last N samples in a ring buffer and yields one vector per tick (``step_s``).

    Constant work per vector (one pywt transform of N x C samples), no history recomputation. Vectors are
    emitted at the ticks of :func:`tick_end_indices`, so they equal :func:`mdwt_batch` on the same stream.
    :meth:`reset` restarts the window and the tick count (e.g. after a gap).
    """

    def __init__(self, fs: float, n_channels: int, params: MdwtParams | None = None) -> None:
        self.params = params or MdwtParams()
        self.fs = float(fs)
        self.n_channels = int(n_channels)
        self.window_len = self.params.window_len(fs)
        # (C, 2N), each sample written twice: the last N samples are always the contiguous buf[:, pos:pos + N]
        self._buf = np.zeros((self.n_channels, 2 * self.window_len))
        self._ticks = TickCounter(self.fs, self.params.step_s)
        self.reset()

    def reset(self) -> None:
        """Forget the window; counting restarts at zero samples."""
        self._ticks.reset()
        self._pos = 0

    def push(self, samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Append samples (n, C). Returns (vectors (m, 4*C), end offsets (m,)) where each end offset is the
        index within ``samples`` just past the window's last sample (so the window ends at samples[off - 1])."""
        x = np.asarray(samples, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_channels:
            raise MdwtError(f"MdwtStream: expected (n, {self.n_channels}) samples, got {x.shape}")
        if not np.isfinite(x).all():
            raise MdwtError("MdwtStream: samples contain NaN or inf")
        return self.push_checked(x)

    def push_checked(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`push` of an already validated float64 (n, C) chunk.

        A chunk with fewer than :data:`BATCH_MIN_WINDOWS` windows (a live 10 ms chunk has one) goes through one
        transform call with each window as a row: the vectors are those of one call per window, bit for bit
        (tested). A chunk with more (a delayed burst, an accelerated replay: a 300 ms chunk has 30) is computed
        as :func:`mdwt_batch` computes a recording, from the wavelet pyramid of the chunk and the window before
        it: equal to float64 rounding (~1e-15 relative, tested) and several times cheaper per window."""
        before = self._ticks.count
        offsets = np.asarray(self._ticks.advance(len(x)), dtype=np.int64)
        w = self.window_len
        offs = offsets[before + offsets >= w]
        plan = None
        if len(offs) >= BATCH_MIN_WINDOWS:
            p = self.params
            plan = _plan(w, p.wavelet, p.level, p.mode)
        if plan is not None:
            # the last w samples before the chunk, then the chunk, as (w + n, C): window o starts at row o
            seg = np.concatenate([self._buf[:, self._pos:self._pos + w].T, x], axis=0)
            vecs = _batch_chunk(seg, offs, w, plan, self.params).reshape(len(offs), -1)
        elif len(offs):
            # the last w samples before the chunk, then the chunk: the window ending at chunk offset o is
            # history[:, o:o + w]
            history = np.concatenate([self._buf[:, self._pos:self._pos + w], x.T], axis=1)
            windows = np.lib.stride_tricks.sliding_window_view(history, w, axis=1)[:, offs]  # (C, m, w)
            vecs = _mdwt_rows(np.ascontiguousarray(windows.transpose(1, 0, 2)), self.params).reshape(len(offs), -1)
        self._write(x)
        if not len(offs):
            return np.zeros((0, self.params.n_bands() * self.n_channels)), np.zeros(0, dtype=np.int64)
        return vecs, offs

    def _write(self, chunk: np.ndarray) -> None:
        # Each sample is written twice (pos and pos + w) so buf[:, pos:pos + w] is always the last w samples.
        w = self.window_len
        for row in range(0, len(chunk), w):
            part = chunk[row:row + w].T
            m = part.shape[1]
            first = min(m, w - self._pos)
            self._buf[:, self._pos:self._pos + first] = part[:, :first]
            self._buf[:, self._pos + w:self._pos + w + first] = part[:, :first]
            rest = m - first
            if rest:
                self._buf[:, :rest] = part[:, first:]
                self._buf[:, w:w + rest] = part[:, first:]
            self._pos = (self._pos + m) % w
