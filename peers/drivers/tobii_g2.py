"""Tobii Pro Glasses 2 (the paper's glasses): live gaze over UDP, scene video through OpenCV's FFmpeg backend.

Protocol (Tobii Pro Glasses 2 API; the same as the ``tobiiglassesctrl`` client): the client sends a
keep-alive JSON ``{"type": "live.data.unicast", "key": UUID, "op": "start"}`` from its UDP socket to the
glasses' port 49152 about once a second; the glasses answer that socket with one JSON object per datagram
(``{"ts": µs, "s": status, "gidx": n, "gp": [x, y]}`` for the gaze point, other objects for pupil, 3D gaze,
IMU and video sync). ``gp`` is normalized scene coordinates with the origin top-left; ``s != 0`` marks an
invalid sample (published with ``valid`` False). ``ts`` is the device clock in microseconds.

Scene video (``video``): ``rtsp`` opens the glasses' RTSP stream ``rtsp://HOST:RTSP_PORT/live/scene``;
``udp`` sends the ``live.video.unicast`` keep-alive from a second socket and relays the MPEG-TS datagrams
the glasses send back to a loopback port that OpenCV's FFmpeg backend reads; any other value is a URL or a
file path opened as is (a file is played once, paced at its frame rate, each frame stamped with the device
clock at the start of playback plus its time in the file); ``off`` for none. A live frame's device time is
the device clock when it is decoded (OpenCV does not expose the MPEG-TS timestamps the glasses' ``pts``
sync objects refer to), i.e. late by the decoding delay (tens of ms over RTSP).

Clock: the protocol has no clock query, so the device clock is estimated from arrivals
(:class:`peers.drivers._gaze.ArrivalClock`: device time minus arrival time, least-delayed sample over
10 s); ``clock()`` returns it and the fusion peer syncs to it like to any device.

Bad input: a datagram that is not a JSON object (``rejected.garbage``), a ``gp`` that is not two numbers or
a non-numeric ``ts`` (``rejected.shape``), NaN (``rejected.nan``), a time not after the last one
(``rejected.backwards``), a time more than ``max_jump`` s ahead of the clock estimate (``rejected.future``):
counted, never published; but 25 such samples in a row with increasing times are a device clock step (the
glasses restarted or their clock was set within the loss timeout): the driver restarts its clock estimate
from them (``device.clock_steps``). No data for ``timeout`` s, or a socket error -> ``connected`` False with the
reason; keep-alives continue, and when data returns the driver accepts the (possibly restarted) device
clock afresh and counts ``device.reconnects``.

The REST API on port 80 (calibration, recordings) is not used: live streaming needs only the keep-alives.
"""

from __future__ import annotations

import json
import math
import os
import socket
import threading
import time
import uuid

from peers.drivers import Option
from peers.drivers._gaze import (
    MAX_BATCH,
    ArrivalClock,
    Counts,
    GazeGate,
    ItemQueue,
    Link,
    ReaderDriver,
    StepDetector,
    bgr_frame_jpeg,
    report_error,
)
from sim_sources.replay import Frame

KIND = "glasses"
NAME = "tobii-g2"
SUMMARY = "Tobii Pro Glasses 2: live gaze over UDP (keep-alive), scene video via OpenCV/FFmpeg (RTSP, UDP, file)"
EXTRA = None  # the standard library and OpenCV (a core dependency) are enough
OPTIONS = {
    "host": Option("192.168.71.50", "glasses address (the glasses' own WLAN default)"),
    "port": Option(49152, "live data UDP port", int),
    "video": Option("rtsp", "scene video: rtsp, udp, off, or a URL / file path"),
    "rtsp_port": Option(8554, "RTSP port of the scene stream", int),
    "keepalive": Option(1.0, "keep-alive interval, s", float),
    "timeout": Option(1.0, "no data for this long = device lost, s", float),
    "max_jump": Option(5.0, "reject samples this far ahead of the clock estimate, s", float),
    "jpeg_quality": Option(85, "JPEG quality of frames on the wire", int),
}


def create(**options) -> TobiiG2:
    return TobiiG2(**options)


def _number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


class TobiiG2(ReaderDriver):
    """GlassesDriver for Tobii Pro Glasses 2 (see the module docstring)."""

    def __init__(self, host: str = "192.168.71.50", port: int = 49152, video: str = "rtsp", rtsp_port: int = 8554,
                 keepalive: float = 1.0, timeout: float = 1.0, max_jump: float = 5.0, jpeg_quality: int = 85) -> None:
        self.host, self.port, self.keepalive_s, self.max_jump = host, port, keepalive, max_jump
        self.jpeg_quality = jpeg_quality
        self.counts = Counts()
        self.link = Link(timeout, f"Tobii glasses {host}:{port}")
        self.arrival_clock = ArrivalClock()
        self.gate = GazeGate(self.counts, on_step=self._clock_step)
        self.future_steps = StepDetector()
        self.items = ItemQueue(self.counts)
        self.frame_size: tuple[int, int] | None = None
        self._stop = threading.Event()
        self._video_done = video == "off"
        self._peer = (host, port)
        self._key = str(uuid.uuid4())
        self._sock = self._udp_socket()
        self._threads = [threading.Thread(target=self._data_loop, name="tobii-data", daemon=True)]
        self._video_source = self._resolve_video(video, rtsp_port)
        if self._video_source is not None:
            self._threads.append(threading.Thread(target=self._video_loop, name="tobii-video", daemon=True))
        self._frame_seq = 0
        self._last_frame_t = -math.inf
        for t in self._threads:
            t.start()

    # ------------------------------------------------------------------ GlassesDriver
    def clock(self) -> float:
        off = self.arrival_clock.offset
        return time.monotonic() + (0.0 if math.isnan(off) else off)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=3.0)
        self._sock.close()

    # ------------------------------------------------------------------ live data
    def _udp_socket(self) -> socket.socket:
        family = socket.AF_INET6 if ":" in self.host else socket.AF_INET
        sock = socket.socket(family, socket.SOCK_DGRAM)
        sock.settimeout(0.05)
        return sock

    def _keepalive(self, sock: socket.socket, kind: str, key: str) -> None:
        msg = json.dumps({"type": kind, "key": key, "op": "start"}).encode()
        try:
            sock.sendto(msg, self._peer)
        except OSError as exc:
            self.link.failed(f"keep-alive failed: {exc}")

    def _data_loop(self) -> None:
        while not self._stop.is_set():
            try:
                self._receive_data()
            except Exception as exc:
                report_error(self.counts, self.link, exc)
                self._stop.wait(0.1)

    def _receive_data(self) -> None:
        next_ka = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if now >= next_ka:
                self._keepalive(self._sock, "live.data.unicast", self._key)
                next_ka = now + self.keepalive_s
            try:
                data = self._sock.recv(65536)
            except TimeoutError:
                self._flush()
                continue
            except OSError as exc:  # ICMP port unreachable on loopback: nobody at the glasses' port
                self.link.failed(str(exc.strerror or exc))
                self._flush()
                self._stop.wait(0.05)
                continue
            self._packet(data, time.monotonic())
            if self.gate.pending() >= MAX_BATCH:
                self._flush()
            else:
                self._sock.setblocking(False)  # drain what is already here into one message
                try:
                    while self.gate.pending() < MAX_BATCH:
                        self._packet(self._sock.recv(65536), time.monotonic())
                except (BlockingIOError, OSError):
                    pass
                finally:
                    self._sock.settimeout(0.05)
                self._flush()

    def _flush(self) -> None:
        msg = self.gate.flush()
        if msg is not None:
            self.items.put(msg)

    def _packet(self, data: bytes, arrival: float) -> None:
        try:
            obj = json.loads(data)
        except (ValueError, UnicodeDecodeError):
            self.counts.add("rejected.garbage")
            return
        if not isinstance(obj, dict):
            self.counts.add("rejected.garbage")
            return
        if "gp" not in obj:
            if _number(obj.get("ts")):
                self._alive(arrival)  # pupil, 3D gaze, IMU, sync objects: the device is there
            else:
                self.counts.add("rejected.shape")
            return
        gp, ts = obj.get("gp"), obj.get("ts")
        if not (isinstance(gp, list) and len(gp) == 2 and all(_number(v) for v in gp) and _number(ts)
                and _number(obj.get("s", 0))):
            self.counts.add("rejected.shape")
            return
        self._alive(arrival)
        t = ts * 1e-6
        off = self.arrival_clock.offset
        if math.isfinite(t) and not math.isnan(off) and t - (arrival + off) > self.max_jump:
            if not self.future_steps.rejected(t):
                self.counts.add("rejected.future")
                return
            self.counts.add("device.clock_steps")  # a run of them: the device clock was set forward
            self._clock_step()
            self.gate.reset_time()
        else:
            self.future_steps.clear()
        if self.gate.add(t, gp[0], gp[1], obj.get("s", 0) == 0):
            self.arrival_clock.observe(t, arrival)

    def _clock_step(self) -> None:
        self._flush()
        self.arrival_clock.reset()

    def _alive(self, arrival: float) -> None:
        if self.link.data(arrival):  # back after a loss: the device may have restarted with another clock
            self._flush()
            self.gate.reset_time()
            self.arrival_clock.reset()

    # ------------------------------------------------------------------ scene video
    def _resolve_video(self, video: str, rtsp_port: int) -> str | None:
        if video == "off":
            return None
        if video == "rtsp":
            host = f"[{self.host}]" if ":" in self.host else self.host
            return f"rtsp://{host}:{rtsp_port}/live/scene"
        if video == "udp":
            return "udp"
        return video

    def _udp_relay(self) -> tuple[str, threading.Thread]:
        """Keep-alive + relay of the glasses' MPEG-TS datagrams to a loopback port OpenCV listens on."""
        probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        probe.bind(("127.0.0.1", 0))
        relay_port = probe.getsockname()[1]
        probe.close()
        video_sock = self._udp_socket()
        key = self._key + "_video"

        def run() -> None:
            out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
            next_ka = 0.0
            try:
                while not self._stop.is_set():
                    now = time.monotonic()
                    if now >= next_ka:
                        self._keepalive(video_sock, "live.video.unicast", key)
                        next_ka = now + self.keepalive_s
                    try:
                        out.sendto(video_sock.recv(65536), ("127.0.0.1", relay_port))
                    except OSError:
                        continue
            finally:
                out.close()
                video_sock.close()

        thread = threading.Thread(target=run, name="tobii-video-relay", daemon=True)
        thread.start()
        return f"udp://127.0.0.1:{relay_port}?overrun_nonfatal=1&fifo_size=1000000", thread

    def _video_loop(self) -> None:
        # imported here, not at the top: keeps start-up fast
        import cv2

        source = self._video_source
        if source == "udp":
            source, relay = self._udp_relay()
            self._threads.append(relay)
        is_file = os.path.isfile(source)
        backoff = 1.0
        while not self._stop.is_set():
            cap = cv2.VideoCapture(source, cv2.CAP_FFMPEG)
            if not cap.isOpened():
                self.counts.add("video.open_failed")
                if is_file:
                    break
                self._stop.wait(backoff)
                backoff = min(10.0, backoff * 2)  # the glasses may be off for long: retry less often
                continue
            backoff = 1.0
            self._play(cap, is_file)
            cap.release()
            if is_file:
                break
            self.counts.add("video.reopened")
        self._video_done = True

    def _play(self, cap, paced: bool) -> None:
        # imported here, not at the top: keeps start-up fast
        import cv2

        start, device_start = time.monotonic(), self.clock()
        while not self._stop.is_set():
            ok, bgr = cap.read()
            if not ok or bgr is None:
                if not paced:
                    self.counts.add("video.read_failed")
                return
            if paced:  # a file stands in for a live stream: each frame at its own time from the start
                pos = cap.get(cv2.CAP_PROP_POS_MSEC) / 1e3
                self._stop.wait(max(0.0, start + pos - time.monotonic()))
                t = device_start + pos
            else:
                t = self.clock()
            if not t > self._last_frame_t:
                self.counts.add("rejected.frame_backwards")
                continue
            self._last_frame_t = t
            h, w = bgr.shape[:2]
            self.frame_size = (w, h)
            self.items.put(Frame(self._frame_seq, t, w, h,
                                 lambda img=bgr, q=self.jpeg_quality: bgr_frame_jpeg(img, q)))
            self._frame_seq += 1
            self.counts.add("captured.video")
