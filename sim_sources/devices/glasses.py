"""Protocol simulators of eye-tracking glasses for the driver tests (loopback, configurable ports).

- :class:`TobiiG2Sim`: Tobii Pro Glasses 2 live API: a UDP socket at the glasses' data port that registers
  every client sending a ``live.data.unicast`` (or ``live.video.unicast``) keep-alive and sends it JSON
  objects, one per datagram (``{"ts": µs, "s": 0, "gidx": n, "gp": [x, y]}``), on the device clock
  ``monotonic + offset_s``, and accelerometer objects (``"ac"``) at 50 Hz in the background; the video
  clients get MPEG-TS datagrams (188-byte packets, 7 per datagram)
  from a file.
- :class:`PupilCoreSim`: Pupil Capture's network API: Pupil Remote (ZMQ REP) answering ``SUB_PORT``,
  ``PUB_PORT``, ``t`` (Pupil time), ``v``; an IPC backbone PUB socket sending multipart
  ``[topic, msgpack dict, *raw frames]`` for ``gaze.3d.01.`` and ``frame.world``.

Each ``send_*`` returns what the driver must publish: ``(device time s, local monotonic send time, x, y
top-left normalized, valid)``.
"""

from __future__ import annotations

import json
import socket
import threading
import time

import msgpack
import numpy as np


class TobiiG2Sim:
    def __init__(self, port: int = 0, offset_s: float = 5000.0) -> None:
        self.offset_s = offset_s
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind(("127.0.0.1", port))
        self.port = self.sock.getsockname()[1]
        self.sock.settimeout(0.02)
        self.data_clients: set = set()
        self.video_clients: set = set()
        self.keepalives = 0
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._gidx = 0
        self._threads = [threading.Thread(target=self._serve, daemon=True),
                         threading.Thread(target=self._imu, daemon=True)]
        for t in self._threads:
            t.start()

    def device_time(self) -> float:
        return time.monotonic() + self.offset_s

    def _serve(self) -> None:
        while not self._stop.is_set():
            try:
                data, addr = self.sock.recvfrom(4096)
            except (TimeoutError, OSError):
                continue
            try:
                msg = json.loads(data)
            except ValueError:
                continue
            if msg.get("op") == "start":
                self.keepalives += 1
                with self._lock:
                    (self.data_clients if msg.get("type") == "live.data.unicast" else self.video_clients).add(addr)

    def _imu(self) -> None:
        """Accelerometer objects at 50 Hz, as the glasses send besides gaze (the link stays alive between the
        test's gaze bursts)."""
        while not self._stop.wait(0.02):
            try:
                self.send_object({"ts": int(self.device_time() * 1e6), "s": 0, "ac": [0.0, -9.8, 0.1]})
            except OSError:
                pass

    def wait_client(self, timeout: float = 10.0, video: bool = False) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.video_clients if video else self.data_clients:
                return
            time.sleep(0.01)
        raise TimeoutError("no keep-alive from the driver")

    def send_raw(self, data: bytes) -> None:
        with self._lock:
            clients = list(self.data_clients)
        for addr in clients:
            self.sock.sendto(data, addr)

    def send_object(self, obj: dict) -> None:
        self.send_raw(json.dumps(obj).encode())

    def send_gaze(self, x: float, y: float, s: int = 0, ts_us: int | None = None):
        local = time.monotonic()
        ts = int(round((local + self.offset_s) * 1e6)) if ts_us is None else ts_us
        self._gidx += 1
        self.send_object({"ts": ts, "s": s, "gidx": self._gidx, "l": 48, "gp": [x, y]})
        return ts * 1e-6, local, x, y, s == 0

    def stream_video(self, ts_bytes: bytes, bytes_per_s: float = 200_000.0) -> None:
        """Send an MPEG-TS byte string to the video clients in 1316-byte datagrams, looping, paced."""
        def run() -> None:
            chunk = 188 * 7
            i = 0
            while not self._stop.is_set():
                with self._lock:
                    clients = list(self.video_clients)
                part = ts_bytes[i:i + chunk]
                for addr in clients:
                    try:
                        self.sock.sendto(part, addr)
                    except OSError:
                        pass
                i = (i + chunk) % len(ts_bytes)
                time.sleep(chunk / bytes_per_s)

        thread = threading.Thread(target=run, daemon=True)
        thread.start()
        self._threads.append(thread)

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(timeout=2)
        self.sock.close()


class PupilCoreSim:
    """Pupil Capture's Pupil Remote + IPC backbone on loopback; Pupil time = monotonic + offset_s."""

    def __init__(self, remote_port: int, offset_s: float = -300.0, pub_port: int | None = None) -> None:
        # imported here, not at the top: keeps start-up fast
        import zmq

        self.offset_s = offset_s
        self.ctx = zmq.Context()
        self.rep = self.ctx.socket(zmq.REP)
        self.rep.setsockopt(zmq.LINGER, 0)
        self.rep.bind(f"tcp://127.0.0.1:{remote_port}")
        self.pub = self.ctx.socket(zmq.XPUB)  # XPUB: the test can wait for the driver's subscriptions
        self.pub.setsockopt(zmq.LINGER, 0)
        self.subscriptions: list[bytes] = []
        if pub_port:
            self.pub.bind(f"tcp://127.0.0.1:{pub_port}")
            self.sub_port = pub_port
        else:
            self.sub_port = self.pub.bind_to_random_port("tcp://127.0.0.1")
        self.remote_port = remote_port
        self.requests: list[str] = []
        self.notifications: list[dict] = []  # notify.* requests (e.g. start_plugin Frame_Publisher), decoded
        self._stop = threading.Event()
        self._pub_lock = threading.Lock()
        self._thread = threading.Thread(target=self._serve, daemon=True)
        self._thread.start()

    def pupil_time(self) -> float:
        return time.monotonic() + self.offset_s

    def _serve(self) -> None:
        # imported here, not at the top: keeps start-up fast
        import zmq

        poller = zmq.Poller()
        poller.register(self.rep, zmq.POLLIN)
        poller.register(self.pub, zmq.POLLIN)
        while not self._stop.is_set():
            ready = dict(poller.poll(20))
            if self.pub in ready:
                with self._pub_lock:
                    msg = self.pub.recv()
                if msg[:1] == b"\x01":
                    self.subscriptions.append(msg[1:])
            if self.rep not in ready:
                continue
            parts = self.rep.recv_multipart()
            req = parts[0].decode()
            self.requests.append(req)
            if req.startswith("notify.") and len(parts) == 2:  # a notification: topic + msgpack payload
                self.notifications.append(msgpack.unpackb(parts[1], raw=False))
                self.rep.send_string("Notification received.")
            elif req == "SUB_PORT":
                self.rep.send_string(str(self.sub_port))
            elif req == "PUB_PORT":
                self.rep.send_string(str(self.sub_port + 1))
            elif req == "t":
                self.rep.send_string(repr(self.pupil_time()))
            elif req == "v":
                self.rep.send_string("3.5.1")
            else:
                self.rep.send_string("Unknown command.")

    def wait_subscribed(self, topic: bytes = b"gaze.", timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while topic not in self.subscriptions:
            if time.monotonic() > deadline:
                raise TimeoutError(f"no subscription to {topic!r}")
            time.sleep(0.01)
        time.sleep(0.05)  # the subscription reached the XPUB; let the filter settle

    def send_multipart(self, parts: list[bytes]) -> None:
        with self._pub_lock:
            self.pub.send_multipart(parts)

    def send_gaze(self, x: float, y_bottom_left: float, confidence: float = 0.9, topic: str = "gaze.3d.01.",
                  t: float | None = None):
        local = time.monotonic()
        ts = local + self.offset_s if t is None else t
        datum = {"topic": topic, "norm_pos": [x, y_bottom_left], "confidence": confidence, "timestamp": ts,
                 "base_data": []}
        self.send_multipart([topic.encode(), msgpack.packb(datum, use_bin_type=True)])
        return ts, local, x, 1.0 - y_bottom_left, confidence

    def send_frame(self, bgr: np.ndarray, index: int, fmt: str = "bgr", t: float | None = None):
        # imported here, not at the top: keeps start-up fast
        import cv2

        local = time.monotonic()
        ts = local + self.offset_s if t is None else t
        h, w = bgr.shape[:2]
        raw = cv2.imencode(".jpg", bgr)[1].tobytes() if fmt == "jpeg" else np.ascontiguousarray(bgr).tobytes()
        datum = {"topic": "frame.world", "width": w, "height": h, "index": index, "timestamp": ts, "format": fmt}
        self.send_multipart([b"frame.world", msgpack.packb(datum, use_bin_type=True), raw])
        return ts, local

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        self.rep.close(0)
        self.pub.close(0)
        self.ctx.term()
