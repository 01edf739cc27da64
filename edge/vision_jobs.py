"""Vision jobs handed off the 10 ms tick path, and the deterministic (virtual-time) vision worker.

At every fixation the pipeline submits a :class:`VisionJob` (the fixation's frame, or a frame-fetch callback,
and the gaze point) to a worker; the worker runs ``describe(frame_rgb, gaze_xy) -> feature (dim,)`` (segment →
patch → CNN, :func:`edge.backbones.describe`) and hands back a :class:`VisionResult`. The tick path only ever
polls for finished results, so a 300 ms CNN never delays a command.

Two workers share one interface (``submit(job)``, ``poll(t) -> list[VisionResult]``, ``pending``, ``close()``):
- :class:`VirtualLatencyWorker` (here, pure): runs ``describe`` synchronously and makes the result visible at
  data time ``t_submit + latency``, where latency is the measured compute time (``latency_s=None``) or a fixed
  value (0 = the paper's offline, zero-latency setting). Used by offline/causal evaluation: deterministic when
  the latency is fixed, realistic when measured. An optional ``cache`` (fixation time → feature and measured
  compute time) lets a second replay of the same recording skip the CNN while keeping the measured latency.
- :class:`peers.runtime.vision_worker.ThreadVisionWorker`: a real thread for the fusion peer.

Frames may be RGB arrays (H, W, 3) uint8 or encoded bytes (JPEG/PNG); bytes are decoded in the worker.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

DescribeFn = Callable[[np.ndarray, np.ndarray], np.ndarray]
FrameFetch = Callable[[float], object]


class VisionError(RuntimeError):
    """A fixation could not be described (no frame, undecodable frame, bad feature)."""


@dataclass(frozen=True)
class VisionJob:
    """One fixation to describe. ``t`` (s, compute-unit clock) is the fixation time; ``gaze_xy`` (2,) normalized;
    ``frame`` an RGB array or encoded bytes, or None to use ``fetch(t)``; ``submitted`` local time of submission."""

    fixation_id: int
    t: float
    gaze_xy: np.ndarray
    frame: object | None
    frame_t: float | None
    submitted: float
    epoch: int = 0  # the pipeline's visual epoch (bumped when the glasses go stale): stale results are discarded
    fetch: FrameFetch | None = None


@dataclass(frozen=True)
class VisionResult:
    """``feature`` (dim,) float32, or None with ``error`` set. ``latency_s``: submission → result available."""

    fixation_id: int
    t: float
    feature: np.ndarray | None
    latency_s: float
    compute_s: float
    epoch: int
    error: str | None = None
    ready: float = float("nan")  # local/data time at which the result became available


def decode_frame(frame: object) -> np.ndarray:
    """RGB uint8 (H, W, 3) from an array or encoded image bytes; raises :class:`VisionError`."""
    if isinstance(frame, np.ndarray):
        if frame.ndim != 3 or frame.shape[2] != 3 or frame.dtype != np.uint8:
            raise VisionError(f"frame must be RGB uint8 (H, W, 3), got {frame.dtype} {frame.shape}")
        return frame
    if isinstance(frame, (bytes, bytearray, memoryview)):
        # imported here, not at the top: keeps start-up fast
        import cv2  # only when encoded frames are used

        bgr = cv2.imdecode(np.frombuffer(frame, np.uint8), cv2.IMREAD_COLOR)
        if bgr is None:
            raise VisionError(f"undecodable frame ({len(frame)} bytes)")
        return np.ascontiguousarray(bgr[:, :, ::-1])
    raise VisionError(f"unsupported frame type {type(frame).__name__}")


def run_job(job: VisionJob, describe: DescribeFn) -> tuple[np.ndarray | None, str | None]:
    """Fetch/decode the frame and describe it. Returns (feature, None) or (None, error message); never raises."""
    try:
        frame = job.frame
        if frame is None and job.fetch is not None:
            frame = job.fetch(job.t)
        if frame is None:
            raise VisionError("no frame at the fixation time")
        feature = np.asarray(describe(decode_frame(frame), np.asarray(job.gaze_xy, np.float64)), np.float32)
        if feature.ndim != 1 or not np.all(np.isfinite(feature)):
            raise VisionError(f"describe returned a bad feature (shape {feature.shape}, finite "
                              f"{bool(np.all(np.isfinite(feature)))})")
        return feature, None
    except Exception as exc:  # a bad frame must not kill the pipeline: reported as a failed job
        return None, f"{type(exc).__name__}: {exc}"


class VirtualLatencyWorker:
    """Synchronous worker whose results appear ``latency`` seconds of data time after submission.

    ``latency_s=None`` uses the measured compute time of each job (what this machine really needs);
    a number fixes it (0.0 = paper-style zero latency). ``clock`` measures compute time (seconds).
    """

    def __init__(self, describe: DescribeFn | None, latency_s: float | None = None,
                 clock: Callable[[], float] = time.perf_counter,
                 cache: dict[float, tuple[np.ndarray, float]] | None = None) -> None:
        self.describe = describe
        self.latency_s = latency_s
        self.clock = clock
        self.cache = cache  # fixation time (rounded to 1 us) -> (feature, measured compute s): replays skip the CNN
        self._queue: list[VisionResult] = []

    @property
    def pending(self) -> int:
        return len(self._queue)

    def submit(self, job: VisionJob) -> None:
        key = round(float(job.t), 6)
        if self.cache is not None and key in self.cache:
            (feature, compute), error = self.cache[key], None
        else:
            c0 = self.clock()
            if self.describe is None:
                feature, error = None, f"fixation at {job.t:.6f} s is not in the feature cache (no describe)"
            else:
                feature, error = run_job(job, self.describe)
            compute = self.clock() - c0
            if self.cache is not None and feature is not None:
                self.cache[key] = (feature, compute)
        latency = compute if self.latency_s is None else float(self.latency_s)
        self._queue.append(VisionResult(job.fixation_id, job.t, feature, latency, compute, job.epoch, error,
                                        ready=job.submitted + latency))
        self._queue.sort(key=lambda r: r.ready)

    def poll(self, t: float) -> list[VisionResult]:
        """Results available at data time ``t`` (s), oldest first."""
        n = 0
        while n < len(self._queue) and self._queue[n].ready <= t + 1e-9:  # (float sums of the same instant)
            n += 1
        out, self._queue = self._queue[:n], self._queue[n:]
        return out

    def close(self) -> None:
        self._queue.clear()
