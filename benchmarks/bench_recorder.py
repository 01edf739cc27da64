"""The recorder's writer thread: CPU per message, one write per message vs one per file per batch.

    python3 benchmarks/bench_recorder.py [--messages 30000] [--rate 9000] [--json]

Feeds :class:`peers.recorder.Recorder`'s queue with the soak's message mix (per 10 ms of recording: one EMG
chunk 20 x 12 float32, one 1-sample gaze message, one grasp command, which goes to ``events.log``), encoded
with :mod:`edge.wire`, and measures the writer thread's own CPU time (``time.thread_time``: decode, count,
write) per message, for ``batch=1`` (one ``os.write`` per file per message: the reference) and the default
batch (what the queue holds, up to 64 messages, one ``os.write`` per file), in two regimes:

- ``backlog``: every message already queued (a writer behind: back-pressure, as in a CPU-starved soak);
- ``paced``: messages put at ``--rate`` per second (a 30x replay with the fusion peer: ~9000/s), so the
  writer mostly finds a few messages at a time.

No Zenoh here (the writer thread only): the Zenoh callback's own cost is the same for both. Both recordings
are compared byte for byte (same files, same content). Prints figures and the batch / reference ratio.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from edge import wire  # noqa: E402
from edge.keys import Keys  # noqa: E402
from peers.recorder import Recorder, RecordingWriter  # noqa: E402
from peers.runtime.stats import StreamStats  # noqa: E402

FS, CHANNELS = 2000.0, 12


def messages(keys: Keys, n: int) -> list[tuple[str, bytes]]:
    """The soak's mix, in arrival order: EMG, gaze, grasp command per 10 ms of recording (n messages)."""
    out = []
    for i in range(n // 3 + 1):
        k = np.arange(i * 20, i * 20 + 20)
        x = (((k % 100_000)[:, None] * 16 + np.arange(CHANNELS)) * 1e-7).astype("<f4")
        t = i * 0.01
        out.append((keys.emg, wire.encode_emg(wire.EmgChunk(i, k[0] / FS, FS, x))))
        out.append((keys.gaze, wire.encode_gaze(wire.GazeSamples(i, np.array([t]), np.array([[0.5, 0.5]]),
                                                                 np.array([True])))))
        out.append((keys.grasp, wire.encode_grasp(wire.GraspCommand(i, t, 1, "power", np.zeros(3, np.float32),
                                                                    ("emg",), "m", {"local": t, "emg": t}))))
    return out[:n]


class _Timed(Recorder):
    def _run(self) -> None:
        super()._run()
        self.cpu_s = time.thread_time()


def run_once(msgs: list[tuple[str, bytes]], keys: Keys, out: Path, batch: int, rate: float | None) -> dict:
    writer = RecordingWriter(out, "BENCH", fsync_interval=1e9)
    rec = _Timed(None, keys, writer, StreamStats(), queue_size=len(msgs) + 1, batch=batch,
                 batch_wait_s=0.0 if batch == 1 else 0.002)
    c0 = time.process_time()
    t_rx = time.monotonic()
    if rate is None:  # backlog: all queued before the writer starts
        for key, payload in msgs:
            rec._queue.put_nowait((t_rx, key, payload))
        rec._thread.start()
    else:
        rec._thread.start()
        t0 = time.monotonic()
        for i, (key, payload) in enumerate(msgs):
            due = t0 + i / rate
            while time.monotonic() < due:
                time.sleep(0.0002)
            rec._queue.put_nowait((time.monotonic(), key, payload))
    rec._stop.set()
    rec._thread.join()
    writer.close()
    return {"batch": batch, "cpu_us_per_message": rec.cpu_s / len(msgs) * 1e6,
            "process_cpu_us_per_message": (time.process_time() - c0) / len(msgs) * 1e6, "counts": dict(writer.counts)}


def _same(a: Path, b: Path) -> bool:
    names = ("emg.f32", "emg_t.f64", "gaze.f64")  # events.log holds receive times, which differ by design
    return all((a / n).read_bytes() == (b / n).read_bytes() for n in names)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--messages", type=int, default=30000, help="messages per run (default 30000)")
    p.add_argument("--rate", type=float, default=9000.0, help="paced regime: messages per second (default 9000)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    keys = Keys(user="bench")
    msgs = messages(keys, args.messages)
    result: dict = {"messages": len(msgs)}
    with tempfile.TemporaryDirectory(prefix="gazegrasp-bench-recorder-") as tmp:
        for regime, rate in (("backlog", None), ("paced", args.rate)):
            ref = run_once(msgs, keys, Path(tmp) / f"{regime}-ref", 1, rate)
            new = run_once(msgs, keys, Path(tmp) / f"{regime}-batch", 64, rate)
            result[regime] = {"reference": ref, "batched": new,
                              "ratio": new["cpu_us_per_message"] / ref["cpu_us_per_message"],
                              "same_files": _same(Path(tmp) / f"{regime}-ref", Path(tmp) / f"{regime}-batch")
                              and ref["counts"] == new["counts"]}
    if args.json:
        print(json.dumps(result))
        return 0
    for regime in ("backlog", "paced"):
        r = result[regime]
        ref, new = r["reference"], r["batched"]
        print(f"{regime:8s} writer thread CPU per message: one write per message {ref['cpu_us_per_message']:6.1f} us, "
              f"batched {new['cpu_us_per_message']:6.1f} us (ratio {r['ratio']:.2f}); whole process (with the "
              f"feeder) {ref['process_cpu_us_per_message']:6.1f} vs {new['process_cpu_us_per_message']:6.1f} us; "
              f"identical files: {r['same_files']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
