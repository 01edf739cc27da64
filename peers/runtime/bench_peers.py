"""The helper processes of ``gazegrasp bench`` (its hidden ``--echo`` and ``--frame-source`` modes) and their
counterparts in the bench's own process.

- :func:`echo_main` / :class:`Pinger`: bare Zenoh round trips (ping -> echo process -> pong) through the router;
- :func:`save_frames` / :func:`frame_source_main` / :class:`FramePublisher`: 25 Hz full-HD JPEG scene frames on
  the glasses' frame key, stamped on the glasses' (replay) clock, from a process of their own.
"""

from __future__ import annotations

import json
import struct
import threading
import time
from pathlib import Path

import numpy as np

PING, PONG = "gazegrasp/bench/ping", "gazegrasp/bench/pong"


def echo_main(endpoint: str) -> int:
    """Republish every ping as a pong until SIGINT."""
    # imported here, not at the top: keeps start-up fast
    import zenoh

    from peers.runtime.session import open_loopback_session
    from peers.runtime.signals import Shutdown

    port = int(endpoint.rsplit(":", 1)[1])
    with Shutdown() as shutdown, open_loopback_session(port) as session:
        pub = session.declare_publisher(PONG, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        sub = session.declare_subscriber(PING, lambda s: pub.put(s.payload.to_bytes()))
        session.liveliness().declare_token("gazegrasp/bench/echo")
        shutdown.wait()
        sub.undeclare()
    return 0


class Pinger:
    """Paced ping-pong with the echo peer; round-trip times in seconds."""

    def __init__(self, session, size: int, rate_hz: float = 100.0) -> None:
        # imported here, not at the top: keeps start-up fast
        import zenoh

        self.size, self.period = size, 1.0 / rate_hz
        self.sent: dict[int, float] = {}
        self.rtt: list[float] = []
        self.lock = threading.Lock()
        self.pub = session.declare_publisher(PING, express=True, congestion_control=zenoh.CongestionControl.BLOCK)
        self.sub = session.declare_subscriber(PONG, self._on_pong)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _on_pong(self, sample) -> None:
        t = time.monotonic()
        seq = struct.unpack_from("<q", sample.payload.to_bytes())[0]
        with self.lock:
            t0 = self.sent.pop(seq, None)
            if t0 is not None:
                self.rtt.append(t - t0)

    def _run(self) -> None:
        pad = bytes(self.size - 8)
        seq, t_next = 0, time.monotonic()
        while not self._stop.is_set():
            with self.lock:
                self.sent[seq] = time.monotonic()
            self.pub.put(struct.pack("<q", seq) + pad)
            seq += 1
            t_next += self.period
            self._stop.wait(max(0.0, t_next - time.monotonic()))

    def start(self) -> Pinger:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.sub.undeclare()
        self.pub.undeclare()


def save_frames(path: Path, jpegs: list[bytes], size: tuple[int, int], start: float, c0: float) -> Path:
    """The frame source's input: JPEGs (concatenated, with offsets), frame size, start instant, first stamp."""
    offsets = np.cumsum([0] + [len(j) for j in jpegs])
    np.savez(path, data=np.frombuffer(b"".join(jpegs), np.uint8), offsets=offsets, size=np.asarray(size),
             times=np.asarray([start, c0]))
    return path


def frame_source_main(path: str, endpoint: str) -> int:
    """Publish the saved frames at 25 Hz until SIGINT; print {"sent": n}."""
    # imported here, not at the top: keeps start-up fast
    from edge.keys import Keys
    from peers.runtime.session import open_loopback_session
    from peers.runtime.signals import Shutdown

    z = np.load(path)
    data, off = z["data"].tobytes(), z["offsets"]
    jpegs = [data[a:b] for a, b in zip(off[:-1], off[1:], strict=True)]
    start, c0 = (float(v) for v in z["times"])
    port = int(endpoint.rsplit(":", 1)[1])
    with Shutdown() as shutdown, open_loopback_session(port) as session:
        frames = FramePublisher(session, Keys(), jpegs, tuple(int(v) for v in z["size"]), start, c0).start()
        shutdown.wait()
        frames.stop()
    print(json.dumps({"sent": frames.sent}), flush=True)
    return 0


class FramePublisher:
    """25 Hz full-HD JPEG frames on the glasses' frame key, stamped on the glasses' (replay) clock."""

    def __init__(self, session, keys, jpegs: list[bytes], size: tuple[int, int], start: float, c0: float,
                 fps: float = 25.0) -> None:
        # imported here, not at the top: keeps start-up fast
        import zenoh

        self.jpegs, self.size, self.t_start, self.c0, self.period = jpegs, size, start, c0, 1.0 / fps
        self.pub = session.declare_publisher(keys.frame, congestion_control=zenoh.CongestionControl.BLOCK,
                                             priority=zenoh.Priority.DATA)
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        # imported here, not at the top: keeps start-up fast
        from edge import wire

        k = 0
        while not self._stop.is_set():
            t_cap = self.t_start + k * self.period
            wait = t_cap - time.monotonic()
            if wait > 0:
                self._stop.wait(wait)
                continue
            msg = wire.SceneFrame(k, self.c0 + k * self.period, self.size[0], self.size[1],
                                  self.jpegs[k % len(self.jpegs)])
            self.pub.put(wire.encode_frame(msg))
            self.sent += 1
            k += 1

    def start(self) -> FramePublisher:
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(2.0)
        self.pub.undeclare()
