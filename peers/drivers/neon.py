"""Pupil Labs Neon / Pupil Invisible through ``pupil-labs-realtime-api`` (its ``simple`` interface).

The device object (``pupil_labs.realtime_api.simple.Device``, found by ``discover_one_device`` or built
from ``address``/``port``) delivers gaze with ``receive_gaze_datum(timeout_seconds)`` (``x``, ``y`` in
scene-camera pixels, ``worn``, ``timestamp_unix_seconds`` on the Companion phone's clock) and scene frames
with ``receive_scene_video_frame(timeout_seconds)`` (``bgr_pixels`` or ``av_frame``,
``timestamp_unix_seconds``). Gaze is divided by the scene frame size (the first frame's, else
``scene_size``, Neon 1600x1200) to normalized top-left coordinates; ``worn`` False -> invalid. The simple
interface keeps only the newest datum per sensor (a deque of length 1), so a reader that falls behind
loses samples: a step between accepted gaze times above 1.5 periods of ``rate`` is counted (``gaps.gaze``).

Clock: samples keep the Companion's Unix time. ``estimate_time_offset()`` (the API's time-echo protocol;
``time_offset_ms.mean`` = Companion clock minus this computer's wall clock) is run at connect and every
``offset_interval`` s; ``clock()`` = ``time.time() + offset``, which the fusion peer syncs to.

Loss: an exception from the API (the phone left the network, the app stopped) or no gaze for ``timeout`` s
-> ``connected`` False with the reason; the driver closes the device and connects again every ``retry`` s.
Bad data (NaN, wrong types, times not after the last one) are counted rejections.

``factory`` (``MODULE:CALLABLE``, called as ``CALLABLE(address, port)``) replaces the API's device, e.g.
for tests: no Neon simulator exists, so this driver is tested only against a fake of the device object.
"""

from __future__ import annotations

import importlib
import math
import threading
import time

from peers.drivers import Option, require
from peers.drivers._gaze import (
    Counts,
    GazeGate,
    ItemQueue,
    Link,
    ReaderDriver,
    bgr_frame_jpeg,
    parse_bool,
    parse_size,
    report_error,
)
from sim_sources.replay import Frame

KIND = "glasses"
NAME = "neon"
SUMMARY = "Pupil Labs Neon / Invisible via pupil-labs-realtime-api (gaze in scene pixels, scene video)"
EXTRA = "neon"
OPTIONS = {
    "address": Option("", "Companion phone address (empty: discover on the network)"),
    "port": Option(8080, "Companion real-time API port", int),
    "frames": Option(True, "receive scene video frames", parse_bool),
    "scene_size": Option((1600, 1200), "scene camera size until the first frame, WxH", parse_size),
    "rate": Option(200.0, "nominal gaze rate, Hz (for counting lost samples)", float),
    "offset_interval": Option(10.0, "time-offset estimation interval, s", float),
    "timeout": Option(2.0, "no gaze for this long = device lost, s", float),
    "retry": Option(1.0, "reconnect interval, s", float),
    "discover_timeout": Option(10.0, "discovery timeout, s", float),
    "jpeg_quality": Option(85, "JPEG quality of frames on the wire", int),
    "factory": Option("", "MODULE:CALLABLE(address, port) -> device object (tests); empty: the API's Device"),
}


def create(**options) -> Neon:
    return Neon(**options)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class Neon(ReaderDriver):
    """GlassesDriver for Neon / Invisible (see the module docstring)."""

    def __init__(self, address: str = "", port: int = 8080, frames: bool = True, scene_size=(1600, 1200),
                 rate: float = 200.0, offset_interval: float = 10.0, timeout: float = 2.0, retry: float = 1.0,
                 discover_timeout: float = 10.0, jpeg_quality: int = 85, factory: str = "") -> None:
        self.address, self.port, self.want_frames = address, port, frames
        self.scene_size, self.offset_interval, self.retry = tuple(scene_size), offset_interval, retry
        self.max_step_s = 1.5 / rate if rate > 0 else math.inf
        self.discover_timeout, self.jpeg_quality = discover_timeout, jpeg_quality
        self._factory = self._load_factory(factory)
        self.counts = Counts()
        self.link = Link(timeout, f"Neon Companion {address or '(discovered)'}")
        self.gate = GazeGate(self.counts)
        self.items = ItemQueue(self.counts)
        self.frame_size: tuple[int, int] | None = None
        self.offset_s = 0.0  # Companion clock - local wall clock
        self._frame_seq = 0
        self._last_frame_t = -math.inf
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="neon", daemon=True)
        self._thread.start()

    def _load_factory(self, spec: str):
        if spec:
            module, _, name = spec.partition(":")
            return getattr(importlib.import_module(module), name)
        simple = require("pupil_labs.realtime_api.simple", EXTRA, NAME)

        def make(address: str, port: int):
            if address:
                return simple.Device(address, port)
            device = simple.discover_one_device(max_search_duration_seconds=self.discover_timeout)
            if device is None:
                raise ConnectionError("no Neon / Invisible Companion found on the network")
            return device
        return make

    # ------------------------------------------------------------------ GlassesDriver
    def clock(self) -> float:
        return time.time() + self.offset_s

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)

    # ------------------------------------------------------------------
    def _estimate_offset(self, device) -> None:
        est = device.estimate_time_offset()
        mean = getattr(getattr(est, "time_offset_ms", None), "mean", None)
        if _number(mean) and math.isfinite(mean):
            self.offset_s = mean / 1e3
        else:
            self.counts.add("rejected.time_offset")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                device = self._factory(self.address, self.port)
                self._estimate_offset(device)
            except Exception as exc:
                self.link.failed(f"cannot connect: {exc}")
                self._stop.wait(self.retry)
                continue
            self.gate.reset_time()
            self._last_frame_t = -math.inf
            session = threading.Event()  # set when this connection ends
            workers = [threading.Thread(target=self._offsets, args=(device, session), daemon=True)]
            if self.want_frames:
                workers.append(threading.Thread(target=self._frames, args=(device, session), daemon=True))
            for w in workers:
                w.start()
            self._gaze(device, session)
            session.set()
            for w in workers:
                w.join(timeout=3.0)
            try:
                device.close()
            except Exception:
                pass
            if not self._stop.is_set():
                self._stop.wait(self.retry)

    def _offsets(self, device, session: threading.Event) -> None:
        while not session.wait(self.offset_interval):
            try:
                self._estimate_offset(device)
            except Exception as exc:
                self.link.failed(f"time offset estimation failed: {exc}")
                session.set()

    def _gaze(self, device, session: threading.Event) -> None:
        while not (self._stop.is_set() or session.is_set()):
            try:
                datum = device.receive_gaze_datum(timeout_seconds=0.05)
            except Exception as exc:
                self.link.failed(f"gaze stream: {exc}")
                break
            if datum is None:
                continue
            try:
                self._gaze_datum(datum)
            except Exception as exc:  # an object of an unexpected kind from the API
                report_error(self.counts, self.link, exc)
                continue
            msg = self.gate.flush()
            if msg is not None:
                self.items.put(msg)

    def _gaze_datum(self, datum) -> None:
        x, y = getattr(datum, "x", None), getattr(datum, "y", None)
        ts, worn = getattr(datum, "timestamp_unix_seconds", None), getattr(datum, "worn", True)
        if not (_number(x) and _number(y) and _number(ts)):
            self.counts.add("rejected.shape")
            return
        if self.link.data():
            self.gate.reset_time()
        w, h = self.frame_size or self.scene_size
        last = self.gate.last_t
        if self.gate.add(ts, x / w, y / h, bool(worn)) and math.isfinite(last) and ts - last > self.max_step_s:
            self.counts.add("gaps.gaze")

    def _frames(self, device, session: threading.Event) -> None:
        while not (self._stop.is_set() or session.is_set()):
            try:
                frame = device.receive_scene_video_frame(timeout_seconds=0.1)
            except Exception as exc:
                self.link.failed(f"scene video: {exc}")
                session.set()
                return
            if frame is None:
                continue
            ts = getattr(frame, "timestamp_unix_seconds", None)
            try:
                bgr = frame.bgr_pixels if hasattr(frame, "bgr_pixels") else frame.av_frame.to_ndarray(format="bgr24")
                h, w = bgr.shape[:2]
                ok = bgr.ndim == 3 and bgr.shape[2] == 3 and bgr.dtype.name == "uint8"
            except Exception:
                ok = False
            if not (ok and _number(ts)):
                self.counts.add("rejected.frame_shape")
                continue
            if not (math.isfinite(ts) and ts > self._last_frame_t):
                self.counts.add("rejected.frame_backwards")
                continue
            self._last_frame_t = ts
            self.frame_size = (w, h)
            self.items.put(Frame(self._frame_seq, float(ts), w, h,
                                 lambda img=bgr, q=self.jpeg_quality: bgr_frame_jpeg(img, q)))
            self._frame_seq += 1
