"""Shared machinery of the real-armband drivers: a reader thread that connects, reads and reconnects.

A subclass implements ``_connect()`` (open the device link; set ``fs`` and ``n_channels`` the first
time), ``_read_block()`` (block briefly for data; return ``(samples volts (n, C), times (n,)[, refused (n,)])``
in the driver's clock, ``refused`` marking samples the driver rejected itself, or None if nothing came;
raise :class:`DeviceLost` when the link is gone) and
``_disconnect()``. The base class runs them on a daemon thread: chunks from :class:`EmgAssembler` go to a
queue that ``read(timeout)`` drains; ``connected`` is True while data flow (from the first block after a
connect until the link drops or the subclass calls ``mark_silent``), otherwise ``lost_reason`` says why;
it retries every ``retry_s`` seconds (``reconnects`` counts the successful re-connections).
``last_release_wall`` is when the chunk just returned by ``read`` was taken from the device (monotonic s;
the peer's ``--release-log`` / ``--json`` lateness is then the driver-to-put time). ``counters()`` merges
the assembler's rejections with the driver's own link counters (``emg.`` prefix).
"""

from __future__ import annotations

import queue
import threading
import time
from collections import Counter

import numpy as np

from edge import wire
from edge.device_stream import EmgAssembler


class DeviceLost(Exception):
    """The device link is gone (the message is the reason shown in health)."""


class ThreadedEmgDriver:
    name = "emg"
    max_abs_v = 10.0  # |value| above this is not a measurement (garbage): rejected

    def __init__(self, retry_s: float = 0.5) -> None:
        self.fs: float | None = None
        self.n_channels: int | None = None
        self.retry_s = float(retry_s)
        self.connected = False
        self.lost_reason = "connecting"
        self.link: Counter[str] = Counter()  # connects, reconnects, link errors ...
        self._assembler: EmgAssembler | None = None
        self._queue: queue.Queue[tuple[wire.EmgChunk, float]] = queue.Queue(maxsize=10000)
        self.last_release_wall: float | None = None  # when the last chunk read was taken from the device (monotonic)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._lock = threading.Lock()

    # the peer's side -----------------------------------------------------------------------------------
    def clock(self) -> float:
        """The driver clock (s) its samples are stamped with: local monotonic unless a subclass says not."""
        return time.monotonic()

    def start(self) -> None:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=f"{self.name}-reader", daemon=True)
            self._thread.start()

    def read(self, timeout_s: float) -> wire.EmgChunk | None:
        if self._thread is None:
            self.start()
        try:
            chunk, self.last_release_wall = self._queue.get(timeout=timeout_s)
        except queue.Empty:
            return None
        return chunk

    @property
    def done(self) -> bool:
        return False  # a device never runs out; the peer stops on a signal

    def counters(self) -> dict[str, int]:
        with self._lock:
            total = Counter(self.link)
            if self._assembler is not None:
                total.update(self._assembler.counts)
        return {f"emg.{k}": int(v) for k, v in sorted(total.items())}

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self._safe_disconnect()

    # the reader thread ---------------------------------------------------------------------------------
    def count(self, key: str, n: int = 1) -> None:
        with self._lock:
            self.link[key] += int(n)

    def reject(self, reason: str, n: int = 1) -> None:
        """A rejection found before the assembler (bad bytes, bad timestamps at the source)."""
        self.count(f"rejected_{reason}", n)

    def mark_silent(self, reason: str) -> None:
        """The link is open but no data flow: reported lost until the next block arrives."""
        self.connected, self.lost_reason = False, reason

    def _run(self) -> None:
        ever = False
        while not self._stop.is_set():
            try:
                self._connect()
            except Exception as exc:  # noqa: BLE001 - DeviceLost, OSError, or a library error: retry, never die
                self.lost_reason = str(exc) or exc.__class__.__name__
                self.count("connect_failures")
                if not isinstance(exc, DeviceLost | OSError):
                    self.count("driver_errors")
                self._safe_disconnect()
                self._stop.wait(self.retry_s)
                continue
            if self._assembler is None:
                self._assembler = EmgAssembler(self.fs, self.n_channels, max_abs_v=self.max_abs_v)
            self.count("reconnects" if ever else "connects")
            ever = True
            self.lost_reason = "link open, no samples yet"
            try:
                while not self._stop.is_set():
                    block = self._read_block()
                    if block is None:
                        continue
                    taken = time.monotonic()
                    if not self.connected:
                        self.connected, self.lost_reason = True, ""
                    with self._lock:
                        chunks = self._assembler.feed(*block)
                    for c in chunks:
                        self._put((c, taken))
            except Exception as exc:  # noqa: BLE001 - as above: the link is re-opened
                self.lost_reason = str(exc) or exc.__class__.__name__
                if not isinstance(exc, DeviceLost | OSError):
                    self.count("driver_errors")
            self.connected = False
            if self._stop.is_set():
                break
            self.count("lost")
            self._safe_disconnect()
            self._stop.wait(self.retry_s)

    def _put(self, item: tuple[wire.EmgChunk, float]) -> None:
        try:
            self._queue.put_nowait(item)
        except queue.Full:  # the peer stopped reading: keep the newest, count the oldest as dropped
            self._queue.get_nowait()
            self._queue.put_nowait(item)
            self.count("queue_dropped")

    def _safe_disconnect(self) -> None:
        try:
            self._disconnect()
        except Exception:  # noqa: BLE001 - closing a broken link must not kill the reader
            self.count("close_errors")

    # subclass hooks --------------------------------------------------------------------------------------
    def _connect(self) -> None:
        raise NotImplementedError

    def _read_block(self) -> tuple[np.ndarray, np.ndarray] | None:
        raise NotImplementedError

    def _disconnect(self) -> None:
        raise NotImplementedError
