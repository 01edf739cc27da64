"""``gazegrasp bench [--json]``: end-to-end performance of the live system on this machine.

One run, all figures from it (ratios against references measured in the same run):
- a router, the fusion peer (``--frames stream``) and the armband and glasses peers as separate processes on
  loopback; the device peers replay a synthetic subject at 1926 Hz x 12 channels (MeganePro's real rate),
  100 Hz gaze, from one shared start instant (:mod:`sim_sources.replay_plan`), and a frame-source process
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
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from edge.json_values import percentile_or_none
from peers.runtime.bench_peers import Pinger, echo_main, frame_source_main, save_frames

LOG = logging.getLogger(__name__)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--duration", type=float, default=30.0, help="live replay length, s (default 30)")
    parser.add_argument("--cache", default=None, help="cache directory (default: the demo's)")
    parser.add_argument("--no-vision", action="store_true", help="EMG-only model (no CNN worker)")
    parser.add_argument("--json", action="store_true", help="print the figures as one JSON object")
    parser.add_argument("--echo", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--frame-source", default=None, help=argparse.SUPPRESS)
    parser.add_argument("-e", "--connect", default=None, help=argparse.SUPPRESS)



def offline_factor(rec, model_path: Path, vision: bool) -> dict[str, Any]:
    """Replay the recording through the pipeline offline: a first pass fills the feature cache (and measures
    the real CNN latency), the timed second pass reuses it."""
    # imported here, not at the top: keeps start-up fast
    from edge.backbones import describe as describe_fn
    from edge.frontend import FrontEnd, FrontEndParams
    from edge.online_evaluation import RunParams, run_recording
    from edge.online_predictor import OnlinePredictor
    from peers.runtime.model_files import load_model
    from sim_sources.backbone_weights import load_backbone

    model = load_model(model_path)
    cache: dict = {}
    describe = None
    if vision and model.visual_cues:
        backbone = load_backbone(model.backbone, num_threads=1)

        def describe(frame, xy):
            return describe_fn(frame, xy, backbone)

        run_recording(rec, OnlinePredictor(model), FrontEnd(rec.emg_fs, rec.n_channels, FrontEndParams()),
                      describe, RunParams(), feature_cache=cache)
    run = run_recording(rec, OnlinePredictor(model), FrontEnd(rec.emg_fs, rec.n_channels, FrontEndParams()),
                        None, RunParams(), feature_cache=cache or None)
    run10 = run_recording(rec, OnlinePredictor(model), FrontEnd(rec.emg_fs, rec.n_channels, FrontEndParams()),
                          None, RunParams(chunk_s=0.01), feature_cache=cache or None)
    same = bool(np.array_equal(run.grasp, run10.grasp) and np.array_equal(run.visual, run10.visual))
    return {"offline_realtime_factor": run.realtime_factor, "offline_realtime_factor_10ms_pushes":
            run10.realtime_factor, "offline_same_commands_100ms_vs_10ms_pushes": same,
            "offline_recording_s": run.duration_s, "offline_fixations": len(run.fixations)}


@dataclass(frozen=True)
class _Setup:
    """What the live run replays: the subject, its model, the frames cycled, the plan and the run folder."""

    rec: Any
    model_path: Path
    jpegs: list
    plan: Any
    plan_path: Path
    run_dir: Path


@dataclass
class _Live:
    """What the live run left: the commands received (time, command), the peers, exit codes and timings."""

    commands: list
    peers: dict
    codes: dict
    start: float
    rtt_ms: np.ndarray
    size: int


def main(args: argparse.Namespace) -> int:
    if args.echo:
        return echo_main(args.connect)
    if args.frame_source:
        return frame_source_main(args.frame_source, args.connect)
    setup = _prepare(args)
    live = _live_run(setup, args)
    out = _latency_figures(setup, live)
    LOG.info("bench: offline replay through the pipeline object...")
    out.update(offline_factor(setup.rec, setup.model_path, not args.no_vision))
    out["load_average"] = os.getloadavg()
    if args.json:
        print(json.dumps(out), flush=True)
    else:
        for k, v in out.items():
            print(f"{k:40s} {v:.3f}" if isinstance(v, float) else f"{k:40s} {v}")
    return 0 if all(c == 0 for c in live.codes.values()) else 1


def _prepare(args: argparse.Namespace) -> _Setup:
    """The bench subject and model (cached), 25 rendered frames, the replay plan."""
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.demo_subject import BENCH_TASKS, cache_root, prepare_model, prepare_subject
    from sim_sources import load_recording
    from sim_sources.replay import encode_jpeg
    from sim_sources.replay_plan import ReplayPlan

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
    return _Setup(rec, model_path, jpegs, plan, plan.save(run_dir / "plan.json"), run_dir)


def _live_run(setup: _Setup, args: argparse.Namespace) -> _Live:
    """Router, fusion, echo, armband and glasses replay and the frame source on loopback; the pinger beside."""
    from peers.runtime.fleet import LoopbackFleet  # imported here, not at the top: keeps start-up fast

    rec, plan, run_dir = setup.rec, setup.plan, setup.run_dir
    pinger = None
    size = 8 + 4 * 12 * 19 + 60  # an EMG chunk's wire size (19 samples x 12 channels float32 + header)
    with LoopbackFleet(run_dir) as fleet:
        peers, observer, flags = fleet.peers, fleet.observer, fleet.flags
        try:
            argv = ["fusion", *flags, "--model", str(setup.model_path), "--frames", "stream", "--json", "--quiet",
                    "--latency-log", str(run_dir / "tick_to_command.npy")]
            fleet.start("fusion", argv + (["--no-vision"] if args.no_vision else []))
            fleet.start("echo", ["bench", "--echo", "-e", fleet.endpoint])
            fleet.wait_present({"fusion"})
            start = time.monotonic() + 1.5
            fleet.start_replay_devices(setup.plan_path, start, [*flags, "--linger", "0.5", "--json"],
                                       armband=["--release-log", str(run_dir / "armband_releases.npy")],
                                       glasses=["--frames", "off"])
            pinger = Pinger(observer.session, size).start()
            frames_path = save_frames(run_dir / "frames.npz", setup.jpegs, rec.video.size, start, plan.starts[0])
            fleet.start("frames", ["bench", "--frame-source", str(frames_path), "-e", fleet.endpoint])
            LOG.info(f"bench: live run of {plan.duration_s:.0f} s...")
            peers["armband"].proc.wait(plan.duration_s + 60)
            time.sleep(0.3)
        finally:
            if pinger is not None:
                pinger.stop()
    with observer.lock:
        commands = list(observer.commands)
    rtt = np.asarray(pinger.rtt) * 1e3 if pinger is not None else np.zeros(0)
    return _Live(commands, peers, fleet.codes, start, rtt, size)


def _latency_figures(setup: _Setup, live: _Live) -> dict[str, Any]:
    """The run's figures: fusion CPU and tick latency, end-to-end latency against the armband's release log."""
    from peers.runtime.devices import match_release_log  # imported here, not at the top: keeps start-up fast

    rec, plan, run_dir, start = setup.rec, setup.plan, setup.run_dir, live.start
    commands, peers = live.commands, live.peers
    out: dict[str, Any] = {}
    fusion = peers["fusion"].json()
    live_cmds = [(t, c) for t, c in commands if c.source_t]
    # the armband puts a chunk when its last sample is captured; a 10 ms tick usually ends inside a chunk
    # (1926 Hz: 19.26 samples per tick, 19-sample chunks), so "put -> received" starts at the put of the chunk
    # holding the window's last sample, "capture -> received" at that sample itself
    dev = np.array([c.source_t["emg"] for _, c in live_cmds])
    t_rx = np.array([t for t, _ in live_cmds])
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
    rtt = live.rtt_ms
    out.update({
        "fusion_cpu_pct": fusion.get("cpu_pct"), "vision_cpu_pct": fusion.get("vision_cpu_pct"),
        "tick_to_command_ms_p50": fusion.get("tick_to_command_ms_p50"),
        "tick_to_command_ms_p99": fusion.get("tick_to_command_ms_p99"),
        "e2e_ms_p50": percentile_or_none(e2e, 50), "e2e_ms_p99": percentile_or_none(e2e, 99),
        "e2e_from_scheduled_put_ms_p50": percentile_or_none(e2e_scheduled, 50),
        "e2e_from_scheduled_put_ms_p99": percentile_or_none(e2e_scheduled, 99),
        "armband_release_late_ms_p99": percentile_or_none((releases[:, 1] - releases[:, 0]) * 1e3, 99),
        "e2e_from_window_end_ms_p50": percentile_or_none(e2e_capture, 50),
        "e2e_from_window_end_ms_p99": percentile_or_none(e2e_capture, 99),
        "zenoh_rtt_ms_p50": percentile_or_none(rtt, 50), "zenoh_rtt_ms_p99": percentile_or_none(rtt, 99),
        "zenoh_rtt_bytes": live.size,
        "commands": len(commands), "commands_timed": int(ok.sum()),
        "commands_outside_replay": int(len(ok) - inside.sum()),
        "commands_without_release": int((inside & ~ok).sum()), "fixations": fusion.get("fixations"),
        "frames_sent": peers["frames"].json().get("sent", 0) if "frames" in peers else 0,
        "fusion_rejected": fusion.get("rejected"), "emg_fs": rec.emg_fs, "emg_channels": rec.n_channels,
        "live_s": plan.duration_s, "exit_codes": live.codes,
    })
    if out["e2e_ms_p99"] and out["zenoh_rtt_ms_p99"]:
        out["e2e_over_rtt_p99"] = out["e2e_ms_p99"] / out["zenoh_rtt_ms_p99"]
    if out["fusion_cpu_pct"] is not None:
        out["fusion_cpu_over_budget"] = out["fusion_cpu_pct"] / 35.0
    return out
