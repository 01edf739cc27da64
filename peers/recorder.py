"""``gazegrasp record --out DIR``: write every stream of one user to a recording directory (format v1).

Files (exactly the v1 format ``sim_sources.storage`` reads, plus one extra log it ignores):
``emg.f32`` / ``emg_t.f64`` (from ``armband/emg``), ``gaze.f64`` (``glasses/gaze``; invalid samples are
written with NaN x, y), ``frames.bin`` + ``frames.idx`` (``glasses/frame``: only streamed frames, run the
glasses with ``--frames stream``), ``meta.json`` (subject, emg_fs, emg_channels, video kind "jpeg-log",
``clock`` and ``recorder`` fields), and ``events.log`` (every other message of the user — fixations, grasp
commands, postures, a real hand's feedback (``actuator/hand``, counted ``hand_feedback``), health — as records
``<f8 receive time, <u2 key length, <u4 payload length, key, payload>`` with the raw msgpack payload; read with
:func:`read_event_log`).

Crash safety and fsync policy: the writer thread takes what its queue holds (up to 64 messages) as one
batch and appends the batch with one ``os.write`` per file as soon as it is decoded, then pauses 2 ms after a
short batch so the next one gathers (files opened ``O_APPEND``; frame bytes are written before their index
row, EMG samples before their times; one call per file instead of one per message: in a fast soak, 3000 EMG +
3000 gaze + 3000 command messages a second, the per-message writes were a sixth of the recorder's CPU,
``benchmarks/bench_recorder.py``), so a killed recorder (SIGKILL) loses only messages still in its in-memory
queue or batch (milliseconds); the reader drops any partial tail row. Files are ``fsync``-ed
every ``--fsync-interval`` seconds (default 1.0; on a background thread, so a slow disk does not hold up
writing) and on exit, so a power loss or kernel crash loses at most the last second or so. ``meta.json`` is
replaced atomically (write, fsync, rename) when the EMG format or the video becomes known.

Times: ``--clock device`` (default) writes each stream's own device timestamps (replayed recordings come
back exactly); ``--clock local`` maps EMG and gaze/frame times to the recorder's monotonic clock through
:class:`peers.runtime.clock.ClockClient` probes of the armband and glasses (samples are held, up to
``--sync-hold`` seconds' worth, until a whole clock burst of their device succeeded: the quick first probe
that lets the fusion peer start is too rough to be written for good; mapped times are
kept strictly increasing: a backwards correction of the estimate shifts the next chunk by at most that
correction, a fraction of a millisecond on a LAN). Either way the
best-RTT probe of every burst is logged to ``clock_<device>.f64`` rows (local time, offset, rtt).

Back-pressure, not overflow: the queue between the Zenoh callbacks and the writer thread holds
``--queue`` messages (default 2000: ~20 s of EMG at 100 chunks/s, ~2.5 MB: bounded memory); when it is
full the callback waits for room (counted ``backpressure``), which slows the link to this recorder
(publishers use BLOCK congestion control) instead of dropping accepted samples; only after ``--max-block``
seconds without room (a stuck disk) is a message dropped, counted ``overflow``.

Gaps: a sequence number jump in EMG, gaze or frames (messages lost before they reached this recorder, e.g.
a dropped connection) is counted in health (``gaps``, ``missing``) and written to ``events.log`` as a record
under ``P/U/recorder/gap`` (msgpack: stream, after_seq, seq, missing, t_last, t_next in device time), so a
recording shows where it has a hole, never silently.

Rejected input (counted, visible in health and the monitor): malformed payloads, EMG whose rate or channel
count differs from the first chunk, samples not newer than the last written ones (stale/out of order, e.g.
a restarted replay).
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import queue
import sys
import threading
import time
from pathlib import Path

import msgpack
import numpy as np

from edge import wire
from peers.runtime.clock import ClockClient
from peers.runtime.health import HealthReporter, declare_presence
from peers.runtime.receiving import Received, Receiver
from peers.runtime.session import ZenohOptions, add_key_arguments, add_zenoh_arguments, keys_from_args, open_session
from peers.runtime.signals import Shutdown
from peers.runtime.stats import StreamStats
from sim_sources.atomic_files import atomic_write_bytes
from sim_sources.event_log import EVENT_HEAD, read_event_log  # noqa: F401 (the format lives there)

LOG = logging.getLogger(__name__)

_EVENT_HEAD = EVENT_HEAD


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_zenoh_arguments(parser)
    add_key_arguments(parser)
    parser.add_argument("--out", required=True, help="recording directory to create")
    parser.add_argument("--subject", default=None, help="subject id written to meta.json (default: the user)")
    parser.add_argument("--clock", choices=["device", "local"], default="device", help="timestamps to write")
    parser.add_argument("--fsync-interval", type=float, default=1.0, help="seconds between fsyncs (default 1)")
    parser.add_argument("--sync-hold", type=float, default=10.0, help="--clock local: max seconds held")
    parser.add_argument("--clock-interval", type=float, default=2.0, help="seconds between clock probe bursts")
    parser.add_argument("--duration", type=float, default=None, help="stop after this many seconds")
    parser.add_argument("--queue", type=int, default=2000, help="messages queued for the writer (default 2000)")
    parser.add_argument("--max-block", type=float, default=5.0,
                        help="seconds a full queue holds up the link before a message is dropped (default 5)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on exit")


class RecordingWriter:
    """Append-only writer of the v1 directory format. Not thread-safe: one writer thread calls it."""

    def __init__(self, directory: str | os.PathLike, subject: str, fsync_interval: float = 1.0,
                 meta_extra: dict | None = None) -> None:
        self.dir = Path(directory)
        if (self.dir / "meta.json").exists():
            raise FileExistsError(f"{self.dir}: already holds a recording (meta.json); choose a new --out")
        self.dir.mkdir(parents=True, exist_ok=True)
        self.subject = subject
        self.fsync_interval = fsync_interval
        self.meta_extra = dict(meta_extra or {})
        self._fds: dict[str, int] = {}
        self._batch: dict[str, list[bytes]] | None = None  # file -> data of the open batch, in write order
        self.emg_fs: float | None = None
        self.emg_channels: int | None = None
        self.video: dict | None = None
        self.last_emg_t = -np.inf
        self.last_gaze_t = -np.inf
        self.last_frame_t = -np.inf
        self.frame_offset = 0
        self.counts = {"emg_samples": 0, "gaze_samples": 0, "frames": 0, "events": 0, "hand_feedback": 0}
        self._last_sync = time.monotonic()
        self._syncer: threading.Thread | None = None
        for name in ("emg.f32", "emg_t.f64", "gaze.f64"):
            self._fd(name)
        self._write_meta()

    def _fd(self, name: str) -> int:
        fd = self._fds.get(name)
        if fd is None:
            fd = self._fds[name] = os.open(self.dir / name, os.O_WRONLY | os.O_CREAT | os.O_APPEND, 0o644)
        return fd

    def _write(self, name: str, data: bytes) -> None:
        if self._batch is not None:
            self._batch.setdefault(name, []).append(data)
            return
        self._write_now(name, data)

    def _write_now(self, name: str, data: bytes) -> None:
        view = memoryview(data)
        fd = self._fd(name)
        while view:  # os.write may write less than asked
            view = view[os.write(fd, view):]

    def begin_batch(self) -> None:
        """Collect the following appends in memory until :meth:`flush` (one ``os.write`` per file then)."""
        self.flush()
        self._batch = {}

    def flush(self) -> None:
        """Write the open batch, files in the order they were first written to in it (frame bytes before their
        index row, EMG samples before their times), and end it."""
        batch, self._batch = self._batch, None
        for name, parts in (batch or {}).items():
            self._write_now(name, parts[0] if len(parts) == 1 else b"".join(parts))

    def _write_meta(self) -> None:
        meta = {**self.meta_extra, "format": "gazegrasp-recording", "version": 1, "subject": self.subject,
                "emg_fs": self.emg_fs or 0.0, "emg_channels": self.emg_channels or 0, "video": self.video}
        atomic_write_bytes(self.dir / "meta.json", json.dumps(meta, indent=1).encode())

    def append_emg(self, t: np.ndarray, samples: np.ndarray, fs: float) -> str | None:
        """Append EMG rows (times (n,) s, samples (n, C) V). Returns a rejection reason or None."""
        if self.emg_fs is None:
            self.emg_fs, self.emg_channels = float(fs), int(samples.shape[1])
            self._write_meta()
        elif fs != self.emg_fs or samples.shape[1] != self.emg_channels:
            return (f"emg format changed: {fs} Hz x {samples.shape[1]} ch, "
                    f"recording is {self.emg_fs} Hz x {self.emg_channels} ch")
        keep = t > self.last_emg_t
        if not keep.any():
            return "stale: emg not newer than the last written sample"
        t, samples = t[keep], samples[keep]
        self._write("emg.f32", np.ascontiguousarray(samples, "<f4").tobytes())
        self._write("emg_t.f64", np.ascontiguousarray(t, "<f8").tobytes())
        self.last_emg_t = float(t[-1])
        self.counts["emg_samples"] += len(t)
        return None if keep.all() else "partly stale emg chunk (older samples dropped)"

    def append_gaze(self, t: np.ndarray, xy: np.ndarray, valid: np.ndarray) -> str | None:
        keep = t > self.last_gaze_t
        if not keep.any():
            return "stale: gaze not newer than the last written sample"
        rows = np.empty((int(keep.sum()), 4), "<f8")
        rows[:, 0] = t[keep]
        rows[:, 1:3] = xy[keep]
        rows[:, 3] = valid[keep]
        rows[rows[:, 3] == 0, 1:3] = np.nan
        self._write("gaze.f64", rows.tobytes())
        self.last_gaze_t = float(rows[-1, 0])
        self.counts["gaze_samples"] += len(rows)
        return None

    def append_frame(self, t: float, jpeg: bytes, width: int, height: int, fps_hint: float = 25.0) -> str | None:
        if t <= self.last_frame_t:
            return "stale: frame not newer than the last written frame"
        if self.video is None:
            self._fd("frames.bin")
            self._fd("frames.idx")
            self.video = {"kind": "jpeg-log", "fps": fps_hint, "size": [int(width), int(height)]}
            self._write_meta()
        elif [width, height] != self.video["size"]:
            return f"frame size changed to {width}x{height}, recording is {self.video['size']}"
        self._write("frames.bin", jpeg)  # bytes before the index row that points at them
        self._write("frames.idx", np.array([t, self.frame_offset, len(jpeg)], "<f8").tobytes())
        self.frame_offset += len(jpeg)
        self.last_frame_t = t
        self.counts["frames"] += 1
        return None

    def append_event(self, t_local: float, key: str, payload: bytes) -> None:
        k = key.encode()
        self._write("events.log", _EVENT_HEAD.pack(t_local, len(k), len(payload)) + k + payload)
        self.counts["events"] += 1

    def append_clock(self, device: str, row: tuple[float, float, float]) -> None:
        self._write(f"clock_{device}.f64", np.asarray(row, "<f8").tobytes())

    def maybe_fsync(self, force: bool = False) -> None:
        """fsync every file every ``fsync_interval`` s on a background thread (a slow disk then never holds up
        the writer, whose queue would fill); ``force``: now, here, after any background one finished."""
        self.flush()
        if force:
            if self._syncer is not None:
                self._syncer.join()
            self._fsync(list(self._fds.values()))
            self._last_sync = time.monotonic()
        elif time.monotonic() - self._last_sync >= self.fsync_interval and not (
                self._syncer is not None and self._syncer.is_alive()):
            self._last_sync = time.monotonic()
            self._syncer = threading.Thread(target=self._fsync, args=(list(self._fds.values()),),
                                            name="recorder-fsync", daemon=True)
            self._syncer.start()

    @staticmethod
    def _fsync(fds: list[int]) -> None:
        for fd in fds:
            os.fsync(fd)

    def close(self) -> None:
        self.flush()
        if self.video is not None and self.counts["frames"] > 1:
            idx = np.fromfile(self.dir / "frames.idx", "<f8").reshape(-1, 3)
            self.video["fps"] = float(1.0 / np.median(np.diff(idx[:, 0])))
            self._write_meta()
        self.maybe_fsync(force=True)
        for fd in self._fds.values():
            os.close(fd)
        self._fds.clear()


class Recorder:
    """Subscribes to every key of the user; the Zenoh callback stamps and queues the raw bytes, the writer
    thread decodes and counts them (:class:`peers.runtime.receiving.Receiver`) and writes them."""

    def __init__(self, session, keys, writer: RecordingWriter, stats: StreamStats, clock: str = "device",
                 sync_hold_s: float = 10.0, clock_interval_s: float = 2.0, queue_size: int = 2000,
                 max_block_s: float = 5.0, batch: int = 64, batch_wait_s: float = 0.002) -> None:
        self.session, self.keys, self.writer, self.stats = session, keys, writer, stats
        self.batch = max(1, int(batch))  # messages written per batch at most (1: one write per message)
        self.batch_wait_s = batch_wait_s  # pause after a short batch (s)
        self.clock_interval_s = clock_interval_s
        self.clock, self.sync_hold_s = clock, sync_hold_s
        self.max_block_s = max_block_s
        self._queue: queue.Queue = queue.Queue(maxsize=max(1, queue_size))
        self._last_seq: dict[str, tuple[int, float]] = {}  # stream -> (seq, last sample time) of the last message
        self._stop = threading.Event()
        self._held: dict[str, list] = {"armband": [], "glasses": []}
        self.clients: dict[str, ClockClient] = {}
        self._logged_bursts: dict[str, int] = {}
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._sub = None
        self._streams = {keys.emg: ("emg", wire.decode_emg), keys.gaze: ("gaze", wire.decode_gaze),
                         keys.frame: ("frame", wire.decode_frame)}
        self.receiver = Receiver(stats, self._on_message, route=self._streams.get)

    def start(self) -> Recorder:
        for device in ("armband", "glasses"):
            self.clients[device] = ClockClient(self.session, self.keys.clock(device), stats=self.stats,
                                               interval_s=self.clock_interval_s, stream=f"clock.{device}").start()
            self._logged_bursts[device] = 0
        self._thread.start()
        self._sub = self.session.declare_subscriber(self.keys.all, self._on_sample)
        return self

    def _on_sample(self, sample) -> None:
        item = (time.monotonic(), str(sample.key_expr), sample.payload.to_bytes())
        try:
            self._queue.put_nowait(item)
            return
        except queue.Full:
            self.stats.count("backpressure")
        deadline = time.monotonic() + self.max_block_s
        while not self._stop.is_set():  # hold up this link (back-pressure) until the writer makes room
            try:
                self._queue.put(item, timeout=min(0.1, max(0.0, deadline - time.monotonic())))
                return
            except queue.Full:
                if time.monotonic() >= deadline:
                    break
        self.stats.count("overflow")

    def _run(self) -> None:
        while not self._stop.is_set() or not self._queue.empty():
            try:
                item = self._queue.get(timeout=0.1)
            except queue.Empty:
                item = None
            if item is not None:  # this message and what else is queued (bounded): one write per file
                self.writer.begin_batch()
                n = 1
                try:
                    self._handle(*item)
                    for n in range(1, self.batch):  # noqa: B007 - n: the batch size after the loop
                        try:
                            item = self._queue.get_nowait()
                        except queue.Empty:
                            break
                        self._handle(*item)
                    else:
                        n = self.batch
                finally:
                    self.writer.flush()
                if n < self.batch and self.batch_wait_s > 0 and not self._stop.is_set():
                    # let the next messages gather: the callbacks then put into a queue nobody waits on (no
                    # thread wake-up per message) and the next batch is written with one call per file
                    time.sleep(self.batch_wait_s)
            self._log_clocks()
            self._flush_held()
            self.writer.maybe_fsync()

    def _handle(self, t_rx: float, key: str, payload: bytes) -> None:
        if key in self._streams:
            self.receiver.receive(key, payload, t_rx)
            return
        try:
            self.keys.parse(key)
        except ValueError:
            return
        self.writer.append_event(t_rx, key, payload)
        if key == self.keys.hand:
            self.writer.counts["hand_feedback"] += 1

    def _on_message(self, rx: Received) -> None:
        """A decoded EMG, gaze or frame message (writer thread): gap record, then written or held for its clock."""
        msg, stream = rx.msg, rx.stream
        device = "armband" if stream == "emg" else "glasses"
        self._note_gap(stream, msg, rx.t)
        if self.clock == "local":
            self._held[device].append(msg)
            self._trim_held(device)
        else:
            self._write(msg, None)

    def _note_gap(self, stream: str, msg, t_rx: float) -> None:
        """A sequence jump (messages lost upstream) becomes a ``recorder/gap`` record in events.log."""
        last = self._last_seq.get(stream)
        t_first, t_last = _msg_time(msg), _msg_last_time(msg)
        self._last_seq[stream] = (msg.seq, t_last)
        if last is not None and msg.seq > last[0] + 1:
            gap = {"stream": stream, "after_seq": last[0], "seq": msg.seq, "missing": msg.seq - last[0] - 1,
                   "t_last": last[1], "t_next": t_first}
            self.writer.append_event(t_rx, f"{self.keys.base}/recorder/gap", msgpack.packb(gap))

    def _trim_held(self, device: str) -> None:
        held = self._held[device]
        while held and _msg_time(held[-1]) - _msg_time(held[0]) > self.sync_hold_s:
            held.pop(0)
            self.stats.count(f"unsynced_dropped.{device}")

    def _flush_held(self) -> None:
        for device, held in self._held.items():
            client = self.clients.get(device)
            if held and client is not None and client.settled:
                for msg in held:
                    self._write(msg, client)
                held.clear()

    def _write(self, msg, client: ClockClient | None) -> None:
        w = self.writer

        def m(t, last):
            t = np.atleast_1d(np.asarray(t, np.float64))
            if client is None:
                return t
            t = np.atleast_1d(np.asarray(client.to_local(t), np.float64))
            # a backwards correction of the clock estimate must not make samples look stale: shift by it
            return t + (last - t[0] + 1e-6) if t[0] <= last else t

        if isinstance(msg, wire.EmgChunk):
            reason = w.append_emg(m(msg.times(), w.last_emg_t), msg.samples, msg.fs)
            stream = "emg"
        elif isinstance(msg, wire.GazeSamples):
            reason = w.append_gaze(m(msg.t, w.last_gaze_t), msg.xy, msg.valid)
            stream = "gaze"
        else:
            reason = w.append_frame(float(m(msg.t, w.last_frame_t)[0]), msg.jpeg, msg.width, msg.height)
            stream = "frame"
        if reason is not None:
            self.stats.rejected(stream, reason, "stale" if "stale" in reason else "format_changed")

    def _log_clocks(self) -> None:
        for device, client in self.clients.items():
            with client.lock:
                n = client.sync.n_bursts_
                if n > self._logged_bursts[device] and client.sync.ready:
                    self._logged_bursts[device] = n
                    row = client.sync.last_point
                else:
                    row = None
            if row is not None:
                self.writer.append_clock(device, row)

    def stop(self) -> None:
        if self._sub is not None:
            self._sub.undeclare()
        for client in self.clients.values():
            client.stop()
        self._stop.set()
        self._thread.join(timeout=10.0)
        self._flush_held()
        self.writer.close()


def _msg_time(msg) -> float:
    return float(msg.t0 if isinstance(msg, wire.EmgChunk) else (msg.t[0] if isinstance(msg, wire.GazeSamples)
                                                                  else msg.t))


def _msg_last_time(msg) -> float:
    if isinstance(msg, wire.EmgChunk):
        return float(msg.t0 + (msg.n_samples - 1) / msg.fs)
    return float(msg.t[-1] if isinstance(msg, wire.GazeSamples) else msg.t)


def main(args: argparse.Namespace) -> int:
    keys = keys_from_args(args)
    try:
        writer = RecordingWriter(args.out, args.subject or keys.user, args.fsync_interval,
                                 {"recorder": "gazegrasp record", "clock": args.clock, "user": keys.user,
                                  "prefix": keys.prefix})
    except FileExistsError as exc:
        print(f"gazegrasp record: {exc}", file=sys.stderr)
        return 2
    stats = StreamStats()
    with Shutdown() as shutdown, open_session(ZenohOptions.from_args(args)) as session:
        health = HealthReporter(session, keys, "recorder", stats).start()
        recorder = Recorder(session, keys, writer, stats, args.clock, args.sync_hold, args.clock_interval,
                            args.queue, args.max_block).start()
        token = declare_presence(session, keys, "recorder")  # present = subscribed and writing
        LOG.info(f"recording {keys.all} to {args.out}")
        try:
            shutdown.wait(args.duration)
        finally:
            recorder.stop()
            health.publish()
            health.stop()
            token.undeclare()
    counters, _ = stats.health_fields()
    summary = {"out": str(args.out), **writer.counts, **counters}
    print(json.dumps(summary) if args.json else f"recorder: {json.dumps(summary)}",
          file=sys.stdout if args.json else sys.stderr, flush=True)
    return 0
