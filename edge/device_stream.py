"""Pure pieces of the real-device EMG drivers: byte framing, sample clocks, validation and chunking.

- :class:`Float32Frames`: a raw little-endian float32 byte stream (Delsys Trigno: all sensors of one
  sample, then the next sample) cut into whole samples; a TCP read may end inside a sample, the rest is
  kept for the next read.
- :class:`GridClock`: times for a stream whose samples are regular but carry no (or only jittery host)
  timestamps: ``t_k = anchor + k / fs``. Each block brings an upper bound of its samples' capture times (its
  arrival time, or the host timestamps a library stamped them with); the anchor follows the lower envelope
  of ``t_seen - k / fs`` over a sliding window (delivery only ever adds delay, so the smallest value is the
  least delayed), moving at most ``max_step`` sample periods per block so published times stay increasing.
- :class:`SampleIndexer`: sample indices for timestamps that jitter (host-stamped LSL chunks): the next
  index unless the time step exceeds ``gap_s`` (then the step says how many samples are missing); a time
  not after the previous one is refused. Indices then go through :class:`GridClock`.
- :class:`EmgAssembler`: validated sample blocks -> :class:`edge.wire.EmgChunk` in volts. Rejects (counted,
  never published) samples with a non-finite value or one beyond ``max_abs_v``, samples whose time is not
  after the last accepted one, and blocks with the wrong channel count; splits chunks at gaps
  (``> gap_factor`` sample periods between consecutive samples) and counts the gaps and the missing samples.
- :func:`parse_channels`: ``"1-12"``, ``"1,3,5-8"`` -> 0-based indices.

All times are float64 seconds; sample arrays are ``(n, channels)``.
"""

from __future__ import annotations

from collections import Counter, deque

import numpy as np

from edge import wire


def parse_channels(spec: str, total: int) -> list[int]:
    """1-based channel list ``"1-12"`` / ``"1,3,5-8"`` -> sorted unique 0-based indices < ``total``."""
    out: set[int] = set()
    for part in str(spec).split(","):
        part = part.strip()
        if not part:
            continue
        lo, sep, hi = part.partition("-")
        a, b = int(lo), int(hi) if sep else int(lo)
        if a < 1 or b > total or a > b:
            raise ValueError(f"channel range {part!r} outside 1-{total}")
        out.update(range(a - 1, b))
    if not out:
        raise ValueError("no channels selected")
    return sorted(out)


class Float32Frames:
    """Cut a little-endian float32 byte stream into samples of ``width`` values (keeps a partial sample)."""

    def __init__(self, width: int) -> None:
        self.width = int(width)
        self.sample_bytes = 4 * self.width
        self._rest = b""

    @property
    def pending(self) -> int:
        """Bytes of an incomplete sample held back."""
        return len(self._rest)

    def feed(self, data: bytes) -> np.ndarray:
        """Bytes in -> ``(n, width)`` float32 of the whole samples now complete."""
        buf = self._rest + data if self._rest else data
        n = len(buf) // self.sample_bytes
        cut = n * self.sample_bytes
        self._rest = bytes(buf[cut:])
        return np.frombuffer(buf, dtype="<f4", count=n * self.width).reshape(n, self.width)

    def reset(self) -> int:
        """Forget a partial sample (the link closed inside one); returns how many bytes were dropped."""
        dropped, self._rest = len(self._rest), b""
        return dropped


class GridClock:
    """Sample times ``anchor + k / fs`` anchored on the lower envelope of observed times (see module doc).

    ``stamp(k, t_seen)``: sample indices ``k`` (int array, increasing) and, per sample or one for the
    block, upper bounds ``t_seen`` of their capture times (s) -> their times. ``window_s``: how long an
    observation stays in the envelope (tracks a device whose rate differs slightly from ``fs``);
    ``max_step``: the largest anchor move per block, in sample periods.
    """

    def __init__(self, fs: float, window_s: float = 10.0, max_step: float = 0.25) -> None:
        self.fs = float(fs)
        self.window_s, self.max_step = float(window_s), float(max_step)
        self.anchor: float | None = None
        self._env: deque[tuple[float, float]] = deque()  # (t_seen, value), values increasing

    def reset(self) -> None:
        self.anchor = None
        self._env.clear()

    def stamp(self, k: np.ndarray, t_seen) -> np.ndarray:
        k = np.asarray(k, dtype=np.float64)
        seen = np.broadcast_to(np.asarray(t_seen, dtype=np.float64), k.shape)
        offsets = seen - k / self.fs
        i = int(np.argmin(offsets))
        value, when = float(offsets[i]), float(seen[-1])
        while self._env and self._env[-1][1] >= value:
            self._env.pop()
        self._env.append((when, value))
        while self._env[0][0] < when - self.window_s:
            self._env.popleft()
        target = self._env[0][1]
        if self.anchor is None:
            self.anchor = target
        else:
            step = self.max_step / self.fs
            self.anchor += float(np.clip(target - self.anchor, -step, step))
        return self.anchor + k / self.fs


class SampleIndexer:
    """Raw timestamps (s) -> sample indices: ``+1`` per step up to ``gap_s``, ``+round(step * fs)`` beyond.

    ``index(t) -> (k, ok)``: ``ok`` False for a time not after the previous accepted one (the sample is
    refused but keeps its index, so the samples after it are not shifted);
    ``gaps`` / ``gap_samples`` count the jumps and the samples they skip.
    """

    def __init__(self, fs: float, gap_s: float) -> None:
        self.fs, self.gap_s = float(fs), float(gap_s)
        self.k_next = 0
        self.t_prev: float | None = None
        self.gaps = self.gap_samples = 0

    def index(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(t, dtype=np.float64)
        k = np.zeros(len(t), np.int64)
        ok = np.ones(len(t), bool)
        for i, ti in enumerate(t):
            if self.t_prev is not None:
                step = ti - self.t_prev
                if not step > 0:  # a sample with a bad stamp: refused, but it still takes its index
                    ok[i] = False
                    self.k_next += 1
                    continue
                if step > self.gap_s:
                    skip = max(int(round(step * self.fs)), 1)
                    self.gaps += 1
                    self.gap_samples += skip - 1
                    self.k_next += skip - 1
            k[i] = self.k_next
            self.k_next += 1
            self.t_prev = float(ti)
        return k, ok


class EmgAssembler:
    """Validated blocks of samples (volts) with their times -> EmgChunks; rejections counted in ``counts``.

    ``feed(x, t)``: ``x`` ``(n, n_channels)`` volts, ``t`` ``(n,)`` s -> list of chunks (one per contiguous
    run). Samples must be regular within a run (``t0 + i / fs``); a run ends at a gap or a rejected sample.
    ``counts`` keys: ``rejected_shape``, ``rejected_nan``, ``rejected_range``, ``rejected_backwards``,
    ``gaps``, ``gap_samples`` (estimated missing samples), ``samples``, ``chunks``.
    """

    def __init__(self, fs: float, n_channels: int, max_abs_v: float = 10.0, gap_factor: float = 1.5) -> None:
        self.fs, self.n_channels = float(fs), int(n_channels)
        self.max_abs_v, self.gap_factor = float(max_abs_v), float(gap_factor)
        self.counts: Counter[str] = Counter()
        self.seq = 0
        self.last_t = -np.inf  # time of the last accepted sample
        self._rejected_since = 0  # samples rejected since the last accepted one

    def reject(self, reason: str, n: int = 1) -> None:
        self.counts[f"rejected_{reason}"] += int(n)

    def feed(self, x: np.ndarray, t: np.ndarray, refused: np.ndarray | None = None) -> list[wire.EmgChunk]:
        """``refused``: (n,) bool, samples the caller already rejected (and counted): dropped here, and the
        samples after them start a new run without counting a gap."""
        x = np.asarray(x)
        t = np.asarray(t, dtype=np.float64)
        if x.ndim != 2 or x.shape[1] != self.n_channels or t.shape != (x.shape[0],):
            n_bad = max(len(t), 1) if t.ndim == 1 else 1
            self.reject("shape", n_bad)
            self._rejected_since += n_bad
            return []
        if len(t) == 0:
            return []
        refused = np.zeros(len(t), bool) if refused is None else np.asarray(refused, bool)
        with np.errstate(invalid="ignore", over="ignore"):
            finite = (np.isfinite(x).all(axis=1) & np.isfinite(t)) | refused  # refused: counted by the caller
            in_range = (np.abs(np.where(np.isfinite(x), x, 0.0)) <= self.max_abs_v).all(axis=1)
        self.reject("nan", int((~finite).sum()))
        self.reject("range", int((finite & ~in_range & ~refused).sum()))
        ok = finite & in_range & ~refused
        idx = np.flatnonzero(ok)
        tv = t[idx]
        if len(tv) and not (tv[0] > self.last_t and np.all(np.diff(tv) > 0)):
            keep = np.zeros(len(tv), bool)
            last = self.last_t
            for j, tj in enumerate(tv):
                if tj > last:
                    keep[j], last = True, tj
            self.reject("backwards", int((~keep).sum()))
            idx, tv = idx[keep], tv[keep]
        if not len(idx):
            self._rejected_since += len(t)
            return []
        period = 1.0 / self.fs
        between = np.empty(len(idx), np.int64)  # rejected samples between each accepted one and the previous
        between[0] = idx[0] + self._rejected_since
        between[1:] = np.diff(idx) - 1
        self._rejected_since = int(len(t) - 1 - idx[-1])
        dt = np.diff(np.concatenate(([self.last_t], tv)))
        gap = dt > self.gap_factor * period
        if not np.isfinite(self.last_t):
            gap[0] = False
        # samples missing beyond the ones we rejected ourselves: never delivered by the device
        missing = np.round(np.where(gap, dt, 0.0) * self.fs).astype(np.int64) - 1 - between
        device_gap = gap & (missing > 0)
        if device_gap.any():
            self.counts["gaps"] += int(device_gap.sum())
            self.counts["gap_samples"] += int(missing[device_gap].sum())
        breaks = gap | (between > 0)
        breaks[0] = True
        starts = np.flatnonzero(breaks)
        ends = np.append(starts[1:], len(idx))
        out = []
        for a, b in zip(starts, ends, strict=True):
            rows = idx[a:b]
            out.append(wire.EmgChunk(self.seq, float(tv[a]), self.fs, np.ascontiguousarray(x[rows], np.float32)))
            self.seq += 1
        self.last_t = float(tv[-1])
        self.counts["samples"] += len(idx)
        self.counts["chunks"] += len(out)
        return out
