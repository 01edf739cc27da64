"""Shared parts of the glasses drivers: sample checks with counted rejections, link state, clock estimate.

- :class:`GazeGate`: checks each device sample (finite time, time strictly after the last accepted one
  unless a run of samples shows a new device clock, finite coordinates where the device calls it valid)
  and batches the accepted ones into
  :class:`edge.wire.GazeSamples` with consecutive ``seq``; every rejection is counted by reason
  (``rejected.nan``, ``rejected.backwards``, ``rejected.shape``, ``rejected.garbage``...).
- :class:`Link`: ``connected`` / ``lost_reason`` as the peer's ``DevicePresence`` reads them, from the time
  of the last datum and the driver's own connection errors; counts ``device.reconnects``.
- :class:`ArrivalClock`: the device clock estimated from sample arrivals (device time minus local arrival
  time; the largest value over a sliding window is the one with the least transport delay), for devices
  whose protocol has no clock query (Tobii Pro Glasses 2).
- :class:`ItemQueue`: gaze batches and frames from the driver's reader threads, in arrival order.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
import time
from collections import Counter, deque
from typing import Any

import numpy as np

from edge import wire

LOG = logging.getLogger(__name__)

MAX_BATCH = 64  # samples per GazeSamples message (a backlog is drained in batches, never one huge message)


class Counts:
    """Thread-safe named counters (merged into the peer's health as ``counters()``)."""

    def __init__(self) -> None:
        self._c: Counter[str] = Counter()
        self._lock = threading.Lock()

    def add(self, name: str, n: int = 1) -> None:
        with self._lock:
            self._c[name] += n

    def get(self, name: str) -> int:
        with self._lock:
            return self._c[name]

    def snapshot(self) -> dict[str, int]:
        with self._lock:
            return dict(self._c)


class StepDetector:
    """Tells a device clock step from stray bad timestamps: ``n`` consecutive rejected samples whose times
    increase among themselves are a new clock (the device restarted or its clock was set), not garbage."""

    def __init__(self, n: int = 25) -> None:
        self.n = n
        self._run = 0
        self._last = -math.inf

    def rejected(self, t: float) -> bool:
        """Count a rejected sample at device time ``t``; True when the run is long enough to be a step."""
        self._run = self._run + 1 if t > self._last else 1
        self._last = t
        if self._run >= self.n:
            self.clear()
            return True
        return False

    def clear(self) -> None:
        self._run, self._last = 0, -math.inf


class GazeGate:
    """Accepts device gaze samples (device time s, normalized x, y with origin top-left, valid) one by one.

    A time not after the last accepted one is rejected (``rejected.backwards``), unless
    :class:`StepDetector` sees a run of them that is a new device clock: then the gate restarts from it
    (``device.clock_steps``) and calls ``on_step`` (e.g. to reset the driver's clock estimate)."""

    def __init__(self, counts: Counts, on_step=None, step_after: int = 25) -> None:
        self.counts = counts
        self.on_step = on_step
        self.steps = StepDetector(step_after)
        self.seq = 0
        self.last_t = -math.inf
        self._t: list[float] = []
        self._xy: list[tuple[float, float]] = []
        self._valid: list[bool] = []

    def reset_time(self) -> None:
        """The device came back (it may have restarted with a new clock): accept any time again."""
        self.last_t = -math.inf
        self.steps.clear()

    def add(self, t: Any, x: Any, y: Any, valid: bool) -> bool:
        try:
            t, x, y = float(t), float(x), float(y)
        except (TypeError, ValueError):
            self.counts.add("rejected.shape")
            return False
        if not math.isfinite(t):
            self.counts.add("rejected.nan")
            return False
        if valid and not (math.isfinite(x) and math.isfinite(y)):
            self.counts.add("rejected.nan")
            return False
        if t <= self.last_t:
            if not self.steps.rejected(t):
                self.counts.add("rejected.backwards")
                return False
            self.counts.add("device.clock_steps")
            if self.on_step is not None:
                self.on_step()
        else:
            self.steps.clear()
        if not valid:
            x = x if math.isfinite(x) else math.nan
            y = y if math.isfinite(y) else math.nan
        self.last_t = t
        self._t.append(t)
        self._xy.append((x, y))
        self._valid.append(bool(valid))
        self.counts.add("accepted.gaze")
        return True

    def pending(self) -> int:
        return len(self._t)

    def flush(self) -> wire.GazeSamples | None:
        """The accepted samples not yet handed out, as one message (None if there are none)."""
        if not self._t:
            return None
        msg = wire.GazeSamples(self.seq, np.asarray(self._t, np.float64), np.asarray(self._xy, np.float32),
                               np.asarray(self._valid, bool))
        self.seq += 1
        self._t, self._xy, self._valid = [], [], []
        return msg


class Link:
    """Is the device link up: data seen within ``timeout_s`` and no connection error since."""

    def __init__(self, timeout_s: float, what: str) -> None:
        self.timeout_s, self.what = timeout_s, what
        self.last_data: float | None = None
        self.error: str = ""
        self.ever_up = False
        self.reconnects = 0
        self._was_up = False
        self._lock = threading.Lock()

    def data(self, now: float | None = None) -> bool:
        """A datum arrived; True if this brings the link back up after a loss (the caller resets its state)."""
        now = time.monotonic() if now is None else now
        with self._lock:
            back = self.ever_up and not self._up(now)
            self.last_data, self.error, self.ever_up = now, "", True
            if back:
                self.reconnects += 1
            self._was_up = True
            return back

    def failed(self, reason: str) -> None:
        """A connection error (shown as the lost reason until data arrive again)."""
        with self._lock:
            self.error = f"{self.what}: {reason}"

    def _up(self, now: float) -> bool:
        return (not self.error and self.last_data is not None and now - self.last_data <= self.timeout_s)

    @property
    def connected(self) -> bool:
        with self._lock:
            return self._up(time.monotonic())

    @property
    def lost_reason(self) -> str:
        with self._lock:
            if self.error:
                return self.error
            if self.last_data is None:
                return f"no data from {self.what} yet"
            return f"no data from {self.what} for {time.monotonic() - self.last_data:.1f} s"


class ArrivalClock:
    """Device clock from arrivals: ``offset = max(device_t - local_arrival)`` over the last ``window_s``.

    The transport only ever delays a sample, so the largest ``device_t - arrival`` is the least delayed
    one (error = that sample's delay, ~0.1 ms on a LAN). The window (kept as per-second maxima) follows
    a slow drift. ``clock()`` = ``time.monotonic() + offset`` (device seconds); NaN before the first sample.
    """

    def __init__(self, window_s: float = 10.0) -> None:
        self.window_s = window_s
        self._buckets: deque[tuple[int, float]] = deque()  # (local second, max offset in it)
        self._offset = math.nan
        self._lock = threading.Lock()

    def reset(self) -> None:
        with self._lock:
            self._buckets.clear()
            self._offset = math.nan

    def observe(self, device_t: float, arrival: float) -> None:
        off = device_t - arrival
        sec = int(arrival)
        with self._lock:
            if self._buckets and self._buckets[-1][0] == sec:
                if off > self._buckets[-1][1]:
                    self._buckets[-1] = (sec, off)
            else:
                self._buckets.append((sec, off))
            while self._buckets and self._buckets[0][0] < sec - self.window_s:
                self._buckets.popleft()
            self._offset = max(o for _, o in self._buckets)

    @property
    def offset(self) -> float:
        with self._lock:
            return self._offset

    def clock(self) -> float:
        return time.monotonic() + self.offset


class ItemQueue:
    """Bounded queue of driver output (GazeSamples, Frame); a full queue drops and counts (``dropped.*``)."""

    def __init__(self, counts: Counts, maxsize: int = 4096) -> None:
        self.counts = counts
        self._q: queue.Queue = queue.Queue(maxsize=maxsize)

    def put(self, item: Any) -> None:
        try:
            self._q.put_nowait(item)
        except queue.Full:
            self.counts.add("dropped." + ("gaze" if isinstance(item, wire.GazeSamples) else "frame"))

    def get(self, timeout_s: float) -> Any:
        try:
            return self._q.get(timeout=max(0.0, timeout_s))
        except queue.Empty:
            return None



class ReaderDriver:
    """What every glasses driver with a reader thread shares: the link state (``connected``, ``lost_reason``),
    counters, the item queue read by the peer, and ``done``. Subclasses set ``link``, ``counts``, ``items``
    and ``_stop`` and define ``clock()`` and ``close()``."""

    link: Link
    counts: Counts
    items: ItemQueue
    _stop: threading.Event

    @property
    def connected(self) -> bool:
        return self.link.connected

    @property
    def lost_reason(self) -> str:
        return self.link.lost_reason

    def counters(self) -> dict[str, int]:
        return {**self.counts.snapshot(), "device.reconnects": self.link.reconnects}

    def read(self, timeout_s: float):
        return self.items.get(timeout_s)

    @property
    def done(self) -> bool:
        return self._stop.is_set()


def report_error(counts: Counts, link: Link, exc: BaseException) -> None:
    """An unexpected error in a driver's reader thread: counted (``device.errors``), shown as the lost reason
    and printed once per kind to stderr; the thread goes on (a driver thread never dies)."""
    counts.add("device.errors")
    link.failed(f"{type(exc).__name__}: {exc}")
    if counts.get("device.errors." + type(exc).__name__) == 0:
        LOG.warning(f"{link.what}: {type(exc).__name__}: {exc}")
    counts.add("device.errors." + type(exc).__name__)


def bgr_frame_jpeg(bgr: np.ndarray, quality: int = 85) -> bytes:
    """BGR uint8 (H, W, 3) or gray (H, W) -> JPEG bytes."""
    # imported here, not at the top: keeps start-up fast
    import cv2

    ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(bgr), [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError("JPEG encoding failed")
    return buf.tobytes()


def parse_bool(text: str) -> bool:
    t = text.strip().lower()
    if t in ("1", "yes", "true", "on"):
        return True
    if t in ("0", "no", "false", "off"):
        return False
    raise ValueError(f"expected yes/no, got {text!r}")


def parse_size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not sep:
        raise ValueError(f"size must be WIDTHxHEIGHT, got {text!r}")
    return int(w), int(h)
