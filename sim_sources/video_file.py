"""A video file (e.g. MP4) as a recording's scene video, read with OpenCV.

Its own module so that the loaders (:mod:`sim_sources.storage`, :mod:`sim_sources.mds1`) share it without importing
each other.
"""

from __future__ import annotations

import os
from pathlib import Path

import cv2
import numpy as np

from edge.recording import RecordingError


class FileVideo:
    """A video file (e.g. MP4) read with OpenCV; frame ``i`` is captured at ``t0 + i / fps``."""

    def __init__(self, path: str | os.PathLike, t0: float = 0.0, fps: float | None = None) -> None:
        self.path = Path(path)
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise RecordingError(f"{self.path}: cannot open video file")
        n = int(cap.get(cv2.CAP_PROP_FRAME_COUNT))
        self.fps = float(fps or cap.get(cv2.CAP_PROP_FPS) or 25.0)
        self.size = (int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT)))
        self.frame_times = t0 + np.arange(max(n, 0)) / self.fps
        self._cap, self._next = cap, 0

    def frame(self, index: int, size: tuple[int, int] | None = None) -> np.ndarray:
        if not 0 <= index < len(self.frame_times):
            raise IndexError(f"frame index {index} out of range [0, {len(self.frame_times)})")
        if index != self._next:  # sequential reads are cheap, seeks are not
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, index)
        ok, img = self._cap.read()
        if not ok:
            raise RecordingError(f"{self.path}: cannot decode frame {index}")
        self._next = index + 1
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
        if size is not None and (img.shape[1], img.shape[0]) != tuple(size):
            img = cv2.resize(img, tuple(int(v) for v in size), interpolation=cv2.INTER_AREA)
        return img
