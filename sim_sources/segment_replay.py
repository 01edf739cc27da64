"""Live replay of a real subject's files ("one file per repetition x class" datasets, :mod:`sim_sources.segments`)
as the armband would stream them: each file a segment at the dataset's own rate and channel count, with a gap
between files so the fusion's front end restarts every filter and window there (never glued).

Timeline (device time, s): file k's sample i is at ``starts[k] + i / fs`` with ``starts[0] = 0`` and
``starts[k + 1] = starts[k] + n_k / fs + gap_s`` (:func:`segment_starts`). ``gap_s`` (default
:data:`DEFAULT_GAP_S`) must exceed the front end's gap tolerance (2.5 sample periods,
:meth:`edge.frontend.FrontEndParams.gap_s`); the chunk after a gap carries its own ``t0``, which is all the
front end needs to see the gap (:meth:`edge.frontend.FrontEnd.begin_emg`). Chunks never span two files.

:class:`SegmentReplayArmband` is an :class:`sim_sources.replay.EmgDriver` (a :class:`sim_sources.replay.Replay`:
``--speed``, ``--clock-offset``, ``--drift-ppm``, ``--jitter``, ``--drop``, ``--start-at`` apply as to any
replay). Files are read one at a time as the replay reaches them (memory: one file). Its ``counters()`` (in the
armband's health and ``--json`` summary) count the files and samples published.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass

import numpy as np

from edge import wire
from peers.runtime.errors import UsageError
from sim_sources.replay import Replay, ReplayParams

#: the pause between two files, s of recording time: far beyond the front end's gap tolerance (2.5 samples) and
#: shorter than the fusion's stale-stream time (250 ms) at speed 1, so the armband never looks lost between files
DEFAULT_GAP_S = 0.1


def segment_starts(lengths: Sequence[int], fs: float, gap_s: float = DEFAULT_GAP_S) -> np.ndarray:
    """Device time (s) of the first sample of each file (module doc): (K,) float64."""
    n = np.asarray(lengths, np.float64)
    if len(n) == 0:
        return np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(n[:-1] / fs + gap_s)])


@dataclass(frozen=True)
class PlacedSegment:
    """One file on the replay timeline: its name (relpath), class label, first-sample time (s), sample count."""

    name: str
    label: str
    start_t: float
    n_samples: int


def locate(placed: Sequence[PlacedSegment], fs: float, t: np.ndarray,
           tick_s: float = 0.01) -> tuple[np.ndarray, np.ndarray]:
    """(file index, exclusive end sample index within the file) of each device time ``t`` (s) of a window's last
    sample, snapped to the front end's tick grid (:mod:`edge.ticks`: tick k ends at ``floor(k * tick_s * fs +
    0.5)``); (-1, -1) where ``t`` falls in no file. Snapping absorbs the clock map's error in a command's device
    time (the fusion peer maps device times through its clock estimate: a few ms), up to half a tick."""
    t = np.asarray(t, np.float64)
    starts = np.array([p.start_t for p in placed])
    lengths = np.array([p.n_samples for p in placed], np.int64)
    step = tick_s * fs
    k = np.searchsorted(starts, t + 0.5 * tick_s, side="right") - 1
    ok = k >= 0
    kk = np.where(ok, k, 0)
    tick = np.maximum(np.round(((t - starts[kk]) * fs + 1.0) / step), 1.0)
    end = np.floor(tick * step + 0.5).astype(np.int64)
    ok &= end <= lengths[kk]
    return np.where(ok, k, -1), np.where(ok, end, -1)


class SegmentReplayArmband(Replay):
    """EmgDriver replaying ``infos`` of ``dataset`` (a :class:`sim_sources.segments.SegmentDataset`) in chunks of
    ``params.emg_chunk_s``, one file after another with ``gap_s`` between them (module doc)."""

    def __init__(self, dataset, infos: Sequence, params: ReplayParams | None = None,
                 gap_s: float = DEFAULT_GAP_S) -> None:
        if not infos:
            raise ValueError("nothing to replay: no files selected")
        if not gap_s > 0:
            raise ValueError(f"gap_s must be positive, got {gap_s}")
        # the Replay base's scheduling state, without a Recording (the files are read as the replay reaches them)
        self.rec, self.params = None, params or ReplayParams()
        self.rng = np.random.default_rng(self.params.seed)
        self.r_start, self.r_end = 0.0, np.inf
        self.w_start = None
        self._pending = None
        self._last_release = -np.inf
        self.last_release_wall = None
        self._done = False
        self.dataset, self.infos, self.gap_s = dataset, list(infos), float(gap_s)
        self.fs = float(dataset.fs)
        self.n_channels = int(dataset.n_channels)
        self.chunk = max(1, int(round(self.params.emg_chunk_s * self.fs)))
        self.placed: list[PlacedSegment] = []
        self.files_published = self.samples_published = 0
        self._items = self._schedule()

    def _schedule(self) -> Iterator:
        seq, start = 0, 0.0
        for info, seg in zip(self.infos, self.dataset.iter_segments(self.infos), strict=True):
            emg = np.ascontiguousarray(seg.emg, dtype=np.float32)
            n = len(emg)
            self.placed.append(PlacedSegment(info.relpath, info.label, start, n))
            for i in range(0, n, self.chunk):
                j = min(i + self.chunk, n)
                last = j == n
                if not self._drop():
                    yield start + (j - 1) / self.fs, seq, self._factory(seq, start + i / self.fs, emg[i:j], last)
                seq += 1
            start += n / self.fs + self.gap_s

    def _factory(self, seq: int, r0: float, samples: np.ndarray, last: bool):
        def make() -> wire.EmgChunk:
            self.samples_published += len(samples)
            self.files_published += int(last)
            return wire.EmgChunk(seq, float(self.device_time(r0)), self.fs, samples)
        return make

    def counters(self) -> dict[str, int]:
        """Files fully published and samples published so far (armband health / summary)."""
        return {"segments.published": self.files_published, "samples.published": self.samples_published}


def select_replay(dataset, subject: str, selection: dict[str, list[str]]) -> list:
    """The files of ``subject`` whose fields take the given values, in the dataset's order; UsageError (one line)
    naming an unknown subject, field value or an empty selection."""
    known = dataset.subjects()
    if subject not in known:
        raise UsageError(f"no subject {subject!r} in the data (it holds {', '.join(known)})")
    for field, values in selection.items():
        have = set(dataset.sessions(subject, field=field))
        bad = [v for v in values if v not in have]
        if bad:
            raise UsageError(f"subject {subject}: no {field} {', '.join(map(repr, bad))} in the data (it has "
                             f"{', '.join(sorted(have))})")
    infos = dataset.select(subject, **selection)
    if not infos:
        raise UsageError(f"subject {subject}: no files for {selection}")
    return infos
