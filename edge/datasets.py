"""Learning samples from a recording: mDWT windows, held CNN features, labels, repetitions, sub-sampling.

One sample per 10 ms tick (``mdwt.step_s``; the test rate of the paper), at the tick grid of
:mod:`edge.ticks` shared with the online front end:
- ``emg``: the mDWT vectors of the online front end's offline twin (:func:`edge.frontend.process_recording`:
  causal powerline filter, then :func:`edge.mdwt.mdwt_batch` of the 200 ms window ending at each tick, windows
  restarting after gaps) — exactly what the fusion peer computes online (the paper filtered offline; how is
  unstated);
- ``t``: time of the window's last EMG sample (seconds); labels are taken at that sample;
- ``grasp``: relabeled grasp (``Labels.best_grasp``: ``regrasp`` when present);
- visual cue: the feature of the latest detected fixation at or before ``t`` (:func:`edge.feature_hold.
  hold_indices`; paper III-B: held until the next fixation). Before the first fixation there is none:
  ``visual_index == -1``; those samples are predicted EMG-only (the model's fallback) and left out of the
  multi-cue training set. Features are stored once per fixation (``visual_table`` (K, dim)) and indexed.

Repetitions and splits: ``Labels.repetition`` is 1..4 during a movement and 0 at rest. Each rest sample is
assigned to the repetition of the NEXT movement (rest after the last movement: to the last movement), so one
repetition = the rest preceding a grasp + the grasp, which is how the paper's normalized-error analysis
describes a prehension ("a grasp preceded by a rest phase"). ``segment`` numbers these (rest + movement)
stretches: they are contiguous in time, and the sequence metrics (majority vote, MER, delay) never cross them.

Sub-sampling is by time: the training set keeps every ``train_step_s / test_step_s``-th tick (100 ms), the
hyper-parameter set every ``hyper_step_s / test_step_s``-th (400 ms), so 1926 Hz works like 2 kHz.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field, replace

import numpy as np

from edge.feature_hold import hold_indices
from edge.frontend import FrontEndOutput, FrontEndParams, process_recording
from edge.recording import Labels, Recording, RecordingError
from edge.relabel import relabel as _relabel


@dataclass(frozen=True)
class SamplingParams:
    """Sub-sampling as times (paper IV-B at 2 kHz: test x20 = 10 ms, train x200 = 100 ms, hyper-opt x800 = 400 ms)."""

    test_step_s: float = 0.01
    train_step_s: float = 0.1
    hyper_step_s: float = 0.4

    def stride(self, step_s: float) -> int:
        """Ticks per ``step_s`` (>= 1)."""
        r = step_s / self.test_step_s
        if r < 1 or abs(r - round(r)) > 1e-6:
            raise ValueError(f"step {step_s} s must be a whole multiple of the test step {self.test_step_s} s")
        return int(round(r))


@dataclass(frozen=True)
class DatasetParams:
    frontend: FrontEndParams = field(default_factory=FrontEndParams)  # powerline, onsets, fixations, mDWT
    sampling: SamplingParams = field(default_factory=SamplingParams)

    def __post_init__(self) -> None:
        step = self.frontend.mdwt.step_s
        if abs(step - self.sampling.test_step_s) > 1e-12:
            raise ValueError(f"mdwt step {step} s must equal the test step {self.sampling.test_step_s} s")

    def to_json(self) -> dict:
        return {"frontend": asdict(self.frontend), "sampling": asdict(self.sampling)}


class IndexedRows:
    """Rows ``table[index]`` materialized on demand (held features: few distinct vectors, many samples)."""

    def __init__(self, table: np.ndarray, index: np.ndarray):
        self.table = np.asarray(table, np.float32)
        self.index = np.asarray(index, np.int64)
        if self.table.ndim != 2 or self.index.ndim != 1:
            raise ValueError("IndexedRows needs a (K, d) table and a (n,) index")
        if len(self.index) and (self.index.min() < 0 or self.index.max() >= len(self.table)):
            raise ValueError("IndexedRows index out of range")

    @property
    def shape(self) -> tuple[int, int]:
        return (len(self.index), self.table.shape[1])

    def __len__(self) -> int:
        return len(self.index)

    def __getitem__(self, item) -> np.ndarray:
        return self.table[self.index[item]]

    def __array__(self, dtype=None, copy=None) -> np.ndarray:
        out = self.table[self.index]
        return out if dtype is None else out.astype(dtype)


@dataclass
class SampleSet:
    """Samples (n,) of one recording, in time order. Shapes in the field comments."""

    t: np.ndarray  # (n,) float64 s, end of the mDWT window
    tick: np.ndarray  # (n,) int64, 10 ms tick number (sub-sampling key)
    emg: np.ndarray  # (n, 4C) float32 raw mDWT (volts scale)
    grasp: np.ndarray  # (n,) int64 relabeled grasp
    repetition: np.ndarray  # (n,) int64 assigned repetition (rest -> next movement's)
    segment: np.ndarray  # (n,) int64 rest+movement stretch id
    visual_index: np.ndarray  # (n,) int64 row of visual_table held at t, -1 = none yet
    visual_table: np.ndarray  # (K, dim) float32 one feature per detected fixation (K may be 0)

    def __len__(self) -> int:
        return len(self.t)

    @property
    def has_visual(self) -> np.ndarray:
        return self.visual_index >= 0

    def take(self, idx: np.ndarray) -> SampleSet:
        idx = np.asarray(idx)
        return replace(self, **{k: getattr(self, k)[idx] for k in
                                ("t", "tick", "emg", "grasp", "repetition", "segment", "visual_index")})

    def every(self, stride: int) -> SampleSet:
        """Samples on the coarser grid of every ``stride``-th tick."""
        return self.take(np.flatnonzero(self.tick % stride == 0))

    def repetitions(self, reps) -> SampleSet:
        return self.take(np.flatnonzero(np.isin(self.repetition, list(reps))))

    def cues(self, visual_name: str = "cnn") -> dict:
        """Cue mapping for the kernels; the visual cue needs ``has_visual`` everywhere (select first)."""
        out: dict = {"emg": self.emg}
        if len(self.visual_table) and np.all(self.has_visual):
            out[visual_name] = IndexedRows(self.visual_table, self.visual_index)
        return out


def assign_repetitions(repetition: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rest samples (0) -> the repetition of the next movement (trailing rest -> the last movement).

    Returns (assigned repetition (T,), segment id (T,)): a segment is one movement (a run of equal non-zero
    repetition values) together with the rest before it. Raises if there is no movement at all.
    """
    rep = np.asarray(repetition).astype(np.int64)
    moving = rep > 0
    if not moving.any():
        raise RecordingError("labels contain no movement (repetition is 0 everywhere)")
    start = moving & np.r_[True, rep[1:] != rep[:-1]]
    movement_id = np.cumsum(start) - 1  # id of the latest movement started at or before i
    idx = np.arange(len(rep))
    # index of the next movement start at or after i
    starts = np.flatnonzero(start)
    nxt = np.searchsorted(starts, idx, side="left")
    seg = np.where(moving, movement_id, np.minimum(nxt, len(starts) - 1))
    assigned = rep[starts][seg]
    return assigned, seg.astype(np.int64)


def emg_features(rec: Recording, params: DatasetParams = DatasetParams(),
                 frontend_output: FrontEndOutput | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(exclusive end indices (K,), mDWT features (K, 4C) float32) at every 10 ms tick with a full window."""
    out = frontend_output if frontend_output is not None else process_recording(rec, params.frontend)
    return np.asarray(out.feature_end, np.int64), np.asarray(out.features, np.float32)


def build_samples(rec: Recording, labels: Labels | None = None, fixation_times: np.ndarray | None = None,
                  fixation_features: np.ndarray | None = None, params: DatasetParams = DatasetParams(),
                  frontend_output: FrontEndOutput | None = None) -> SampleSet:
    """All 10 ms samples of ``rec``. ``labels`` default to ``rec.labels`` (relabel beforehand if wanted);
    ``fixation_times`` (K,) s increasing and ``fixation_features`` (K, dim) give the visual cue (None: none);
    ``frontend_output`` may pass a precomputed :func:`edge.frontend.process_recording` of ``rec``."""
    labels = labels if labels is not None else rec.labels
    if labels is None:
        raise RecordingError(f"{rec.subject}: recording has no labels")
    ends, feats = emg_features(rec, params, frontend_output)
    last = ends - 1
    t = np.asarray(rec.emg_t, np.float64)[last]
    assigned, segment = assign_repetitions(labels.best_repetition)
    if fixation_times is None or fixation_features is None or len(fixation_times) == 0:
        table = np.zeros((0, 0), np.float32)
        vidx = np.full(len(t), -1, np.int64)
    else:
        table = np.asarray(fixation_features, np.float32)
        fix_t = np.asarray(fixation_times, np.float64)
        if table.ndim != 2 or len(table) != len(fix_t):
            raise ValueError(f"fixation features {table.shape} do not match {len(fix_t)} fixation times")
        if not np.all(np.isfinite(table)):
            raise ValueError("fixation features contain NaN or infinite values")
        vidx = hold_indices(fix_t, t)
    # tick number: 10 ms steps since the first EMG sample (by time, so gaps and 1926 Hz keep the grid)
    step_s = params.sampling.test_step_s
    tick = np.rint((t - float(rec.emg_t[0])) / step_s).astype(np.int64) if len(t) else np.zeros(0, np.int64)
    return SampleSet(t=t, tick=tick, emg=feats, grasp=np.asarray(labels.best_grasp, np.int64)[last],
                     repetition=assigned[last], segment=segment[last], visual_index=vidx, visual_table=table)


def recording_samples(rec: Recording, params: DatasetParams = DatasetParams(), relabel: bool = True,
                      fixation_times: np.ndarray | None = None, fixation_features: np.ndarray | None = None,
                      frontend_output: FrontEndOutput | None = None) -> SampleSet:
    """:func:`build_samples` with the paper's relabeled labels (:func:`edge.relabel.relabel`, unless the
    recording already carries ``regrasp``, as MDS1 files do, or ``relabel=False``)."""
    if rec.labels is None:
        raise RecordingError(f"{rec.subject}: recording has no labels")
    labels = rec.labels
    if relabel and labels.regrasp is None:
        labels = _relabel(np.asarray(rec.emg), rec.emg_fs, labels)
    return build_samples(rec, labels, fixation_times, fixation_features, params, frontend_output)
