"""Tiny deterministic recordings built from plain arrays, and driver factories for ``--driver`` in tests.

``array_recording(duration_s, fs, channels)``: EMG sample k of channel c is ``(k * 16 + c) * 1e-6`` V (exact in
float32 up to 2^24, so the receiver can check order and values), gaze at 100 Hz, a 25 Hz video of small
frames whose colour encodes the frame index. ``armband(replay)`` / ``glasses(replay)`` build replay drivers
from it with the peer's replay flags (usable as ``--driver replay_fixtures:armband`` with tests/ on PYTHONPATH).
"""

from __future__ import annotations

import os

import numpy as np

from edge.recording import Recording
from sim_sources.replay import ReplayArmband, ReplayGlasses, ReplayParams


class ColourVideo:
    """VideoSource: frame i is a flat colour (i % 256, 255 - i % 256, 128), size (64, 48) at 25 Hz."""

    def __init__(self, duration_s: float, fps: float = 25.0, size=(64, 48)) -> None:
        self.fps = fps
        self.size = size
        self.frame_times = np.arange(int(duration_s * fps)) / fps

    def frame(self, index: int, size=None) -> np.ndarray:
        w, h = size or self.size
        img = np.empty((h, w, 3), np.uint8)
        img[...] = (index % 256, 255 - index % 256, 128)
        return img


def array_recording(duration_s: float = 3.0, fs: float = 2000.0, channels: int = 12) -> Recording:
    n = int(duration_s * fs)
    k = np.arange(n, dtype=np.float64)[:, None]
    emg = ((k * 16 + np.arange(channels)) * 1e-6).astype(np.float32)
    gaze_t = np.arange(int(duration_s * 100)) / 100.0
    xy = np.stack([0.5 + 0.3 * np.sin(gaze_t), 0.5 + 0.2 * np.cos(gaze_t)], 1).astype(np.float32)
    valid = np.ones(len(gaze_t), bool)
    valid[::17] = False
    return Recording("T001", emg, np.arange(n) / fs, fs, gaze_t, xy, valid, video=ColourVideo(duration_s),
                     meta={"format": "test"})


def expected_emg_value(k: np.ndarray, channels: int = 12) -> np.ndarray:
    return ((np.asarray(k, np.float64)[:, None] * 16 + np.arange(channels)) * 1e-6).astype(np.float32)


def _duration() -> float:
    return float(os.environ.get("GG_TEST_DURATION", "3.0"))


def armband(replay: ReplayParams) -> ReplayArmband:
    return ReplayArmband(array_recording(_duration()), replay)


def glasses(replay: ReplayParams) -> ReplayGlasses:
    return ReplayGlasses(array_recording(_duration()), replay)


def armband_with_a_nan(replay: ReplayParams) -> ReplayArmband:
    """The test recording with one NaN sample at 1.0 s: its 10 ms chunk cannot be encoded (refused, counted)."""
    rec = array_recording(_duration())
    rec.emg[int(1.0 * rec.emg_fs), 3] = np.nan
    return ReplayArmband(rec, replay)
