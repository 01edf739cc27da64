"""``gazegrasp bench [--json]``: end-to-end performance of the live system on this machine.

One run, all figures from it (ratios against references measured in the same run):
- a router, the fusion peer (``--frames stream``) and the armband and glasses peers as separate processes on
  loopback; the device peers replay a synthetic subject at 1926 Hz x 12 channels (MeganePro's real rate),
  100 Hz gaze, from one shared start instant (:mod:`peers.commands.demo_sources`), and a frame-source process
  publishes 25 Hz 1920x1080 JPEG scene frames on the glasses' frame key, stamped on the glasses' clock
  (25 frames of the recording rendered once and cycled: a real camera renders nothing, so the 2 cores are not
  spent on the synthetic renderer; the fusion peer's receive/buffer cost is the real one). This process is
  only the actuator stand-in (command subscriber) and the pinger, so its timestamps are not delayed by frame
  publishing;
- ``fusion_cpu_pct``: the fusion process's CPU time over the run / wall time, CNN work (its vision worker
  thread, one torch thread) excluded and reported apart as ``vision_cpu_pct`` (budget: <= 35 % of one core);
- ``tick_to_command_ms_p50/p99``: EMG chunk received (Zenoh callback) -> grasp command published, measured in
  the fusion peer (budget 1 / 5 ms);
- ``e2e_ms_p50/p99``: the armband's put of the EMG chunk that completes a window (when the put returned, from
  the armband's ``--release-log``) -> command received by a subscriber in this process, where the actuator
  would be (budget p99 10 ms); ``e2e_from_scheduled_put_ms_*`` start at the replay instant the chunk was due
  instead (adds the replay's own release lateness, ``armband_release_late_ms_p99``);
  ``e2e_from_window_end_ms_*`` start at the window's last sample (adds the wait for the rest of its chunk:
  ticks and 19-sample chunks are not aligned);
- ``commands_timed``: the commands the e2e figures use. Each is matched to the armband's logged put of its
  chunk by scheduled time; ``commands_outside_replay`` (a window ending before the replay's first sample) and
  ``commands_without_release`` (its chunk not in the log) are counted, never timed against another chunk (a
  positional match mis-indexed them once: "release log does not match the chunks");
- ``zenoh_rtt_ms_p50/p99``: bare Zenoh round trip of an EMG-chunk-sized payload (12 x 19 float32 + header)
  between this process and an echo peer process through the same router, at 100 Hz, during the run;
  ``e2e_over_rtt_p99`` is the ratio;
- ``offline_realtime_factor``: the same pipeline object replaying the recording offline in this process
  (vision features cached by a first pass), recording seconds per wall second (budget >= 20x).

``--duration`` (default 30 s) sets the live replay length. ``--echo`` is the echo peer's own mode.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import struct
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np

LOG = logging.getLogger(__name__)

BENCH_TASKS = (0, 3, 6)
PING, PONG = "gazegrasp/bench/ping", "gazegrasp/bench/pong"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=30.0, help="live replay length, s (default 30)")
    parser.add_argument("--cache", default=None, help="cache directory (default: the demo's)")
    parser.add_argument("--no-vision", action="store_true", help="EMG-only model (no CNN worker)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--frame-source", default=None, help=argparse.SUPPRESS)
    parser.add_argument("-e", "--connect", default=None, help=argparse.SUPPRESS)


def echo_main(endpoint: str) -> int:
    """Republish every ping as a pong until SIGINT."""
    import zenoh

    from peers.session import Shutdown, open_loopback_session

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
    from edge.keys import Keys
    from peers.session import Shutdown, open_loopback_session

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
        import zenoh

        self.jpegs, self.size, self.t_start, self.c0, self.period = jpegs, size, start, c0, 1.0 / fps
        self.pub = session.declare_publisher(keys.frame, congestion_control=zenoh.CongestionControl.BLOCK,
                                             priority=zenoh.Priority.DATA)
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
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


def _pct(v, q):
    return float(np.percentile(v, q)) if len(v) else None


def offline_factor(rec, model_path: Path, vision: bool) -> dict[str, Any]:
    """Replay the recording through the pipeline offline: a first pass fills the feature cache (and measures
    the real CNN latency), the timed second pass reuses it."""
    from edge.backbones import describe as describe_fn
    from edge.frontend import FrontEnd, FrontEndConfig
    from edge.online_evaluation import RunParams, run_recording
    from edge.online_predictor import OnlinePredictor
    from peers.model_files import load_model
    from sim_sources.backbone_weights import load_backbone

    model = load_model(model_path)
    cache: dict = {}
    describe = None
    if vision and model.visual_cues:
        backbone = load_backbone(model.backbone, num_threads=1)

        def describe(frame, xy):
            return describe_fn(frame, xy, backbone)

        run_recording(rec, OnlinePredictor(model), FrontEnd(rec.emg_fs, rec.n_channels, FrontEndConfig()),
                      describe, RunParams(), feature_cache=cache)
    run = run_recording(rec, OnlinePredictor(model), FrontEnd(rec.emg_fs, rec.n_channels, FrontEndConfig()),
                        None, RunParams(), feature_cache=cache or None)
    run10 = run_recording(rec, OnlinePredictor(model), FrontEnd(rec.emg_fs, rec.n_channels, FrontEndConfig()),
                          None, RunParams(chunk_s=0.01), feature_cache=cache or None)
    same = bool(np.array_equal(run.grasp, run10.grasp) and np.array_equal(run.visual, run10.visual))
    return {"offline_realtime_factor": run.realtime_factor, "offline_realtime_factor_10ms_pushes":
            run10.realtime_factor, "offline_same_commands_100ms_vs_10ms_pushes": same,
            "offline_recording_s": run.duration_s, "offline_fixations": len(run.fixations)}


def main(args: argparse.Namespace) -> int:
    if args.echo:
        return echo_main(args.connect)
    if args.frame_source:
        return frame_source_main(args.frame_source, args.connect)
    from peers.commands.demo import Observer, cache_root, prepare_model, prepare_subject
    from peers.commands.demo_sources import PLAN_ENV, START_ENV, ReplayPlan
    from peers.devices import match_release_log
    from peers.supervision import Peer, free_port, loopback_flags
    from sim_sources import load_recording
    from sim_sources.replay import encode_jpeg

    root = cache_root(args.cache)
    root.mkdir(parents=True, exist_ok=True)
    rec_dir = prepare_subject(root, "B001", 0, BENCH_TASKS, emg_fs=1926.0)
    model_path = prepare_model(root, rec_dir, "small", None, not args.no_vision)
    rec = load_recording(rec_dir)
    LOG.info("bench: rendering 25 full-HD frames...")
    jpegs = [encode_jpeg(rec.video.frame(int(i))) for i in np.linspace(0, len(rec.video.frame_times) - 1, 25)]
    r0 = float(rec.emg_t[0]) + 1.0
    plan = ReplayPlan(str(rec_dir), None, ((r0, min(r0 + args.duration, float(rec.emg_t[-1]))),))
    run_dir = root / "bench"
    run_dir.mkdir(exist_ok=True)
    plan_path = plan.save(run_dir / "plan.json")

    port = free_port()
    flags = loopback_flags(port)
    peers: dict[str, Peer] = {}
    out: dict[str, Any] = {}
    observer = pinger = None
    try:
        peers["router"] = Peer("router", ["router", "-l", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"],
                               run_dir)
        time.sleep(0.3)
        observer = Observer(port)
        argv = ["fusion", *flags, "--model", str(model_path), "--frames", "stream", "--json", "--quiet",
                "--latency-log", str(run_dir / "tick_to_command.npy")]
        peers["fusion"] = Peer("fusion", argv + (["--no-vision"] if args.no_vision else []), run_dir)
        peers["echo"] = Peer("echo", ["bench", "--echo", "-e", f"tcp/127.0.0.1:{port}"], run_dir)
        observer.wait_alive({"fusion"}, peers.values(), 120.0)
        start = time.monotonic() + 1.5
        env = {PLAN_ENV: str(plan_path), START_ENV: repr(start)}
        common = [*flags, "--linger", "0.5", "--json"]
        peers["armband"] = Peer("armband", ["armband", "--driver", "peers.commands.demo_sources:armband", *common,
                                            "--release-log", str(run_dir / "armband_releases.npy")], run_dir, env)
        peers["glasses"] = Peer("glasses", ["glasses", "--driver", "peers.commands.demo_sources:glasses", "--frames",
                                            "off", *common], run_dir, env)
        size = 8 + 4 * 12 * 19 + 60  # an EMG chunk's wire size (19 samples x 12 channels float32 + header)
        pinger = Pinger(observer.session, size).start()
        frames_path = save_frames(run_dir / "frames.npz", jpegs, rec.video.size, start, plan.starts[0])
        peers["frames"] = Peer("frames", ["bench", "--frame-source", str(frames_path), "-e",
                                          f"tcp/127.0.0.1:{port}"], run_dir)
        LOG.info(f"bench: live run of {plan.duration_s:.0f} s...")
        peers["armband"].proc.wait(plan.duration_s + 60)
        time.sleep(0.3)
    finally:
        if pinger is not None:
            pinger.stop()
        for name in ("frames", "glasses", "fusion", "echo"):
            if name in peers:
                peers[name].interrupt()
        codes = {name: p.stop(timeout=20.0) for name, p in peers.items()}
        if observer is not None:
            with observer.lock:
                commands = list(observer.commands)
            observer.close()
    fusion = peers["fusion"].json()
    live = [(t, c) for t, c in commands if c.source_t]
    # the armband puts a chunk when its last sample is captured; a 10 ms tick usually ends inside a chunk
    # (1926 Hz: 19.26 samples per tick, 19-sample chunks), so "put -> received" starts at the put of the chunk
    # holding the window's last sample, "capture -> received" at that sample itself
    dev = np.array([c.source_t["emg"] for _, c in live])
    t_rx = np.array([t for t, _ in live])
    r = plan.to_recording_time(dev)
    i0 = int(np.searchsorted(rec.emg_t, plan.segments[0][0]))
    chunk = max(1, int(round(0.01 * rec.emg_fs)))
    idx = np.searchsorted(rec.emg_t, np.nan_to_num(r) - 0.25 / rec.emg_fs)
    end = np.minimum(i0 + ((idx - i0) // chunk + 1) * chunk - 1, len(rec.emg_t) - 1)
    scheduled = start + (rec.emg_t[end] - plan.segments[0][0])
    # the armband's own log: when each chunk's put really returned (a replay may release a chunk late)
    # matched by scheduled time, not by chunk position: a command whose window is outside the replayed span
    # (before its first chunk, after its last) or whose chunk is not in the log is counted, never mismatched
    releases = np.load(run_dir / "armband_releases.npy").reshape(-1, 2)
    inside = (idx >= i0) & np.isfinite(r)  # a window ending before the replay's first sample has no chunk
    row = match_release_log(np.where(inside, scheduled, np.nan), releases)
    ok = row >= 0
    e2e = (t_rx[ok] - releases[row[ok], 1]) * 1e3
    e2e_scheduled = (t_rx - scheduled)[ok] * 1e3
    e2e_capture = (t_rx - (start + (dev - plan.starts[0])))[ok] * 1e3
    rtt = np.asarray(pinger.rtt) * 1e3 if pinger is not None else np.zeros(0)
    out.update({
        "fusion_cpu_pct": fusion.get("cpu_pct"), "vision_cpu_pct": fusion.get("vision_cpu_pct"),
        "tick_to_command_ms_p50": fusion.get("tick_to_command_ms_p50"),
        "tick_to_command_ms_p99": fusion.get("tick_to_command_ms_p99"),
        "e2e_ms_p50": _pct(e2e, 50), "e2e_ms_p99": _pct(e2e, 99),
        "e2e_from_scheduled_put_ms_p50": _pct(e2e_scheduled, 50),
        "e2e_from_scheduled_put_ms_p99": _pct(e2e_scheduled, 99),
        "armband_release_late_ms_p99": _pct((releases[:, 1] - releases[:, 0]) * 1e3, 99),
        "e2e_from_window_end_ms_p50": _pct(e2e_capture, 50), "e2e_from_window_end_ms_p99": _pct(e2e_capture, 99),
        "zenoh_rtt_ms_p50": _pct(rtt, 50), "zenoh_rtt_ms_p99": _pct(rtt, 99), "zenoh_rtt_bytes": size,
        "commands": len(commands), "commands_timed": int(ok.sum()),
        "commands_outside_replay": int(len(ok) - inside.sum()),
        "commands_without_release": int((inside & ~ok).sum()), "fixations": fusion.get("fixations"),
        "frames_sent": peers["frames"].json().get("sent", 0) if "frames" in peers else 0,
        "fusion_rejected": fusion.get("rejected"), "emg_fs": rec.emg_fs, "emg_channels": rec.n_channels,
        "live_s": plan.duration_s, "exit_codes": codes,
    })
    if out["e2e_ms_p99"] and out["zenoh_rtt_ms_p99"]:
        out["e2e_over_rtt_p99"] = out["e2e_ms_p99"] / out["zenoh_rtt_ms_p99"]
    if out["fusion_cpu_pct"] is not None:
        out["fusion_cpu_over_budget"] = out["fusion_cpu_pct"] / 35.0
    LOG.info("bench: offline replay through the pipeline object...")
    out.update(offline_factor(rec, model_path, not args.no_vision))
    out["load_average"] = os.getloadavg()
    if args.json:
        print(json.dumps(out), flush=True)
    else:
        for k, v in out.items():
            print(f"{k:40s} {v:.3f}" if isinstance(v, float) else f"{k:40s} {v}")
    return 0 if all(c == 0 for c in codes.values()) else 1
