"""Relabeling of movement labels to the actual EMG activity (Gijsberts et al. 2014, after Kuzborskij 2012).

The stimulus labels follow the acquisition software's cue; the real movement starts after a reaction time and
ends later or earlier than the cue. For each stimulus interval [s, e) (a run of samples with repetition > 0)
we search the movement onset t0 and offset t1 on a 10 ms grid, with
- t0 >= s + 0.1 s (no reaction is faster), t1 <= e + 1 s, t1 - t0 >= 0.3 x (e - s);
- "rest" = the analysis segment outside [t0, t1), "movement" = inside, each modelled as a multivariate
  Gaussian with its maximum-likelihood mean and covariance;
- keep the (t0, t1) of highest total log-likelihood  -n_in/2 log|S_in| - n_out/2 log|S_out| (+ constants).

Choices where the description is silent (documented, tested):
- Observations: one vector per 10 ms block (the tick grid of :mod:`edge.ticks`), each channel's RMS over the
  block (``feature="rms"``, volts). Alternatives: ``"log-rms"``, and ``"raw"`` (every EMG sample is an
  observation; sufficient statistics summed per block). On the synthetic subjects, whose true onset is the
  first pre-shaping activity, block RMS had the smallest onset error (median ~120 ms late vs ~140 ms for raw
  and ~460 ms for log-RMS, which files the weak pre-shaping under rest).
- Analysis segment: from ``pre_s`` = 1 s before the stimulus (not before the previous stimulus' end + 1 s) to
  ``post_s`` = 2 s after it (not after the next stimulus' start), so rest is seen on both sides.
- Covariances get a ridge of ``ridge`` x (mean variance of the segment) so short pieces stay invertible.
- Search: the likelihood of every candidate pair comes from cumulative sums of the sufficient statistics
  (sum x, sum x x^T) and one batched log-determinant. By default a coarse pass on a 50 ms grid is refined on
  the 10 ms grid within +-100 ms of the coarse optimum (``exhaustive=True`` scores every 10 ms pair).

Labels outside the found interval become rest (0) in ``regrasp``/``rerepetition``; the interval gets the
stimulus' grasp and repetition (it may extend up to 1 s past the stimulus end).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from edge.recording import Labels
from edge.ticks import SignalError, tick_ends


@dataclass(frozen=True)
class RelabelParams:
    """Relabeling settings, seconds. Defaults follow the description in the module docstring."""

    grid_s: float = 0.01
    onset_min_delay_s: float = 0.1
    offset_max_extra_s: float = 1.0
    min_fraction: float = 0.3
    pre_s: float = 1.0
    post_s: float = 2.0
    ridge: float = 1e-4
    feature: str = "rms"  # "rms" (block RMS, volts), "log-rms", or "raw" (the samples themselves)
    coarse_s: float = 0.05
    refine_s: float = 0.1
    exhaustive: bool = False


@dataclass(frozen=True)
class RelabeledMovement:
    """One stimulus and the movement found for it, as EMG sample indices (end exclusive)."""

    stim_start: int
    stim_end: int
    start: int
    end: int
    grasp: int
    repetition: int
    log_likelihood: float


def stimulus_intervals(labels: Labels) -> list[tuple[int, int, int, int]]:
    """Runs of constant (grasp, repetition) with repetition > 0: (start, end, grasp, repetition) sample indices."""
    rep = np.asarray(labels.repetition)
    grasp = np.asarray(labels.grasp)
    n = len(rep)
    if n == 0:
        return []
    change = np.flatnonzero((np.diff(rep) != 0) | (np.diff(grasp) != 0)) + 1
    bounds = np.concatenate([[0], change, [n]])
    return [(int(a), int(b), int(grasp[a]), int(rep[a])) for a, b in zip(bounds[:-1], bounds[1:], strict=True)
            if rep[a] > 0]


def _block_stats(emg: np.ndarray, fs: float, grid_s: float, feature: str = "rms",
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per 10 ms block: observation count (nb,), sum (nb, d), sum of outer products (nb, d, d), block starts."""
    if feature != "raw":
        f, starts = _block_features(emg, fs, grid_s, feature)
        return np.ones(len(f)), f, f[:, :, None] * f[:, None, :], starts
    x = np.asarray(emg)
    if x.ndim != 2:
        raise SignalError(f"EMG must be (T, C), got shape {x.shape}")
    ends = tick_ends(len(x), fs, grid_s)
    starts = np.concatenate([[0], ends[:-1]]).astype(np.int64)
    d = x.shape[1]
    s1 = np.zeros((len(ends), d))
    s2 = np.zeros((len(ends), d, d))
    step = 4096  # blocks per pass, bounds the (samples, d, d) temporary
    for i in range(0, len(ends), step):
        b0, b1 = starts[i], ends[min(i + step, len(ends)) - 1]
        xs = np.asarray(x[b0:b1], dtype=np.float64)
        if not np.isfinite(xs).all():
            raise SignalError("EMG contains NaN or inf")
        idx = starts[i:i + step] - b0
        s1[i:i + step] = np.add.reduceat(xs, idx, axis=0)
        s2[i:i + step] = np.add.reduceat(xs[:, :, None] * xs[:, None, :], idx, axis=0)
    return (ends - starts).astype(np.float64), s1, s2, starts


def _block_features(emg: np.ndarray, fs: float, grid_s: float, feature: str = "rms") -> tuple[np.ndarray, np.ndarray]:
    x = np.asarray(emg, dtype=np.float64)
    if x.ndim != 2:
        raise SignalError(f"EMG must be (T, C), got shape {x.shape}")
    if not np.isfinite(x).all():
        raise SignalError("EMG contains NaN or inf")
    ends = tick_ends(len(x), fs, grid_s)
    starts = np.concatenate([[0], ends[:-1]])
    cs = np.concatenate([np.zeros((1, x.shape[1])), np.cumsum(x * x, axis=0)])
    ms = (cs[ends] - cs[starts]) / (ends - starts)[:, None]
    if feature == "rms":
        return np.sqrt(ms), starts
    if feature == "log-rms":
        floor = max(float(np.median(ms)) * 1e-6, 1e-30)
        return 0.5 * np.log(np.maximum(ms, floor)), starts
    raise ValueError(f"unknown relabel feature {feature!r}: use 'rms', 'log-rms' or 'raw'")


def _loglik(s1: np.ndarray, s2: np.ndarray, n: np.ndarray, ridge: np.ndarray) -> np.ndarray:
    """-n/2 log|cov| of pieces with sums s1 (P, d), s2 (P, d, d), counts n (P,)."""
    mu = s1 / n[:, None]
    cov = s2 / n[:, None, None] - mu[:, :, None] * mu[:, None, :]
    cov = cov + ridge[None] * np.eye(s1.shape[1])[None]
    sign, logdet = np.linalg.slogdet(cov)
    return np.where(sign > 0, -0.5 * n * logdet, -np.inf)


def _search(stats: tuple[np.ndarray, np.ndarray, np.ndarray], a: int, z: int, lo0: int, hi0: int, hi1: int,
            min_len: int, p: RelabelParams, step: int) -> tuple[int, int, float]:
    """Best (i0, i1) block indices within blocks [a, z) given per-block (count, sum, sum of outer products);
    i0 in [lo0, hi0], i1 in [i0 + min_len, hi1]."""
    bn, b1, b2 = (s[a:z] for s in stats)
    d = b1.shape[1]
    s0 = np.concatenate([[0.0], np.cumsum(bn)])
    s1 = np.concatenate([np.zeros((1, d)), np.cumsum(b1, axis=0)])
    s2 = np.concatenate([np.zeros((1, d, d)), np.cumsum(b2, axis=0)])
    total1, total2, n_tot = s1[-1], s2[-1], s0[-1]
    mean_var = float(np.mean(np.diagonal(total2, axis1=0, axis2=1) / n_tot - (total1 / n_tot) ** 2))
    ridge = p.ridge * max(mean_var, 1e-30)
    ridge_arr = np.array(ridge)

    def score(i0: np.ndarray, i1: np.ndarray) -> np.ndarray:
        j0, j1 = i0 - a, i1 - a
        in1, in2 = s1[j1] - s1[j0], s2[j1] - s2[j0]
        n_in = s0[j1] - s0[j0]
        n_out = n_tot - n_in
        ok = n_out >= d + 2
        ll = _loglik(in1, in2, n_in, ridge_arr) + _loglik(total1 - in1, total2 - in2, np.maximum(n_out, 1), ridge_arr)
        return np.where(ok, ll, -np.inf)

    def grid(c0: np.ndarray, stride: int, i1_range: tuple[int, int] | None = None):
        pairs0, pairs1 = [], []
        for i0 in c0:
            first = i0 + min_len if i1_range is None else max(i0 + min_len, i1_range[0])
            last = hi1 if i1_range is None else min(hi1, i1_range[1])
            i1 = np.arange(first, last + 1, stride)
            pairs0.append(np.full(len(i1), i0))
            pairs1.append(i1)
        if not pairs0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64)
        return np.concatenate(pairs0), np.concatenate(pairs1)

    if p.exhaustive or step <= 1:
        i0s, i1s = grid(np.arange(lo0, hi0 + 1), 1)
    else:
        i0s, i1s = grid(np.arange(lo0, hi0 + 1, step), step)
        if len(i0s):
            sc = score(i0s, i1s)
            b = int(np.argmax(sc))
            r = max(int(round(p.refine_s / p.grid_s)), 1)
            c0 = np.arange(max(lo0, i0s[b] - r), min(hi0, i0s[b] + r) + 1)
            i0s, i1s = grid(c0, 1, (int(i1s[b]) - r, int(i1s[b]) + r))
    if not len(i0s):
        return lo0, min(lo0 + min_len, hi1), -np.inf
    sc = score(i0s, i1s)
    b = int(np.argmax(sc))
    return int(i0s[b]), int(i1s[b]), float(sc[b])


def relabel_intervals(emg: np.ndarray, emg_fs: float, labels: Labels,
                      params: RelabelParams | None = None) -> list[RelabeledMovement]:
    """The movement interval found for every stimulus interval of ``labels`` (EMG (T, C) volts)."""
    p = params or RelabelParams()
    if len(labels) != len(emg):
        raise SignalError(f"labels have {len(labels)} samples, EMG {len(emg)}")
    *stats, block_start = _block_stats(emg, emg_fs, p.grid_s, p.feature)
    nb = len(block_start)
    if nb == 0:
        return []
    stims = stimulus_intervals(labels)
    blk = lambda idx: int(np.clip(np.searchsorted(block_start, idx, side="right") - 1, 0, nb - 1))  # noqa: E731
    g = lambda s: int(round(s / p.grid_s))  # noqa: E731
    out = []
    for k, (s, e, grasp, rep) in enumerate(stims):
        bs, be = blk(s), blk(max(e - 1, s)) + 1
        prev_end = blk(stims[k - 1][1]) + g(p.offset_max_extra_s) if k else 0
        next_start = blk(stims[k + 1][0]) if k + 1 < len(stims) else nb
        a = max(bs - g(p.pre_s), min(prev_end, bs), 0)
        z = min(be + g(p.post_s), max(next_start, be), nb)
        length = be - bs
        min_len = max(int(np.ceil(p.min_fraction * length)), 1)
        lo0 = min(bs + g(p.onset_min_delay_s), be - 1)
        hi1 = min(be + g(p.offset_max_extra_s), z - 1)
        hi0 = hi1 - min_len
        if hi0 < lo0 or z - a < 2:
            i0, i1, ll = bs, be, -np.inf  # cannot search: keep the stimulus
        else:
            i0, i1, ll = _search(tuple(stats), a, z, lo0, hi0, hi1, min_len, p, max(g(p.coarse_s), 1))
        start = int(block_start[i0])
        end = int(block_start[i1]) if i1 < nb else len(emg)
        out.append(RelabeledMovement(s, e, start, end, grasp, rep, ll))
    return out


def relabel(emg: np.ndarray, emg_fs: float, labels: Labels, params: RelabelParams | None = None) -> Labels:
    """Labels with ``regrasp``/``rerepetition`` set to the movement intervals found in the EMG."""
    moves = relabel_intervals(emg, emg_fs, labels, params)
    regrasp = np.zeros(len(labels), dtype=np.int16)
    rerep = np.zeros(len(labels), dtype=np.int16)
    for m in moves:
        regrasp[m.start:m.end] = m.grasp
        rerep[m.start:m.end] = m.repetition
    return replace(labels, regrasp=regrasp, rerepetition=rerep)
