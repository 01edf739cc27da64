"""Pupil Core through Pupil Capture / Pupil Service's network API (ZMQ + msgpack).

Protocol: Pupil Remote is a ZMQ REP socket (``port``, default 50020). ``SUB_PORT`` answers the port of the
IPC backbone's PUB socket; ``t`` answers the current Pupil time (s, as text). The backbone sends multipart
messages ``[topic, msgpack dict, *raw frames]``. Gaze topics start with ``gaze.`` (``gaze.3d.01.``,
``gaze.3d.0.``, ``gaze.2d.1.`` ...) and carry ``norm_pos`` (normalized scene coordinates, origin
**bottom-left**: the driver flips y to gazegrasp's top-left), ``confidence`` and ``timestamp`` (Pupil
time, s). Scene frames come from the Frame Publisher plugin on ``frame.world``: ``width``, ``height``,
``index``, ``timestamp``, ``format`` (``jpeg`` | ``bgr`` | ``gray`` | ``yuv`` = I420) and the image in the
first raw frame (``__raw_data__``). A ``jpeg`` frame is passed on as is (no re-encoding).

Clock: every ``sync_interval`` s a burst of 8 ``t`` requests; each gives ``pupil_t`` between local send
``t0`` and receive ``t3``; :class:`edge.clock_sync.ClockSync` keeps the one with the lowest round trip and
fits offset and drift. ``clock()`` is the Pupil clock now (local monotonic mapped through that fit), so the
samples' own timestamps are published and the fusion peer syncs to ``clock()`` like to any device.

Validity: ``confidence < min_confidence`` (default 0.6, Pupil Labs' own threshold) -> published with
``valid`` False. Bad input (not msgpack, not a dict, wrong field shapes, NaN, a gaze time not after the
last accepted one, a frame whose pixel buffer does not match its size) is counted (``rejected.*``) and
never published; Pupil Capture's binocular mapper can emit a monocular sample slightly out of order,
which is rejected as ``rejected.backwards`` (use ``topic=gaze.3d.01.`` to take binocular samples only).

Frames: Pupil Capture publishes scene frames only while its Frame Publisher plugin runs, and it does not by
default. On each connection the driver asks Pupil Remote to start it (the notification ``notify.start_plugin``
with ``{"subject": "start_plugin", "name": "Frame_Publisher", "args": {"format": frame_format}}``, as Pupil
Labs' own helper scripts do); if no frame arrives within ``frame_timeout`` s anyway (Pupil Service has no
world camera; the plugin failed), health says so (degraded, the gaze still flows) and one log line names the
plugin.

Loss: Pupil Remote not answering within ``req_timeout`` s (or no data for ``timeout`` s) -> ``connected``
False with the reason; the driver reconnects (asking ``SUB_PORT`` again: a restarted Capture may use
another port), re-syncs the clock and accepts the restarted clock afresh (``device.reconnects``).
"""

from __future__ import annotations

import logging
import math
import threading
import time

import numpy as np

from edge.clock_sync import ClockSync, ProbeResult
from peers.drivers import Option, require
from peers.drivers._gaze import (
    MAX_BATCH,
    Counts,
    GazeGate,
    ItemQueue,
    Link,
    ReaderDriver,
    bgr_frame_jpeg,
    parse_bool,
    report_error,
)
from sim_sources.replay import Frame

KIND = "glasses"
NAME = "pupil-core"
SUMMARY = "Pupil Core via Pupil Capture/Service network API (Pupil Remote, gaze., frame.world)"
EXTRA = "pupil"
OPTIONS = {
    "host": Option("127.0.0.1", "computer running Pupil Capture / Service"),
    "port": Option(50020, "Pupil Remote port", int),
    "min_confidence": Option(0.6, "samples below this confidence are invalid", float),
    "topic": Option("gaze.", "gaze topic prefix to subscribe to"),
    "frames": Option(True, "subscribe to frame.world (Frame Publisher plugin)", parse_bool),
    "frame_format": Option("jpeg", "format asked of the Frame Publisher plugin: jpeg, bgr, gray or yuv",
                           lambda text: _frame_format(text)),
    "frame_timeout": Option(5.0, "no scene frame this long after connecting = say so in health, s",
                            lambda text: _frame_timeout(float(text))),
    "sync_interval": Option(2.0, "clock sync burst interval, s", float),
    "req_timeout": Option(0.5, "Pupil Remote reply timeout, s", float),
    "timeout": Option(2.0, "no data for this long = device lost, s", float),
    "jpeg_quality": Option(85, "JPEG quality for raw (bgr/gray/yuv) frames", int),
}

BURST = 8
FRAME_FORMATS = ("jpeg", "bgr", "gray", "yuv")
LOG = logging.getLogger(__name__)


def create(**options) -> PupilCore:
    return PupilCore(**options)


def _frame_format(text: str) -> str:
    if text not in FRAME_FORMATS:
        raise ValueError(f"frame_format must be one of {', '.join(FRAME_FORMATS)}, got {text!r}")
    return text


def _frame_timeout(seconds: float) -> float:
    if not seconds > 0:  # NaN too
        raise ValueError(f"frame_timeout must be > 0 s, got {seconds}")
    return seconds


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class PupilCore(ReaderDriver):
    """GlassesDriver for Pupil Capture / Service (see the module docstring)."""

    def __init__(self, host: str = "127.0.0.1", port: int = 50020, min_confidence: float = 0.6,
                 topic: str = "gaze.", frames: bool = True, sync_interval: float = 2.0, req_timeout: float = 0.5,
                 timeout: float = 2.0, jpeg_quality: int = 85, frame_format: str = "jpeg",
                 frame_timeout: float = 5.0) -> None:
        _frame_format(frame_format), _frame_timeout(frame_timeout)
        self.zmq = require("zmq", EXTRA, NAME)
        self.msgpack = require("msgpack", EXTRA, NAME)
        self.host, self.port, self.min_confidence, self.topic = host, port, min_confidence, topic
        self.want_frames, self.sync_interval, self.req_timeout = frames, sync_interval, req_timeout
        self.jpeg_quality = jpeg_quality
        self.frame_format, self.frame_timeout = frame_format, frame_timeout
        self._frames_due: float | None = None  # monotonic time by which a frame should have arrived
        self._no_frames = ""  # the health message while frames are missing
        self.counts = Counts()
        self.link = Link(timeout, f"Pupil Remote {host}:{port}")
        self.gate = GazeGate(self.counts)
        self.items = ItemQueue(self.counts)
        self.sync = ClockSync()
        self._sync_lock = threading.Lock()
        self.frame_size: tuple[int, int] | None = None
        self._frame_seq = 0
        self._last_frame_t = -math.inf
        self._ctx = self.zmq.Context()
        self._req = self._sub = None
        self._next_sync = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="pupil-core", daemon=True)
        self._thread.start()

    # ------------------------------------------------------------------ GlassesDriver
    def clock(self) -> float:
        now = time.monotonic()
        with self._sync_lock:
            return float(self.sync.to_device(now)) if self.sync.ready else now

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        if not self._thread.is_alive():  # term() would wait for a stuck thread's sockets forever
            self._ctx.term()

    @property
    def warning(self) -> str:
        """Why the device works only in part ("" when it works fully): scene frames missing."""
        return self._no_frames

    # ------------------------------------------------------------------ Pupil Remote
    def _request(self, text: str, payload: bytes | None = None) -> str | None:
        zmq = self.zmq
        if self._req is None:
            self._req = self._ctx.socket(zmq.REQ)
            self._req.setsockopt(zmq.LINGER, 0)
            self._req.connect(f"tcp://{self.host}:{self.port}")
        if payload is None:
            self._req.send_string(text)
        else:  # a notification: topic and msgpack payload in one two-part request
            self._req.send_multipart([text.encode(), payload])
        if self._req.poll(int(self.req_timeout * 1000)):
            return self._req.recv_string()
        self._req.close(0)  # a REQ socket without its reply is stuck: start over with a new one
        self._req = None
        return None

    def _sync_clock(self) -> bool:
        probes = []
        for _ in range(BURST):
            t0 = time.monotonic()
            answer = self._request("t")
            t3 = time.monotonic()
            if answer is None:
                return False
            try:
                pt = float(answer)
            except ValueError:
                self.counts.add("rejected.clock")
                continue
            probes.append(ProbeResult(t0, pt, pt, t3))
        with self._sync_lock:
            if probes and not self.sync.add_burst(probes):
                self.counts.add("rejected.clock_burst")
        return True

    def _connect(self) -> bool:
        zmq = self.zmq
        answer = self._request("SUB_PORT")
        if answer is None:
            self.link.failed(f"not answering within {self.req_timeout} s")
            return False
        try:
            sub_port = int(answer)
        except ValueError:
            self.link.failed(f"SUB_PORT answer {answer[:40]!r} is not a port")
            return False
        with self._sync_lock:
            self.sync = ClockSync(self.sync.params)  # a restarted Capture has another Pupil time
        if not self._sync_clock():
            self.link.failed("clock requests not answered")
            return False
        self._sub = self._ctx.socket(zmq.SUB)
        self._sub.setsockopt(zmq.LINGER, 0)
        self._sub.connect(f"tcp://{self.host}:{sub_port}")
        self._sub.setsockopt_string(zmq.SUBSCRIBE, self.topic)
        if self.want_frames:
            self._sub.setsockopt_string(zmq.SUBSCRIBE, "frame.world")
            self._start_frame_publisher()
        return True

    def _start_frame_publisher(self) -> None:
        """Ask Pupil Capture to run its Frame Publisher (a no-op when it already runs); start the frame clock."""
        note = {"subject": "start_plugin", "name": "Frame_Publisher", "args": {"format": self.frame_format}}
        if self._request("notify.start_plugin", self.msgpack.packb(note, use_bin_type=True)) is None:
            self.counts.add("device.frame_publisher_unanswered")
        self._frames_due = time.monotonic() + self.frame_timeout

    def _check_frames(self) -> None:
        if self._frames_due is None or self._no_frames or time.monotonic() < self._frames_due:
            return
        self._no_frames = (f"no scene frames within {self.frame_timeout:g} s: is Pupil Capture's Frame Publisher "
                           "plugin running? (the driver asked it to start; gaze only until frames arrive)")
        LOG.warning(f"{self.link.what}: {self._no_frames}")

    def _disconnect(self) -> None:
        if self._sub is not None:
            self._sub.close(0)
            self._sub = None

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                try:
                    self._step()
                except Exception as exc:  # e.g. a ZMQ socket in a bad state after the device vanished
                    report_error(self.counts, self.link, exc)
                    self._disconnect()
                    if self._req is not None:
                        self._req.close(0)
                        self._req = None
                    self._stop.wait(0.5)
        finally:
            self._disconnect()
            if self._req is not None:
                self._req.close(0)

    def _step(self) -> None:
        """Connect if needed, re-sync the clock when due, receive what is there (<= 50 ms)."""
        if self._sub is None:
            if not self._connect():
                self._stop.wait(0.5)
                return
            self.gate.reset_time()
            self._next_sync = time.monotonic() + self.sync_interval
        if time.monotonic() >= self._next_sync:
            self._next_sync = time.monotonic() + self.sync_interval
            if not self._sync_clock():
                self.link.failed(f"not answering within {self.req_timeout} s")
                self._flush()
                self._disconnect()
                return
        self._receive()
        self._check_frames()

    def _receive(self) -> None:
        if not self._sub.poll(50):
            self._flush()
            return
        while self.gate.pending() < MAX_BATCH:
            try:
                parts = self._sub.recv_multipart(self.zmq.NOBLOCK)
            except self.zmq.Again:
                break
            self._message(parts, time.monotonic())
        self._flush()

    def _flush(self) -> None:
        msg = self.gate.flush()
        if msg is not None:
            self.items.put(msg)

    # ------------------------------------------------------------------ messages
    def _message(self, parts: list[bytes], arrival: float) -> None:
        if len(parts) < 2:
            self.counts.add("rejected.shape")
            return
        try:
            datum = self.msgpack.unpackb(parts[1], raw=False)
        except Exception:  # msgpack raises several types for garbage and truncation
            self.counts.add("rejected.garbage")
            return
        if not isinstance(datum, dict):
            self.counts.add("rejected.garbage")
            return
        topic = parts[0].decode("utf-8", errors="replace")
        if self.link.data(arrival):
            self.gate.reset_time()
        if topic.startswith("frame.world"):
            self._frame(datum, parts[2:])
        elif topic.startswith(self.topic):
            self._gaze(datum)

    def _gaze(self, d: dict) -> None:
        pos, conf, ts = d.get("norm_pos"), d.get("confidence"), d.get("timestamp")
        if not (isinstance(pos, (list, tuple)) and len(pos) == 2 and all(_number(v) for v in pos)
                and _number(conf) and _number(ts)):
            self.counts.add("rejected.shape")
            return
        if not math.isfinite(conf):
            self.counts.add("rejected.nan")
            return
        self.gate.add(ts, pos[0], 1.0 - pos[1], conf >= self.min_confidence)

    def _frame(self, d: dict, raw: list[bytes]) -> None:
        w, h, ts, fmt = d.get("width"), d.get("height"), d.get("timestamp"), d.get("format", "bgr")
        data = raw[0] if raw else d.get("__raw_data__")
        if isinstance(data, list):
            data = data[0] if data else None
        expected = {"bgr": 3.0, "gray": 1.0, "yuv": 1.5}
        if not (isinstance(w, int) and isinstance(h, int) and 0 < w <= 8192 and 0 < h <= 8192 and _number(ts)
                and isinstance(data, (bytes, bytearray)) and data and fmt in (*expected, "jpeg")
                and (fmt == "jpeg" or len(data) == int(w * h * expected[fmt]))):
            self.counts.add("rejected.frame_shape")
            return
        if not (math.isfinite(ts) and ts > self._last_frame_t):
            self.counts.add("rejected.frame_backwards" if math.isfinite(ts) else "rejected.nan")
            return
        self._last_frame_t = float(ts)
        self._frames_due, self._no_frames = None, ""
        self._flush()  # gaze captured before this frame goes out first
        self.frame_size = (w, h)
        self.items.put(Frame(self._frame_seq, float(ts), w, h, self._renderer(bytes(data), fmt, w, h)))
        self._frame_seq += 1

    def _renderer(self, data: bytes, fmt: str, w: int, h: int):
        quality = self.jpeg_quality
        if fmt == "jpeg":
            return lambda: data

        def render() -> bytes:
            # imported here, not at the top: keeps start-up fast
            # imported here, not at the top: keeps start-up fast
            import cv2

            buf = np.frombuffer(data, np.uint8)
            if fmt == "bgr":
                img = buf.reshape(h, w, 3)
            elif fmt == "gray":
                img = buf.reshape(h, w)
            else:
                img = cv2.cvtColor(buf.reshape(h * 3 // 2, w), cv2.COLOR_YUV2BGR_I420)
            return bgr_frame_jpeg(img, quality)
        return render
