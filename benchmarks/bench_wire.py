"""Wire and device-peer speed: codec cost, put->decoded latency over loopback, replay pacing and speed.

    python3 benchmarks/bench_wire.py [--json] [--replay-seconds 20] [--latency-messages 500]

1. codec: encode+decode of a 10 ms EMG chunk (20 x 12 float32 at 2 kHz) with edge.wire, against a bare
   msgpack pack/unpack of the same bytes in a map (reference, same run).
2. latency: a publisher process puts wire-encoded EMG chunks (t0 = its monotonic send time) and, interleaved,
   bare Zenoh puts of the same size (send time in the first 8 bytes) at 200 Hz on two keys; this process
   decodes and records receive - send (one host: one monotonic clock). p50/p99 for both, same run.
3. armband peer: the real ``gazegrasp armband`` replaying a synthetic subject in real time; latency from the
   moment a chunk's last sample was due (replay schedule) to decoded here, p50/p99.
4. replay pacing: armband + glasses (1920x1080 frames streamed at 25 Hz) in real time for --replay-seconds,
   every stream subscribed by this process: release lateness p50/p99/max, wall time over recording time
   (drift), frames captured / sent / skipped / received, frame bandwidth and inter-arrival gaps.
5. replay speed: armband + glasses at --speed 10 and 30, frames off and frames on query: achieved speed
   (recording seconds / wall seconds).
6. frame query: round trip of a query for the latest 1920x1080 frame (render + JPEG on first query) and of
   the same query again (cached), p50/p99.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import os
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from edge import wire  # noqa: E402
from edge.keys import Keys  # noqa: E402


def _per_op(fn, n: int) -> tuple[float, float]:
    """(wall us, CPU us) per call; CPU time is what counts on a machine shared with other jobs."""
    w, c = time.perf_counter(), time.process_time()
    for _ in range(n):
        fn()
    return (time.perf_counter() - w) / n * 1e6, (time.process_time() - c) / n * 1e6


def bench_codec(n: int = 20000) -> dict:
    chunk = wire.EmgChunk(1, 12.345, 2000.0, np.random.default_rng(0).standard_normal((20, 12)).astype(np.float32))
    for _ in range(1000):
        wire.decode_emg(wire.encode_emg(chunk))
    wall, cpu = _per_op(lambda: wire.decode_emg(wire.encode_emg(chunk)), n)
    raw = chunk.samples.tobytes()
    bare_wall, bare_cpu = _per_op(lambda: msgpack.unpackb(msgpack.packb({"seq": 1, "t0": 12.345, "fs": 2000.0,
                                                                          "x": raw})), n)
    return {"emg_chunk_bytes": len(wire.encode_emg(chunk)), "encode_decode_us_wall": wall,
            "encode_decode_us_cpu": cpu, "bare_msgpack_us_wall": bare_wall, "bare_msgpack_us_cpu": bare_cpu,
            "ratio_cpu": cpu / bare_cpu, "load_avg_1min": os.getloadavg()[0]}


def _publisher(endpoint: str, n: int, rate: float, size: int) -> None:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import open_test_session

    keys = Keys(prefix="bench")
    with open_test_session(endpoint) as s:
        wire_pub = s.declare_publisher(keys.emg, express=True)
        bare_pub = s.declare_publisher("bench/bare", express=True)
        time.sleep(1.0)  # let the subscriber's routes settle
        samples = np.zeros((20, 12), np.float32)
        pad = b"\x00" * (size - 8)
        start = time.monotonic()
        for i in range(n):
            target = start + i / rate
            while time.monotonic() < target:
                time.sleep(max(0.0, target - time.monotonic() - 2e-4))
            if i % 2 == 0:
                wire_pub.put(wire.encode_emg(wire.EmgChunk(i, time.monotonic(), 2000.0, samples)))
            else:
                bare_pub.put(np.float64(time.monotonic()).tobytes() + pad)
        time.sleep(0.5)


def _pct(values) -> dict:
    v = np.asarray(values) * 1e3
    if not len(v):
        return {"n": 0}
    return {"n": int(len(v)), "p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
            "max_ms": float(v.max())}


def bench_latency(endpoint: str, n: int) -> dict:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import open_test_session

    keys = Keys(prefix="bench")
    size = len(wire.encode_emg(wire.EmgChunk(0, 0.0, 2000.0, np.zeros((20, 12), np.float32))))
    lat_wire, lat_bare = [], []
    with open_test_session(endpoint) as s:
        subs = [s.declare_subscriber(keys.emg, lambda smp: lat_wire.append(
                    time.monotonic() - wire.decode_emg(smp.payload.to_bytes()).t0)),
                s.declare_subscriber("bench/bare", lambda smp: lat_bare.append(
                    time.monotonic() - float(np.frombuffer(smp.payload.to_bytes()[:8], np.float64)[0])))]
        proc = mp.get_context("spawn").Process(target=_publisher, args=(endpoint, 2 * n, 200.0, size))
        proc.start()
        proc.join(timeout=60 + n / 50)
        for sub in subs:
            sub.undeclare()
    return {"payload_bytes": size, "rate_hz": 200.0, "wire_emg": _pct(lat_wire), "bare_zenoh": _pct(lat_bare)}


def _spawn(command, *args, endpoint):
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import spawn_peer

    return spawn_peer(command, *args, endpoint=endpoint)


def _summary(proc, timeout):
    out, err = proc.communicate(timeout=timeout)
    if proc.returncode != 0:
        raise RuntimeError(err[-2000:])
    return json.loads(out.strip().splitlines()[-1])


def bench_armband_latency(endpoint: str, rec_dir: str, seconds: float) -> dict:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import open_test_session

    keys = Keys()
    rx = []
    with open_test_session(endpoint) as s:
        sub = s.declare_subscriber(keys.emg, lambda smp: rx.append((time.monotonic(),
                                                                   wire.decode_emg(smp.payload.to_bytes()))))
        proc = _spawn("armband", "--data", rec_dir, "--start", "5", "--duration", str(seconds),
                      "--wait-subscribers", "10", "--json", endpoint=endpoint)
        summary = _summary(proc, seconds + 60)
        sub.undeclare()
    w0, r0 = summary["replay_start_monotonic"], summary["replay_start_recording"]
    lat = [t_rx - (w0 + (c.t0 + (c.n_samples - 1) / c.fs - r0)) for t_rx, c in rx]
    return {"chunks": len(rx), **_pct(lat), "release_late_p99_ms": summary["late_p99_ms"]}


def bench_pacing(endpoint: str, rec_dir: str, seconds: float, frames: str = "stream") -> dict:
    """Both device peers replaying in real time, with a subscriber (this process) receiving every stream, as
    the fusion peer would: frames that are not subscribed are never sent, so they would cost nothing."""
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import open_test_session

    keys = Keys()
    got = {"emg": 0, "gaze": 0, "frame": 0, "frame_bytes": 0}
    frame_gaps: list[float] = []
    last = [None]

    def on_frame(smp) -> None:
        t = time.monotonic()
        got["frame"] += 1
        got["frame_bytes"] += len(smp.payload)
        if last[0] is not None:
            frame_gaps.append(t - last[0])
        last[0] = t

    common = ("--data", rec_dir, "--start", "5", "--duration", str(seconds), "--json")
    with open_test_session(endpoint) as s:
        subs = [s.declare_subscriber(keys.emg, lambda _: got.__setitem__("emg", got["emg"] + 1)),
                s.declare_subscriber(keys.gaze, lambda _: got.__setitem__("gaze", got["gaze"] + 1)),
                s.declare_subscriber(keys.frame, on_frame)]
        arm = _spawn("armband", *common, endpoint=endpoint)
        gl = _spawn("glasses", *common, "--frames", frames, endpoint=endpoint)
        a, g = _summary(arm, seconds + 120), _summary(gl, seconds + 120)
        time.sleep(0.5)
        for sub in subs:
            sub.undeclare()
    gaps = np.asarray(frame_gaps) * 1e3
    return {"seconds": seconds, "frames": frames,
            # source_wall_s / recording seconds - 1: > 0 means the replay ran slower than real time (drift)
            "armband_wall_over_recording": a["source_wall_s"] / seconds - 1.0,
            "glasses_wall_over_recording": g["source_wall_s"] / seconds - 1.0,
            "armband": {k: a.get(k) for k in ("sent.emg", "late_p50_ms", "late_p99_ms", "late_max_ms")},
            "glasses": {k: g.get(k) for k in ("sent.gaze", "sent.frame", "captured.frame", "skipped.frame",
                                               "late_p50_ms", "late_p99_ms", "late_max_ms")},
            "received": {**got, "frame_mbit_s": 8e-6 * got["frame_bytes"] / seconds,
                         "frame_gap_ms_p50": float(np.percentile(gaps, 50)) if gaps.size else None,
                         "frame_gap_ms_max": float(gaps.max()) if gaps.size else None}}


def bench_frame_query(endpoint: str, rec_dir: str, n: int = 40) -> dict:
    """Round trip of a frame query for the latest 1920x1080 frame (rendered + JPEG-encoded on first query),
    and of the same query again (already encoded: the ring caches it)."""
    # imported here, not at the top: keeps start-up fast
    from peers.glasses import fetch_frame
    from peers.runtime.loopback import open_test_session

    keys = Keys()
    proc = _spawn("glasses", "--data", rec_dir, "--start", "5", "--duration", "30", "--frames", "query",
                  "--json", endpoint=endpoint)
    first, again, sizes = [], [], []
    try:
        with open_test_session(endpoint) as s:
            deadline = time.monotonic() + 30
            while time.monotonic() < deadline:
                try:
                    fetch_frame(s, keys.frame_query, 1e9, timeout_s=2.0)
                    break
                except LookupError:
                    time.sleep(0.1)
            for _ in range(n):
                time.sleep(0.1)
                t = time.monotonic()
                frame = fetch_frame(s, keys.frame_query, 1e9, timeout_s=2.0)
                first.append(time.monotonic() - t)
                t = time.monotonic()
                fetch_frame(s, keys.frame_query, frame.t, timeout_s=2.0)
                again.append(time.monotonic() - t)
                sizes.append(len(frame.jpeg))
    finally:
        # imported here, not at the top: keeps start-up fast
        from peers.runtime.loopback import stop_peer

        stop_peer(proc)
    return {"frame": "1920x1080", "jpeg_kb_mean": float(np.mean(sizes)) / 1024, "first_query": _pct(first),
            "cached_query": _pct(again)}


def bench_speed(endpoint: str, rec_dir: str, seconds: float, speed: float, frames: str) -> dict:
    common = ("--data", rec_dir, "--start", "5", "--duration", str(seconds), "--speed", str(speed), "--json")
    t = time.monotonic()
    arm = _spawn("armband", *common, endpoint=endpoint)
    gl = _spawn("glasses", *common, "--frames", frames, endpoint=endpoint)
    a, g = _summary(arm, 300), _summary(gl, 300)
    elapsed = max(a["source_wall_s"], g["source_wall_s"])  # replay start to last message released
    return {"speed": speed, "frames": frames, "recording_s": seconds, "replay_wall_s": elapsed,
            "achieved_speed": seconds / elapsed, "total_wall_s": time.monotonic() - t,
            "armband_late_p99_ms": a["late_p99_ms"], "glasses_late_p99_ms": g["late_p99_ms"]}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--replay-seconds", type=float, default=20.0, help="real-time pacing run (600 = 10 min)")
    parser.add_argument("--latency-messages", type=int, default=500)
    parser.add_argument("--pacing-frames", choices=["stream", "query", "off"], default="stream")
    parser.add_argument("--only", default=None, help="run only the steps whose name contains this")
    args = parser.parse_args()
    os.environ.setdefault("RUST_LOG", "error")
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import Router
    from sim_sources import generate_subject, save_recording

    results: dict = {"codec": bench_codec()}
    if not args.json:
        print("codec", json.dumps(results["codec"]), flush=True)
    need = max(args.replay_seconds, 20.0) + 6.0  # replays start at 5 s
    tasks = max(1, int(np.ceil(need / 30)))
    rec = generate_subject("S001", seed=3, tasks=tuple(range(tasks)), repetitions=4)
    while rec.duration_s < need and tasks < 75:
        tasks = min(75, tasks + max(1, int(np.ceil((need - rec.duration_s) / 30))))
        rec = generate_subject("S001", seed=3, tasks=tuple(range(tasks)), repetitions=4)
    args.replay_seconds = min(args.replay_seconds, rec.duration_s - 6.0)
    with tempfile.TemporaryDirectory() as tmp, Router() as router:
        rec_dir = str(save_recording(rec, Path(tmp) / "S001"))
        steps = [("latency", lambda: bench_latency(router.endpoint, args.latency_messages)),
                 ("armband_latency", lambda: bench_armband_latency(router.endpoint, rec_dir, 5.0)),
                 ("frame_query", lambda: bench_frame_query(router.endpoint, rec_dir)),
                 ("pacing_realtime", lambda: bench_pacing(router.endpoint, rec_dir, args.replay_seconds,
                                                          args.pacing_frames))]
        for speed in (10.0, 30.0):
            for frames in ("off", "query"):
                steps.append((f"speed_{int(speed)}x_frames_{frames}",
                              lambda s=speed, f=frames: bench_speed(router.endpoint, rec_dir, 20.0, s, f)))
        for name, fn in steps:
            if args.only and args.only not in name:
                continue
            results[name] = fn()
            if not args.json:
                print(name, json.dumps(results[name]), flush=True)
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    sys.exit(main())
