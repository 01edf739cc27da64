"""``gazegrasp glasses``: the gaze glasses peer (gaze, scene frames, frame queries).

- ``P/U/glasses/gaze``: :class:`edge.wire.GazeSamples` (express, DATA_HIGH).
- ``P/U/glasses/frame``: :class:`edge.wire.SceneFrame` JPEG, only with ``--frames stream`` (BLOCK congestion
  control so large fragmented frames are never dropped; DATA priority, below gaze). Frames are encoded on
  ``--frame-workers`` threads and published in order from another, so gaze is never delayed by JPEG
  encoding; if more than ``--frame-backlog`` frames wait, new frames are skipped and counted
  (``skipped.frame``).
- ``P/U/glasses/frame_query``: queryable (``--frames stream|query``) answering :class:`edge.wire.FrameQuery`
  (device time ``t``, mode ``nearest`` or ``before``) with the matching frame from a bounded ring buffer of
  the last ``--ring`` captured frames (default 64, ~2.6 s at 25 Hz). A frame is JPEG-encoded only when first
  streamed or queried. No frame in the buffer (or none at/before ``t``) -> an error reply with the reason.
- ``--frames off``: neither. Clock probes, presence and health as every device peer.

Client helper: :func:`fetch_frame` (session, ``Keys.frame_query``, t, mode) -> SceneFrame.

Example: ``gazegrasp glasses -e tcp/192.168.1.10:7447 --data data/synth --subject S001 --frames query``
"""

from __future__ import annotations

import argparse
import bisect
import logging
import queue
import threading
from collections import deque

import zenoh

from edge import wire
from peers.runtime.arguments import positive_int
from peers.runtime.devices import (
    DeviceOptions,
    add_source_arguments,
    load_driver,
    load_replay_recording,
    print_driver_list_if_asked,
    replay_params,
    run_device,
)
from sim_sources.replay import Frame, ReplayGlasses

LOG = logging.getLogger(__name__)


def _size(text: str) -> tuple[int, int]:
    w, sep, h = text.lower().partition("x")
    if not sep:
        raise argparse.ArgumentTypeError(f"size must be WIDTHxHEIGHT, got {text!r}")
    return int(w), int(h)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_source_arguments(parser)
    parser.add_argument("--gaze-per-message", type=positive_int, default=1, metavar="N",
                        help="replay: gaze samples per message (default 1: 100 messages/s at 100 Hz)")
    parser.add_argument("--frames", choices=["stream", "query", "off"], default="query",
                        help="stream every frame, serve frames on query only (default), or no frames")
    parser.add_argument("--ring", type=int, default=64, help="frames kept for queries (default 64)")
    parser.add_argument("--frame-size", type=_size, default=None, metavar="WxH", help="frame size on the wire")
    parser.add_argument("--jpeg-quality", type=int, default=85, help="JPEG quality of the frames, 1-100 (default 85)")
    parser.add_argument("--frame-backlog", type=int, default=25,
                        help="max frames queued for streaming (default 25: 1 s at 25 Hz)")
    parser.add_argument("--frame-workers", type=int, default=2, help="threads encoding streamed frames")


class FrameRing:
    """Bounded, thread-safe buffer of recent frames, looked up by device time."""

    def __init__(self, capacity: int) -> None:
        self._frames: deque[Frame] = deque(maxlen=max(1, capacity))
        self._lock = threading.Lock()

    def add(self, frame: Frame) -> None:
        with self._lock:
            self._frames.append(frame)

    def __len__(self) -> int:
        return len(self._frames)

    def find(self, t: float, mode: str = "nearest") -> Frame:
        with self._lock:
            frames = list(self._frames)
        if not frames:
            raise LookupError("no frame in the buffer yet")
        times = [f.t for f in frames]
        i = bisect.bisect_right(times, t)  # frames[:i] are at or before t
        if mode == "before":
            if i == 0:
                raise LookupError(f"no buffered frame at or before t={t:.6f} (oldest {times[0]:.6f})")
            return frames[i - 1]
        candidates = [j for j in (i - 1, i) if 0 <= j < len(frames)]
        return frames[min(candidates, key=lambda j: abs(times[j] - t))]


class FrameServer:
    """Answers frame queries from the ring on a worker thread (encoding never runs in a Zenoh thread)."""

    def __init__(self, session: zenoh.Session, key: str, ring: FrameRing, stats) -> None:
        self.key, self.ring, self.stats = key, ring, stats
        self._queue: queue.Queue = queue.Queue(maxsize=64)
        self._stop = threading.Event()
        self._queryable = session.declare_queryable(key, self._on_query)
        self._thread = threading.Thread(target=self._run, name="frame-queries", daemon=True)
        self._thread.start()

    def _on_query(self, query: zenoh.Query) -> None:
        try:
            self._queue.put_nowait(query)
        except queue.Full:
            self.stats.rejected("frame_query", "query backlog full")
            with query:
                query.reply_err(b"busy: query backlog full")

    def _run(self) -> None:
        while not self._stop.is_set():
            try:
                query = self._queue.get(timeout=0.05)
            except queue.Empty:
                continue
            with query:  # a Query is finalized (the querier's get completes) only when released
                self._answer(query)
            del query

    def _answer(self, query: zenoh.Query) -> None:
        try:
            payload = query.payload.to_bytes() if query.payload is not None else b""
            request = wire.decode_frame_query(payload)
        except wire.WireError as exc:
            self.stats.rejected("frame_query", str(exc))
            query.reply_err(str(exc).encode())
            return
        try:
            frame = self.ring.find(request.t, request.mode)
            reply = wire.encode_frame(frame.message())
        except Exception as exc:
            self.stats.count("unanswered.frame_query")
            query.reply_err(str(exc).encode())
            return
        query.reply(self.key, reply)
        self.stats.sent("frame_query", len(reply))

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self._queryable.undeclare()
        while not self._queue.empty():  # answer what is left so queriers do not wait for their timeout
            with self._queue.get_nowait() as query:
                query.reply_err(b"glasses shutting down")


class FrameStreamer:
    """Encodes frames on ``workers`` threads and publishes them in capture order from one thread.

    OpenCV releases the GIL, so rendering/encoding of consecutive frames overlaps on several cores. More
    than ``backlog`` frames waiting -> the new frame is skipped and counted (``skipped.frame``).
    """

    def __init__(self, publisher: zenoh.Publisher, stats, backlog: int, workers: int = 2) -> None:
        # imported here, not at the top: keeps start-up fast
        from concurrent.futures import ThreadPoolExecutor

        self.publisher, self.stats = publisher, stats
        self._pool = ThreadPoolExecutor(max_workers=max(1, workers), thread_name_prefix="frame-encode")
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, backlog))
        self._thread = threading.Thread(target=self._run, name="frame-stream", daemon=True)
        self._thread.start()

    def submit(self, frame: Frame) -> None:
        if self._queue.full():
            self.stats.count("skipped.frame")
            return
        self._queue.put_nowait(self._pool.submit(lambda: wire.encode_frame(frame.message())))

    def _run(self) -> None:
        while True:
            future = self._queue.get()
            if future is None:
                return
            try:
                payload = future.result()
                self.publisher.put(payload)
                self.stats.sent("frame", len(payload))
            except Exception as exc:
                self.stats.count("failed.frame")
                LOG.warning(f"frame publish failed: {exc!r}")

    def close(self) -> None:
        self._queue.put(None)
        self._thread.join(timeout=10.0)
        self._pool.shutdown(wait=True, cancel_futures=True)


def fetch_frame(session: zenoh.Session, key: str, t: float, mode: str = "nearest",
                timeout_s: float = 1.0) -> wire.SceneFrame:
    """Client side of the frame query (for the fusion peer): the glasses' frame for device time ``t``.

    Raises ``LookupError`` with the glasses' reason (no such frame, timeout) and ``wire.WireError`` for an
    invalid reply. ``key`` is ``Keys.frame_query``. Blocking: call it off the tick path.
    """
    replies = session.get(key, payload=wire.encode_frame_query(wire.FrameQuery(t, mode)), timeout=timeout_s)
    errors = []
    for reply in replies:
        if reply.ok is not None:
            return wire.decode_frame(reply.ok.payload.to_bytes())
        errors.append(reply.err.payload.to_bytes().decode(errors="replace"))
    raise LookupError(f"frame query t={t}: " + ("; ".join(errors) or "no glasses answered"))


def make_driver(args: argparse.Namespace):
    params = replay_params(args, frames=args.frames != "off", frame_size=args.frame_size,
                           jpeg_quality=args.jpeg_quality, gaze_per_message=args.gaze_per_message)
    if args.driver:
        return load_driver("glasses", args, replay=params)
    driver = ReplayGlasses(load_replay_recording(args), params)
    driver.prefetch_first_frame()  # while the session opens
    return driver


def main(args: argparse.Namespace) -> int:
    if print_driver_list_if_asked("glasses", args):
        return 0
    driver = make_driver(args)
    ring = FrameRing(args.ring)
    state: dict = {}

    def setup(session, keys, stats, shutdown):
        state["stats"] = stats
        state["gaze"] = gaze = session.declare_publisher(keys.gaze, congestion_control=zenoh.CongestionControl.BLOCK,
                                                         priority=zenoh.Priority.DATA_HIGH, express=True)
        closers = [gaze.undeclare]
        state["streamer"] = state["server"] = None
        if args.frames == "stream":
            frame_pub = session.declare_publisher(keys.frame, congestion_control=zenoh.CongestionControl.BLOCK,
                                                  priority=zenoh.Priority.DATA)
            state["streamer"] = FrameStreamer(frame_pub, stats, args.frame_backlog, args.frame_workers)
            closers = [state["streamer"].close, frame_pub.undeclare] + closers
        if args.frames != "off":
            state["server"] = FrameServer(session, keys.frame_query, ring, stats)
            closers = [state["server"].close] + closers

        def close():
            for closer in closers:
                closer()
        return gaze, close

    def handle(item) -> None:
        stats = state["stats"]
        if isinstance(item, wire.GazeSamples):
            payload = wire.encode_gaze(item)
            state["gaze"].put(payload)
            stats.sent("gaze", len(payload), len(item.t))
        elif isinstance(item, Frame):
            ring.add(item)
            stats.count("captured.frame")
            if state["streamer"] is not None:
                state["streamer"].submit(item)

    return run_device(DeviceOptions.from_args(args), "glasses", driver, setup, handle)
