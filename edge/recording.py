"""The one data model every stage consumes: a subject session of EMG, gaze, scene video and labels.

Units and conventions (all streams):
- times are seconds on one acquisition clock (the capture time of each sample), float64;
- EMG is volts, float32, shape (T, C), row-major; it may be a read-only memory map (never copied on load);
- gaze is in normalized scene-camera coordinates, [0, 1]^2, origin top-left, x to the right, y down;
- frames are RGB uint8 arrays of shape (H, W, 3), decoded or rendered only when asked for;
- labels are per EMG sample (MeganePro style), ids from :mod:`edge.taxonomy`.

Ground truth (true EMG onsets, true fixations, object masks) is only for evaluation; the online pipeline
never reads it.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any, Protocol, runtime_checkable

import numpy as np


class RecordingError(ValueError):
    """A recording (or one of its files/fields) is missing, malformed or inconsistent."""


@runtime_checkable
class VideoSource(Protocol):
    """Scene video addressable by time. Implementations: synthetic renderer, video file, recorded JPEGs."""

    fps: float
    size: tuple[int, int]  # native (width, height) in pixels
    frame_times: np.ndarray  # (F,) capture time of each frame, seconds, increasing

    def frame(self, index: int, size: tuple[int, int] | None = None) -> np.ndarray:
        """Frame ``index`` as RGB uint8 (H, W, 3), resized to ``size`` = (width, height) if given."""
        ...


def frame_index_at(frame_times: np.ndarray, t: float) -> int:
    """Index of the latest frame captured at or before ``t`` (causal); the first frame if ``t`` precedes it."""
    return max(int(np.searchsorted(frame_times, t, side="right")) - 1, 0)


def frame_at(video: VideoSource, t: float, size: tuple[int, int] | None = None) -> np.ndarray:
    """The latest frame captured at or before time ``t`` (seconds)."""
    return video.frame(frame_index_at(video.frame_times, t), size)


@dataclass(frozen=True)
class Labels:
    """Per-EMG-sample labels, each of shape (T,). Repetition is 0 outside movements (rest)."""

    grasp: np.ndarray  # stimulus grasp id (int16)
    repetition: np.ndarray  # 1..4 during a movement, 0 at rest (int16)
    object: np.ndarray  # object id (int16)
    position: np.ndarray  # 0 seated, 1 standing (int8)
    dynamic: np.ndarray  # 0 static, 1 functional (int8)
    regrasp: np.ndarray | None = None  # relabeled grasp (to the real EMG activity), when known
    rerepetition: np.ndarray | None = None  # relabeled repetition, when known

    def __post_init__(self) -> None:
        n = len(self.grasp)
        for name in ("repetition", "object", "position", "dynamic", "regrasp", "rerepetition"):
            value = getattr(self, name)
            if value is not None and len(value) != n:
                raise RecordingError(f"label {name!r} has {len(value)} samples, grasp has {n}")

    def __len__(self) -> int:
        return len(self.grasp)

    @property
    def best_grasp(self) -> np.ndarray:
        """Relabeled grasp where available, else the stimulus."""
        return self.grasp if self.regrasp is None else self.regrasp

    @property
    def best_repetition(self) -> np.ndarray:
        return self.repetition if self.rerepetition is None else self.rerepetition


@dataclass(frozen=True)
class Movement:
    """One movement (a repetition of a task), times in seconds."""

    index: int
    grasp: int
    object: int
    repetition: int
    position: int
    dynamic: int
    stimulus_start: float
    stimulus_end: float
    # ground truth, NaN when unknown (real data):
    emg_onset: float = float("nan")
    emg_offset: float = float("nan")
    fixation_start: float = float("nan")  # first fixation on the target object before the reach
    fixation_end: float = float("nan")


@dataclass(frozen=True)
class GroundTruth:
    """Evaluation-only truth from the synthetic generator.

    ``fixations`` is (K, 3): start s, end s, object id (0 = no object / table) of every true fixation.
    ``masks`` renders the boolean mask (H, W) of an object in a frame: ``masks(frame_index, object_id, size)``.
    """

    movements: tuple[Movement, ...]
    fixations: np.ndarray
    masks: Any = None  # callable(frame_index, object_id, size) -> np.ndarray bool, or None


@dataclass(frozen=True)
class Recording:
    subject: str
    emg: np.ndarray  # (T, C) float32 volts
    emg_t: np.ndarray  # (T,) float64 seconds
    emg_fs: float  # nominal sample rate, Hz
    gaze_t: np.ndarray  # (G,) float64 seconds
    gaze_xy: np.ndarray  # (G, 2) float32 normalized [0, 1]^2, origin top-left
    gaze_valid: np.ndarray  # (G,) bool
    labels: Labels | None = None
    video: VideoSource | None = None
    truth: GroundTruth | None = None
    movements: tuple[Movement, ...] = ()
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.emg.ndim != 2:
            raise RecordingError(f"{self.subject}: emg must be (T, C), got shape {self.emg.shape}")
        if len(self.emg_t) != len(self.emg):
            raise RecordingError(f"{self.subject}: emg_t has {len(self.emg_t)} samples, emg {len(self.emg)}")
        if not self.emg_fs > 0:
            raise RecordingError(f"{self.subject}: emg_fs must be positive, got {self.emg_fs}")
        if self.gaze_xy.shape != (len(self.gaze_t), 2) or self.gaze_valid.shape != (len(self.gaze_t),):
            raise RecordingError(
                f"{self.subject}: gaze shapes disagree: t {self.gaze_t.shape}, xy {self.gaze_xy.shape}, "
                f"valid {self.gaze_valid.shape}")
        if self.labels is not None and len(self.labels) != len(self.emg):
            raise RecordingError(f"{self.subject}: labels have {len(self.labels)} samples, emg {len(self.emg)}")

    @property
    def n_channels(self) -> int:
        return int(self.emg.shape[1])

    @property
    def duration_s(self) -> float:
        return float(self.emg_t[-1] - self.emg_t[0]) + 1.0 / self.emg_fs if len(self.emg_t) else 0.0

    @property
    def gaze_fs(self) -> float:
        """Median gaze rate, Hz (0 when there is no gaze)."""
        if len(self.gaze_t) < 2:
            return 0.0
        return float(1.0 / np.median(np.diff(self.gaze_t)))

    def frame_at(self, t: float, size: tuple[int, int] | None = None) -> np.ndarray:
        if self.video is None:
            raise RecordingError(f"{self.subject}: recording has no scene video")
        return frame_at(self.video, t, size)

    def with_labels(self, labels: Labels) -> Recording:
        return replace(self, labels=labels)

    def emg_slice(self, t0: float, t1: float) -> slice:
        """Sample slice of EMG with t0 <= emg_t < t1."""
        return slice(int(np.searchsorted(self.emg_t, t0)), int(np.searchsorted(self.emg_t, t1)))

    def gaze_slice(self, t0: float, t1: float) -> slice:
        return slice(int(np.searchsorted(self.gaze_t, t0)), int(np.searchsorted(self.gaze_t, t1)))


def movements_from_labels(lab: Labels, ts: np.ndarray, fs: float) -> tuple[Movement, ...]:
    """The movements of per-sample labels: one per run of equal (grasp, repetition) with grasp != 0.

    ``ts`` (n,) the sample times, s; ``fs`` the sample rate, Hz (a movement ends one sample after its last).
    """
    g, r = lab.grasp.astype(np.int32), lab.repetition.astype(np.int32)
    key = g * 1000 + r
    change = np.flatnonzero(np.diff(key) != 0) + 1
    starts = np.r_[0, change]
    ends = np.r_[change, len(g)]
    out = []
    for a, b in zip(starts, ends, strict=True):
        if g[a] == 0:
            continue
        obj = int(np.bincount(np.clip(lab.object[a:b], 0, None)).argmax())
        out.append(Movement(len(out), int(g[a]), obj, int(r[a]), int(lab.position[a]), int(lab.dynamic[a]),
                            float(ts[a]), float(ts[b - 1] + 1.0 / fs)))
    return tuple(out)
