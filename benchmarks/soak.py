"""Soak: replay an hour-equivalent at accelerated speed through a secure deployment and watch for decay.

    python3 benchmarks/soak.py [--hours 1] [--speed 20] [--record] [--plain] [--json]

Builds a deterministic recording of ``--hours`` (12-channel EMG at 2 kHz, 100 Hz gaze, no video) in a
temporary directory, runs the router, the armband and the glasses (``--replay DIR --speed K``) and, with
``--record``, the recorder as real processes in the secure profile (mTLS + access rules; ``--plain``: TCP,
no rules, the reference), and subscribes to EMG and gaze here with the fusion peer's identity. Reports:

- per stream: messages sent (the device peers' own counts) vs received here (and samples: the recording's
  rows vs what arrived, and vs what the recorder wrote); sequence gaps. EMG must be equal.
- memory: anonymous resident memory (RssAnon: heap, buffers; not file pages) of every process, first
  sample after warm-up vs last, and the growth rate in MB per recording hour;
- latency over time: each EMG/gaze message's lateness (arrival minus capture of its last sample, scaled
  to wall time, relative to the least-late message: clock offsets cancel) in ``--bins`` time bins, p50/p99.

Wall time is ``hours * 3600 / speed`` plus start-up (``--hours 1 --speed 20``: 3 minutes).
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import threading
import time
from array import array
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

import zenoh  # noqa: E402

from edge import wire  # noqa: E402
from edge.access_control import parse_devices  # noqa: E402
from edge.keys import Keys  # noqa: E402
from peers.security import write_deployment  # noqa: E402

FS, CHANNELS, GAZE_HZ = 2000.0, 12, 100.0
ENV = {**os.environ, "PYTHONUNBUFFERED": "1", "RUST_LOG": os.environ.get("RUST_LOG", "error")}


def write_recording(directory: Path, hours: float, block_s: float = 60.0) -> tuple[int, int]:
    """A v1 recording directory (see sim_sources.storage) written block by block; returns (EMG rows, gaze rows)."""
    directory.mkdir(parents=True)
    n_emg, n_gaze = int(hours * 3600 * FS), int(hours * 3600 * GAZE_HZ)
    with open(directory / "emg.f32", "wb") as fe, open(directory / "emg_t.f64", "wb") as ft:
        for start in range(0, n_emg, int(block_s * FS)):
            k = np.arange(start, min(n_emg, start + int(block_s * FS)))
            x = (((k % 100_000)[:, None] * 16 + np.arange(CHANNELS)) * 1e-7).astype("<f4")
            fe.write(x.tobytes())
            ft.write((k / FS).astype("<f8").tobytes())
    t = np.arange(n_gaze) / GAZE_HZ
    gaze = np.stack([t, 0.5 + 0.3 * np.sin(t), 0.5 + 0.2 * np.cos(t), np.ones_like(t)], 1).astype("<f8")
    (directory / "gaze.f64").write_bytes(gaze.tobytes())
    meta = {"format": "gazegrasp-recording", "version": 1, "subject": "SOAK", "emg_fs": FS,
            "emg_channels": CHANNELS, "video": None}
    (directory / "meta.json").write_text(json.dumps(meta))
    return n_emg, n_gaze


def rss_mb(pid: int) -> float | None:
    """Anonymous resident memory (``RssAnon``), MB: heap and buffers, not the memory-mapped recording's
    file pages (those count in VmRSS as the replay reads through the file, and are not a leak)."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("RssAnon:"):
                return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class Receiver:
    """EMG and gaze subscriber: arrival time, last-sample capture time, samples, seq per message."""

    def __init__(self, session: zenoh.Session, keys: Keys) -> None:
        self.rows = {"emg": array("d"), "gaze": array("d")}  # flat (arrival, capture, samples, seq) rows
        self.rejected = 0
        self.lock = threading.Lock()
        self.subs = [session.declare_subscriber(keys.emg, lambda s: self._on(s, "emg")),
                     session.declare_subscriber(keys.gaze, lambda s: self._on(s, "gaze"))]

    def _on(self, sample: zenoh.Sample, stream: str) -> None:
        t = time.monotonic()
        try:
            payload = sample.payload.to_bytes()
            if stream == "emg":
                m = wire.decode_emg(payload)
                row = (t, m.t0 + (m.n_samples - 1) / m.fs, m.n_samples, m.seq)
            else:
                g = wire.decode_gaze(payload)
                row = (t, float(g.t[-1]), len(g.t), g.seq)
        except wire.WireError:
            with self.lock:
                self.rejected += 1
            return
        with self.lock:
            self.rows[stream].extend(row)

    def arrays(self, stream: str) -> np.ndarray:
        with self.lock:
            return np.frombuffer(self.rows[stream], dtype=np.float64).copy().reshape(-1, 4)

    def close(self) -> None:
        for s in self.subs:
            s.undeclare()


def spawn(config: Path | None, endpoint: str | None, command: str, *args: str) -> subprocess.Popen:
    flags = ["-c", str(config)] if config else ["-e", endpoint, "--no-multicast-scouting", "-l", "tcp/127.0.0.1:0"]
    if command == "router" and not config:
        flags = ["-l", endpoint, "--no-multicast-scouting"]
    return subprocess.Popen([sys.executable, "-m", "peers.cli", command, *flags, "--user", "soak", *args]
                            if command != "router" else [sys.executable, "-m", "peers.cli", command, *flags, "--json"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=ENV)


def lateness_bins(rows: np.ndarray, speed: float, bins: int) -> list[dict[str, float]]:
    if len(rows) == 0:
        return []
    arrival, capture = rows[:, 0], rows[:, 1] / speed
    late = (arrival - capture) - (arrival - capture).min()
    edges = np.linspace(arrival[0], arrival[-1], bins + 1)
    out = []
    for i in range(bins):
        sel = (arrival >= edges[i]) & (arrival <= edges[i + 1])
        if sel.any():
            v = late[sel] * 1e3
            out.append({"bin": i, "t_wall_s": float(edges[i] - arrival[0]), "n": int(sel.sum()),
                        "p50_ms": float(np.percentile(v, 50)), "p99_ms": float(np.percentile(v, 99)),
                        "max_ms": float(v.max())})
    return out


def run(args: argparse.Namespace) -> dict:
    from tests.zenoh_util import free_port, wait_port

    work = Path(tempfile.mkdtemp(prefix="gazegrasp-soak-"))
    n_emg, n_gaze = write_recording(work / "rec", args.hours)
    keys = Keys(user="soak")
    port = free_port()
    configs: dict[str, Path | None] = {d: None for d in ("router", "armband", "glasses", "fusion", "recorder")}
    if args.plain:
        endpoint = f"tcp/127.0.0.1:{port}"
        session_config = zenoh.Config()
        for k, v in (("mode", "peer"), ("connect/endpoints", [endpoint]), ("listen/endpoints", ["tcp/127.0.0.1:0"]),
                     ("scouting/multicast/enabled", False)):
            session_config.insert_json5(k, json.dumps(v))
    else:
        endpoint = None
        dep = write_deployment(work / "certs", "soak", parse_devices(list(configs)), router=f"127.0.0.1:{port}")
        configs = {d: dep.config_path(d) for d in configs}
        session_config = zenoh.Config.from_file(str(configs["fusion"]))
    procs: dict[str, subprocess.Popen] = {}
    procs["router"] = spawn(configs["router"], endpoint, "router")
    procs["router"].stdout.readline()
    wait_port(port)
    memory: dict[str, list[tuple[float, float]]] = {}
    with zenoh.open(session_config) as session:
        receiver = Receiver(session, keys)
        if args.record:
            procs["recorder"] = spawn(configs["recorder"], endpoint, "record", "--out", str(work / "recorded"),
                                      "--json")
        time.sleep(1.0)
        replay = ["--replay", str(work / "rec"), "--speed", str(args.speed), "--wait-subscribers", "10", "--json"]
        procs["armband"] = spawn(configs["armband"], endpoint, "armband", *replay, "--chunk-ms", str(args.chunk_ms))
        procs["glasses"] = spawn(configs["glasses"], endpoint, "glasses", *replay, "--frames", "off")
        t0 = time.monotonic()
        own = os.getpid()
        while procs["armband"].poll() is None or procs["glasses"].poll() is None:
            t = time.monotonic() - t0
            for name, pid in [*((n, p.pid) for n, p in procs.items()), ("soak_subscriber", own)]:
                mb = rss_mb(pid)
                if mb is not None:
                    memory.setdefault(name, []).append((t, mb))
            time.sleep(args.memory_interval)
            if t > args.hours * 3600 / args.speed * 3 + 60:
                raise RuntimeError("replay did not finish in 3x its expected wall time")
        wall = time.monotonic() - t0
        sent = {}
        for name in ("armband", "glasses"):
            out, err = procs[name].communicate(timeout=30)
            sent[name] = json.loads(out.strip().splitlines()[-1])
        time.sleep(1.0)
        receiver.close()
        if "recorder" in procs:
            procs["recorder"].send_signal(signal.SIGINT)
            out, _ = procs["recorder"].communicate(timeout=60)
            recorder_summary = json.loads(out.strip().splitlines()[-1]) if out.strip() else {}
    procs["router"].send_signal(signal.SIGINT)
    procs["router"].communicate(timeout=30)
    emg, gaze = receiver.arrays("emg"), receiver.arrays("gaze")
    streams = {}
    for name, rows, total, dev in (("emg", emg, n_emg, "armband"), ("gaze", gaze, n_gaze, "glasses")):
        seq = rows[:, 3].astype(np.int64)
        streams[name] = {"sent_messages": sent[dev].get(f"sent.{name}", 0), "received_messages": len(rows),
                         "recording_samples": total, "received_samples": int(rows[:, 2].sum()),
                         "seq_gaps": int(np.count_nonzero(np.diff(seq) != 1)) if len(seq) > 1 else 0,
                         "lateness": lateness_bins(rows, args.speed, args.bins),
                         "lateness_all": (lateness_bins(rows, args.speed, 1) or [{}])[0]}
    if args.record:
        from sim_sources import load_recording

        rec = load_recording(work / "recorded")
        streams["emg"]["recorded_samples"] = len(rec.emg)
        streams["gaze"]["recorded_samples"] = len(rec.gaze_t)
        streams["recorder_counters"] = {k: v for k, v in recorder_summary.items() if isinstance(v, int)}
    hours_done = streams["emg"]["received_samples"] / FS / 3600
    mem = {}
    for name, series in memory.items():
        v = np.array(series)
        warm = v[v[:, 0] >= min(10.0, v[-1, 0] / 4)] if len(v) > 2 else v
        growth = float(warm[-1, 1] - warm[0, 1]) if len(warm) else 0.0
        span_h = (warm[-1, 0] - warm[0, 0]) * args.speed / 3600 if len(warm) > 1 else 0.0
        mem[name] = {"rss_first_mb": float(warm[0, 1]), "rss_last_mb": float(warm[-1, 1]),
                     "rss_max_mb": float(v[:, 1].max()), "growth_mb": growth,
                     "growth_mb_per_recording_hour": growth / span_h if span_h > 0 else 0.0}
    if not args.keep:
        import shutil

        shutil.rmtree(work, ignore_errors=True)
    return {"profile": "plain" if args.plain else "secure", "hours": args.hours, "speed": args.speed,
            "chunk_ms": args.chunk_ms, "wall_s": wall, "recording_hours_replayed": hours_done,
            "streams": streams, "memory": mem, "rejected_here": receiver.rejected,
            "emg_equal": streams["emg"]["received_samples"] == n_emg
            and streams["emg"]["received_messages"] == streams["emg"]["sent_messages"],
            **({"work_dir": str(work)} if args.keep else {})}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hours", type=float, default=1.0, help="recording hours to replay (default 1)")
    p.add_argument("--speed", type=float, default=20.0, help="replay speed (default 20: 3 min per hour)")
    p.add_argument("--chunk-ms", type=float, default=10.0, help="EMG chunk length in recording ms (default 10)")
    p.add_argument("--bins", type=int, default=6, help="latency time bins (default 6)")
    p.add_argument("--memory-interval", type=float, default=1.0, help="seconds between RSS samples")
    p.add_argument("--record", action="store_true", help="also run the recorder and count what it wrote")
    p.add_argument("--plain", action="store_true", help="TCP without TLS or access rules (reference)")
    p.add_argument("--keep", action="store_true", help="keep the temporary directory")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    result = run(args)
    if args.json:
        print(json.dumps(result))
        return 0 if result["emg_equal"] else 1
    print(f"soak ({result['profile']}): {result['recording_hours_replayed']:.2f} recording h in "
          f"{result['wall_s']:.0f} s wall (x{args.speed:g}), EMG equal: {result['emg_equal']}")
    for name, s in result["streams"].items():
        if name == "recorder_counters":
            print(f"  recorder counters: {s}")
            continue
        rec = f", recorded {s['recorded_samples']}" if "recorded_samples" in s else ""
        print(f"  {name:5s} messages sent {s['sent_messages']} received {s['received_messages']}; samples "
              f"{s['recording_samples']} received {s['received_samples']}{rec}; seq gaps {s['seq_gaps']}")
        a = s["lateness_all"]
        if a:
            print(f"        all       n={a['n']:6d}  lateness p50 {a['p50_ms']:6.2f} ms  p99 {a['p99_ms']:6.2f} ms  "
                  f"max {a['max_ms']:7.2f} ms")
        for b in s["lateness"]:
            print(f"        t+{b['t_wall_s']:6.0f} s  n={b['n']:6d}  lateness p50 {b['p50_ms']:6.2f} ms  "
                  f"p99 {b['p99_ms']:6.2f} ms  max {b['max_ms']:7.2f} ms")
    for name, m in result["memory"].items():
        print(f"  rss {name:16s} {m['rss_first_mb']:7.1f} -> {m['rss_last_mb']:7.1f} MB "
              f"({m['growth_mb']:+.1f} MB, {m['growth_mb_per_recording_hour']:+.1f} MB per recording hour)")
    return 0 if result["emg_equal"] else 1


if __name__ == "__main__":
    sys.exit(main())
