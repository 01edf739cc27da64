"""Device drivers for the armband and glasses peers, and the replay drivers that act as those devices.

Driver interface (what a real hardware driver implements; the peers only use this):

``EmgDriver``
    ``fs`` (Hz), ``n_channels``; ``clock() -> float`` the device clock now (s, the clock its samples are
    stamped with); ``read(timeout_s) -> wire.EmgChunk | None`` the next chunk once it is captured (blocks at
    most ``timeout_s``; None if nothing is ready yet); ``done`` True when the source is exhausted;
    ``close()``.
``GlassesDriver``
    ``frame_size`` (width, height) or None; ``clock()``; ``read(timeout_s) -> wire.GazeSamples | Frame |
    None`` (gaze samples and scene frames in capture order); ``done``; ``close()``.
``Frame``
    ``seq``, ``t`` (device capture time, s), ``width``, ``height``, ``jpeg() -> bytes`` (encoded lazily
    and cached: a frame nobody streams or queries is never encoded).

A driver stamps samples with its own clock and numbers each stream's messages with ``seq`` (0, 1, 2, ...;
a dropped message leaves a gap). Real drivers plug in with ``--driver MODULE:FACTORY`` (``FACTORY(args)``
returns the driver).

Replay (``ReplayArmband``, ``ReplayGlasses``): publishes a :class:`edge.recording.Recording` as if live.
Recording time ``r`` runs at ``speed`` x the local monotonic clock from the replay start. The device clock
is ``D(r) = r + clock_offset_s + drift_ppm * 1e-6 * (r - r_start)``: with the defaults, sample times are
exactly the recording's times. A chunk is released when its last sample has been "captured" (its
recording time has come), plus an optional random delay in ``[0, jitter_s]`` (transport jitter; release
order is kept, timestamps are not altered). Each message is dropped with probability ``drop_prob`` (the
sequence number still advances). Scheduling is absolute (no accumulated sleep error).
"""

from __future__ import annotations

import heapq
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from edge import wire
from edge.recording import Recording


class EmgDriver(Protocol):
    fs: float
    n_channels: int

    def clock(self) -> float: ...

    def read(self, timeout_s: float) -> wire.EmgChunk | None: ...

    @property
    def done(self) -> bool: ...

    def close(self) -> None: ...


class GlassesDriver(Protocol):
    frame_size: tuple[int, int] | None

    def clock(self) -> float: ...

    def read(self, timeout_s: float) -> wire.GazeSamples | Frame | None: ...

    @property
    def done(self) -> bool: ...

    def close(self) -> None: ...


PREFETCH_S = 3.0  # a scene canvas is built this long before its frames are due (see SceneVideo.prefetch)
PREFETCH_MAX_SPEED = 2.0  # replays faster than this build canvases when first needed instead


def encode_jpeg(rgb: np.ndarray, quality: int = 85) -> bytes:
    """RGB uint8 (H, W, 3) -> JPEG bytes."""
    # imported here, not at the top: keeps start-up fast
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(rgb[..., ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def decode_jpeg(data: bytes) -> np.ndarray:
    """JPEG bytes -> RGB uint8 (H, W, 3)."""
    # imported here, not at the top: keeps start-up fast
    import cv2

    bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
    if bgr is None:
        raise ValueError("not a decodable JPEG")
    return bgr[..., ::-1].copy()


class Frame:
    """A captured scene frame; the JPEG is produced on first use (thread-safe) and cached."""

    def __init__(self, seq: int, t: float, width: int, height: int, render: Callable[[], bytes]) -> None:
        self.seq, self.t, self.width, self.height = seq, t, width, height
        self._render = render
        self._jpeg: bytes | None = None
        self._lock = threading.Lock()

    def jpeg(self) -> bytes:
        with self._lock:
            if self._jpeg is None:
                self._jpeg = self._render()
                self._render = None  # free the source reference
            return self._jpeg

    def message(self) -> wire.SceneFrame:
        return wire.SceneFrame(self.seq, self.t, self.width, self.height, self.jpeg())


@dataclass(frozen=True)
class ReplayParams:
    speed: float = 1.0  # recording seconds per local second
    clock_offset_s: float = 0.0  # device clock minus recording time at the start
    drift_ppm: float = 0.0  # device clock rate error
    jitter_s: float = 0.0  # max random extra delay of each release
    drop_prob: float = 0.0  # probability of dropping each message
    seed: int = 0
    start_s: float | None = None  # replay only recording times in [start_s, start_s + duration_s)
    duration_s: float | None = None
    emg_chunk_s: float = 0.01  # EMG chunk length
    gaze_per_message: int = 1  # gaze samples per message (1 = 100 messages/s at 100 Hz)
    frames: bool = True  # glasses: produce scene frames (rendered lazily)
    frame_size: tuple[int, int] | None = None  # (width, height) on the wire; None = native
    jpeg_quality: int = 85

    def __post_init__(self) -> None:
        if not self.speed > 0:
            raise ValueError(f"speed must be positive, got {self.speed}")
        if not 0.0 <= self.drop_prob < 1.0:
            raise ValueError(f"drop_prob must be in [0, 1), got {self.drop_prob}")
        if self.jitter_s < 0:
            raise ValueError("jitter_s must be >= 0")


class Replay:
    """A recording released on schedule (the base of :class:`ReplayArmband` and :class:`ReplayGlasses`): items are
    (release recording time, order, factory) in a heap; :meth:`start` may be given the monotonic start time."""

    def __init__(self, rec: Recording, params: ReplayParams) -> None:
        self.rec, self.params = rec, params
        self.rng = np.random.default_rng(params.seed)
        t_first = [a[0] for a in (rec.emg_t, rec.gaze_t) if len(a)]
        self.r_start = float(params.start_s if params.start_s is not None else min(t_first, default=0.0))
        self.r_end = self.r_start + params.duration_s if params.duration_s is not None else np.inf
        self.w_start: float | None = None
        self._items: Iterator[tuple[float, int, Any]] = iter(())
        self._pending: tuple[float, int, Any] | None = None
        self._last_release = -np.inf
        self.last_release_wall: float | None = None  # scheduled release of the last item (local clock)
        self._done = False

    # clocks
    def start(self, w_start: float | None = None) -> None:
        """Fix the local time at which recording time r_start is 'now' (default: now)."""
        self.w_start = time.monotonic() if w_start is None else w_start

    def recording_now(self) -> float:
        if self.w_start is None:
            raise RuntimeError("replay not started: call start() first")
        return self.r_start + (time.monotonic() - self.w_start) * self.params.speed

    def device_time(self, r):
        p = self.params
        return r + p.clock_offset_s + p.drift_ppm * 1e-6 * (np.asarray(r, dtype=np.float64) - self.r_start)

    def clock(self) -> float:
        return float(self.device_time(self.recording_now()))

    def wall_of(self, r: float) -> float:
        return self.w_start + (r - self.r_start) / self.params.speed

    # scheduling
    def _drop(self) -> bool:
        return self.params.drop_prob > 0 and self.rng.random() < self.params.drop_prob

    def _release_time(self, r: float) -> float:
        w = self.wall_of(r)
        if self.params.jitter_s > 0:
            w += self.rng.uniform(0.0, self.params.jitter_s)
        w = max(w, self._last_release)
        self._last_release = w
        return w

    @property
    def done(self) -> bool:
        return self._done

    def read(self, timeout_s: float):
        if self.w_start is None:
            self.start()
        while True:
            if self._pending is None:
                nxt = next(self._items, None)
                if nxt is None:
                    self._done = True
                    return None
                r, _, factory = nxt
                self._pending = (self._release_time(r), r, factory)
            w_release, _, factory = self._pending
            wait = w_release - time.monotonic()
            if wait > 0:
                if wait > timeout_s:
                    time.sleep(max(timeout_s, 0.0))
                    return None
                time.sleep(wait)
            self._pending = None
            item = factory()
            if item is not None:
                self.last_release_wall = w_release
                return item

    def close(self) -> None:
        self._done = True
        self._items = iter(())

    def _range(self, t: np.ndarray) -> tuple[int, int]:
        i0 = int(np.searchsorted(t, self.r_start, side="left"))
        i1 = int(np.searchsorted(t, self.r_end, side="left"))
        return i0, i1


class ReplayArmband(Replay):
    """EmgDriver replaying ``rec.emg`` in chunks of ``emg_chunk_s``."""

    def __init__(self, rec: Recording, params: ReplayParams | None = None) -> None:
        super().__init__(rec, params or ReplayParams())
        self.fs = float(rec.emg_fs)
        self.n_channels = rec.n_channels
        self.chunk = max(1, int(round(self.params.emg_chunk_s * self.fs)))
        self._items = self._schedule()

    def _schedule(self):
        i0, i1 = self._range(self.rec.emg_t)
        seq = 0
        for i in range(i0, i1, self.chunk):
            j = min(i + self.chunk, i1)
            if not self._drop():
                yield float(self.rec.emg_t[j - 1]), seq, self._factory(seq, i, j)
            seq += 1

    def _factory(self, seq: int, i: int, j: int):
        def make() -> wire.EmgChunk:
            t0 = float(self.device_time(self.rec.emg_t[i]))
            return wire.EmgChunk(seq, t0, self.fs, np.ascontiguousarray(self.rec.emg[i:j], dtype=np.float32))
        return make


class ReplayGlasses(Replay):
    """GlassesDriver replaying gaze (``gaze_per_message`` samples per message) and scene frames."""

    def __init__(self, rec: Recording, params: ReplayParams | None = None) -> None:
        super().__init__(rec, params or ReplayParams())
        video = rec.video if self.params.frames else None
        self.video = video
        self.frame_size = None if video is None else tuple(self.params.frame_size or video.size)
        self._items = heapq.merge(self._gaze(), self._frames(), key=lambda x: (x[0], x[1]))

    def prefetch_first_frame(self) -> None:
        """Start building, in the background, what this replay's first frame needs (scene canvas, sensor-noise
        pattern: a large part of a second at 1080p, ``benchmarks/bench_synth.py``), so the live frame stream
        does not pay for it. Its owner calls it ahead of :meth:`start` (the glasses peer at once, a chain of
        segments one segment ahead)."""
        video = self.video
        if video is None or not hasattr(video, "prefetch") or not len(video.frame_times):
            return
        first = min(self._range(np.asarray(video.frame_times, np.float64))[0], len(video.frame_times) - 1)
        video.prefetch(float(video.frame_times[first]), None if self.frame_size == tuple(video.size)
                       else self.frame_size)

    def _gaze(self):
        i0, i1 = self._range(self.rec.gaze_t)
        step = max(1, self.params.gaze_per_message)
        seq = 0
        for i in range(i0, i1, step):
            j = min(i + step, i1)
            if not self._drop():
                yield float(self.rec.gaze_t[j - 1]), 0, self._gaze_factory(seq, i, j)
            seq += 1

    def _gaze_factory(self, seq: int, i: int, j: int):
        def make() -> wire.GazeSamples:
            return wire.GazeSamples(seq, np.asarray(self.device_time(self.rec.gaze_t[i:j]), dtype=np.float64),
                                    np.asarray(self.rec.gaze_xy[i:j], dtype=np.float32),
                                    np.asarray(self.rec.gaze_valid[i:j], dtype=bool))
        return make

    def _frames(self):
        if self.video is None:
            return
        times = np.asarray(self.video.frame_times, dtype=np.float64)
        i0, i1 = self._range(times)
        # optional VideoSource method (the synthetic scene). Only near real time: a fast replay would build a
        # canvas per layout every few wall seconds, mostly for frames nobody queries, delaying its releases
        prefetch = getattr(self.video, "prefetch", None) if self.params.speed <= PREFETCH_MAX_SPEED else None
        w, h = self.frame_size
        size = None if (w, h) == tuple(self.video.size) else (w, h)
        for seq, index in enumerate(range(i0, i1)):
            if prefetch is not None and seq % 25 == 0:  # once a second: the layout PREFETCH_S ahead
                prefetch(float(times[index]) + PREFETCH_S, size)
            if not self._drop():
                yield float(times[index]), 1, self._frame_factory(seq, index, float(times[index]))

    def _frame_factory(self, seq: int, index: int, r: float):
        w, h = self.frame_size
        size = None if (w, h) == tuple(self.video.size) else (w, h)
        quality = self.params.jpeg_quality

        def make() -> Frame:
            return Frame(seq, float(self.device_time(r)), w, h,
                         lambda: encode_jpeg(self.video.frame(index, size), quality))
        return make
