"""Calibration-day figures: live model swap gap, and training on a recorded session.

    python3 benchmarks/bench_calibration.py [--swaps 6] [--tasks 10] [--repetitions 4] [--json]

1. **Model swap** (real processes: router, replaying armband, fusion peer ``--no-vision``): a subscriber logs the
   arrival of every grasp command while the model is pushed ``--swaps`` times (``peers.runtime.model_push.push``).
   Figure: the largest gap between consecutive commands within each swap's window (push sent -> answer + 0.1 s),
   in tick periods (10 ms). Reference measured in the same run: the largest gap in windows of the same length
   without a swap (between swaps). Commands lost = sequence gaps.
2. **Training on a recorded session**: a session in exactly the recorder's format (``RecordingWriter``: raw EMG,
   gaze, ``events.log`` with the protocol cues) of the closed-loop subject following ``--tasks`` tasks x
   ``--repetitions`` repetitions of the paper's protocol (cues from :class:`edge.protocol.ProtocolRunner`, EMG from
   :class:`sim_sources.closed_loop.ClosedLoopSubject`, generated offline instead of waiting for it live), loaded
   with ``load_recording`` (labels from the cues) and trained with the small grid, EMG only (a recorded session has
   scene frames only when the glasses stream them). Reference in the same run: the same training on a
   generated subject of the same tasks and repetitions (labels from the generator).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

from edge import wire
from edge.keys import Keys
from edge.protocol import ProtocolRunner, ProtocolSpec
from peers.runtime.model_push import push
from peers.runtime.training import train_recording

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TASKS10 = (0, 3, 6, 9, 12, 15, 18, 21, 24, 27)  # one static seated task per grasp


def bench_swap(n_swaps: int, tmp: Path) -> dict:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import Router, open_test_session, spawn_peer, stop_peer, wait_for, wait_present
    from peers.runtime.model_files import save_model
    from sim_sources import generate_subject, save_recording

    rec = generate_subject("S001", seed=1, emg_fs=2000.0, tasks=(0, 9), repetitions=3)
    save_recording(rec, tmp / "rec")
    paths = [save_model(train_recording(rec, "small", vision=False, repetitions=r), tmp / f"m{i}.npz")
             for i, r in enumerate(([1, 2], [2, 3]))]
    data = [p.read_bytes() for p in paths]
    keys = Keys()
    arrivals: list[tuple[float, int, str]] = []
    lock = threading.Lock()

    def on_grasp(sample):
        msg = wire.decode_grasp(sample.payload.to_bytes())
        with lock:
            arrivals.append((time.monotonic(), msg.seq, msg.model_id))

    windows = []
    with Router() as router:
        ep = router.endpoint
        fusion = spawn_peer("fusion", "--model", str(paths[0]), "--no-vision", "--quiet", endpoint=ep)
        session = open_test_session(ep)
        sub = session.declare_subscriber(keys.grasp, on_grasp)
        try:
            wait_present(session, "fusion", 60, keys)
            arm = spawn_peer("armband", "--data", str(tmp / "rec"), "--duration", str(6 + 1.5 * n_swaps),
                             endpoint=ep)
            wait_for(lambda: len(arrivals) > 200, 30, what="commands")
            for k in range(n_swaps):
                t0 = time.monotonic()
                answer = push(session, keys, data[(k + 1) % 2], 10.0)
                windows.append((t0, time.monotonic() + 0.1, bool(answer.get("accepted"))))
                time.sleep(1.5)
        finally:
            sub.undeclare()
            session.close()
            stop_peer(arm)
            stop_peer(fusion)
    with lock:
        a = np.array([(t, s) for t, s, _ in arrivals])
    t, seq = a[:, 0], a[:, 1]
    gaps = np.diff(t)

    def max_gap(lo, hi):
        m = (t[1:] >= lo) & (t[:-1] <= hi)
        return float(gaps[m].max()) if m.any() else float("nan")

    swap_gaps = [max_gap(lo, hi) for lo, hi, _ in windows]
    ref_gaps = [max_gap(hi + 0.2, hi + 0.2 + (hi - lo)) for lo, hi, _ in windows[:-1]]
    tick = 0.01
    return {"swaps": len(windows), "accepted": sum(w[2] for w in windows),
            "swap_gap_max_ticks": max(swap_gaps) / tick, "swap_gap_ticks": [g / tick for g in swap_gaps],
            "reference_gap_max_ticks": max(ref_gaps) / tick if ref_gaps else None,
            "swap_window_s_median": float(np.median([hi - lo for lo, hi, _ in windows])),
            "commands": len(t), "commands_lost": int(np.sum(np.diff(seq) - 1))}


def record_session(directory: Path, tasks, repetitions: int, seed: int = 0) -> float:
    """A recorded session (recorder format) of the closed-loop subject following the protocol; returns its
    length in seconds."""
    # imported here, not at the top: keeps start-up fast
    from peers.recorder import RecordingWriter
    from sim_sources.closed_loop import ClosedLoopSubject

    fs = 2000.0
    spec = ProtocolSpec(tasks=tuple(tasks), repetitions=repetitions)
    runner = ProtocolRunner(spec)
    subject = ClosedLoopSubject("S001", seed=seed, emg_fs=fs)
    gaze = ClosedLoopSubject("S001", seed=seed, emg=False)
    writer = RecordingWriter(directory, "S001", meta_extra={"recorder": "gazegrasp record", "clock": "local"})
    key = Keys().cue
    t0 = 100.0
    subject.rest(t0 - 1.0)
    gaze.rest(t0 - 1.0)
    cues = runner.start(t0)
    t, chunk = t0, 0.01
    while True:
        for c in cues:
            writer.append_event(c.t + 0.0005, key, wire.encode_cue(c))
            subject.on_cue(c, c.t)
            gaze.on_cue(c, c.t)
        n = int(round(chunk * fs))
        times = t + np.arange(n) / fs
        writer.append_emg(times, subject.emg(t, n), fs)
        tg = np.array([t])
        xy, valid = gaze.gaze(tg)
        writer.append_gaze(tg, xy, valid)
        t += chunk
        if runner.finished:
            break
        cues = runner.poll(t)
    writer.close()
    return t - t0


def bench_train(tasks, repetitions: int, tmp: Path) -> dict:
    # imported here, not at the top: keeps start-up fast
    from sim_sources import generate_subject, load_recording

    t0 = time.perf_counter()
    length = record_session(tmp / "session", tasks, repetitions)
    t_record = time.perf_counter() - t0
    session = load_recording(tmp / "session")
    t0 = time.perf_counter()
    model = train_recording(session, "small", vision=False)
    t_train = time.perf_counter() - t0
    ref_rec = generate_subject("S001", seed=0, emg_fs=2000.0, tasks=tasks, repetitions=repetitions)
    t0 = time.perf_counter()
    train_recording(ref_rec, "small", vision=False)
    t_ref = time.perf_counter() - t0
    return {"session_s": length, "session_build_s": t_record, "movements": len(session.movements),
            "train_s": t_train, "reference_train_s": t_ref, "ratio": t_train / t_ref,
            "reference_session_s": ref_rec.duration_s, "excluded_samples": model.info.get("excluded_samples"),
            "cv_accuracy": (model.info.get("chosen") or {}).get("EMG", {}).get("cv_accuracy")}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--swaps", type=int, default=6)
    ap.add_argument("--tasks", type=int, default=10, help="number of tasks of the recorded session (one per grasp)")
    ap.add_argument("--repetitions", type=int, default=4)
    ap.add_argument("--skip-swap", action="store_true")
    ap.add_argument("--skip-train", action="store_true")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    out = {}
    with tempfile.TemporaryDirectory() as d:
        if not args.skip_swap:
            out["swap"] = bench_swap(args.swaps, Path(d))
        if not args.skip_train:
            out["train"] = bench_train(TASKS10[: args.tasks], args.repetitions, Path(d))
    if args.json:
        print(json.dumps(out))
    else:
        for part, figures in out.items():
            print(f"{part}:")
            for k, v in figures.items():
                print(f"  {k:<28} {v:.3f}" if isinstance(v, float) else f"  {k:<28} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
