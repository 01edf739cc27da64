"""Soak: replay hours of recording at accelerated speed through a secure deployment and watch for decay.

    python3 benchmarks/soak.py [--hours 1] [--speed 20] [--record] [--plain] [--no-fusion] [--json]
    python3 benchmarks/soak.py --hours 8 --speed 30 --record --json     # the day-long session, with fusion
    python3 benchmarks/soak.py --hours 8 --speed 8 --record --no-device-rate --json   # 1x message sizes (~62 min)
    python3 benchmarks/soak.py --hours 8 --speed 30 --record --no-fusion --json   # without fusion (~17 min)

Builds a deterministic recording of ``--hours`` (12-channel EMG at 2 kHz, 100 Hz gaze, no video) in a
temporary directory, runs the router, the armband and the glasses (``--replay DIR --speed K``), the monitor,
with ``--record`` the recorder, and (default; ``--no-fusion``: without it) the fusion peer without a dashboard
(``--no-vision``, a small EMG-only model, ``--no-clock-sync``: a replay's device clock runs ``--speed`` times
faster than the fusion peer's, which no clock map follows, so device times, started in the past, are taken as
they are) as real processes in the secure profile (mTLS + access rules; ``--plain``: TCP, no rules, the
reference), and subscribes to EMG and gaze here with an observer identity (monitor role).

Message sizes (``--device-rate``, default): each device sends as many messages per wall second as it does at
1x (100 EMG chunks, 100 gaze messages), each carrying ``--speed`` times the recording time (``--speed 30``:
300 ms EMG chunks, 30 gaze samples per message). So every process sees the data volume of a ``--speed`` times
faster session at a real device's message rate, and 8 recording hours fit in 16 minutes on 2 cores (1x message
sizes, ``--no-device-rate``, would need ~0.8 ms of fusion CPU per 10 ms chunk: ~2.4 cores at ``--speed 30``;
the fusion peer, behind, holds up the armband's links by back-pressure and the session runs at its pace). The
price: per recording hour there are ``--speed`` times fewer messages than in a real session, so a leak per
message shows ``--speed`` times smaller; the per-message path is soaked with ``--no-device-rate`` at a speed
the machine sustains (``--speed 8``). Reports:
Reports:

- per stream: messages sent (the device peers' own counts) vs received here (and samples: the recording's
  rows vs what arrived, and vs what the recorder wrote); sequence gaps; ``emg_lost`` (samples of the
  recording missing here / in the recording). EMG must be equal;
- ``counters``: every peer's own final summary (armband, glasses, recorder, fusion, the monitor's last
  snapshot) and ``health``: every peer's last health counters, captured when the replay has ended;
- memory: anonymous resident memory (RssAnon: heap, buffers; not file pages) of every process, first
  sample after warm-up vs last, the growth rate in MB per recording hour, and the growth within each
  recording hour (``per_hour_mb``; the observer here keeps every arrival row and is not a peer);
- ``cpu``: every process's CPU time during the replay (s, and cores = CPU s / wall s);
- ``after_first_hour_mb_per_recording_hour``: the growth rate from recording hour 1 to the end (warm-up, such
  as caches filling and bounded buffers reaching their bound, is over by then);
- ``fusion_tick_to_command``: the fusion peer's EMG-received-to-command-published latency (its health's p50 /
  p99 over its last 2000 commands, 1 Hz) per bin: median p50, max p99, and their trends;
- ``fusion_gaze_alignment``: per bin, the gaze samples the fusion peer rejected (late or unaligned: the EMG it
  belongs with came too early or not at all) and the most gaze pending in its health (a fusion peer behind the
  EMG shows here first, before any device's link is held up);
- latency over time: each EMG/gaze message's lateness (arrival minus capture of its last sample, scaled
  to wall time, relative to the least-late message: clock offsets cancel) per recording hour (``--bins``
  to choose), p50/p99, and the p50/p99 trend (least-squares slope, ms per recording hour).

Wall time is ``hours * 3600 / speed`` plus start-up (``--hours 1 --speed 20``: 3 minutes).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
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
from peers.runtime import supervision  # noqa: E402
from peers.runtime.loopback import free_port, wait_port  # noqa: E402
from peers.runtime.security import write_deployment  # noqa: E402

FS, CHANNELS, GAZE_HZ = 2000.0, 12, 100.0
DEVICE_START_S = 8.0  # from spawning the device peers to their common replay start (they connect meanwhile)
FUSION_CPU_S_PER_CHUNK = 0.8e-3  # the fusion peer's CPU per 10 ms EMG chunk, measured here (--speed 6: 0.82 ms)
ENV = supervision.peer_env({"RUST_LOG": os.environ.get("RUST_LOG", "error")})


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


def cpu_s(pid: int) -> float | None:
    """User + system CPU time of a process so far, s (``/proc/PID/stat`` fields 14 and 15)."""
    try:
        fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    except (OSError, IndexError):
        return None
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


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
    if command == "router":
        return supervision.spawn([command, *(flags if config else ["-l", endpoint, "--no-multicast-scouting"]),
                                  "--json"], env=ENV)
    return supervision.spawn([command, *flags, "--user", "soak", *args], env=ENV)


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


def health_latency_bins(rows: np.ndarray, t0: float, wall: float, bins: int, hours: float) -> dict[str, object]:
    """The fusion peer's tick-to-command latency (EMG received -> command published, over its last 2000
    commands, from its 1 Hz health) per replay bin: median of the p50s, max of the p99s, ms; and their trends."""
    rows = rows[(rows[:, 0] >= t0) & (rows[:, 0] <= t0 + wall)]
    out = []
    edges = np.linspace(t0, t0 + wall, bins + 1)
    for i in range(bins):
        sel = rows[(rows[:, 0] >= edges[i]) & (rows[:, 0] <= edges[i + 1])]
        if len(sel):
            out.append({"bin": i, "n": len(sel), "p50_ms": float(np.median(sel[:, 1])),
                        "p99_ms": float(sel[:, 2].max())})
    return {"bins": out, "p50_trend_ms_per_hour": trend(out, hours, "p50_ms"),
            "p99_trend_ms_per_hour": trend(out, hours, "p99_ms")}


def gaze_alignment_bins(rows: np.ndarray, t0: float, wall: float, bins: int) -> list[dict[str, float]]:
    """Per replay bin, from the fusion peer's 1 Hz health: gaze samples it rejected in the bin (late: their EMG was
    already processed; unaligned: no EMG came to align them within ``max_pending_s``) and the most gaze pending
    (waiting for its EMG). Both stay small while the fusion peer keeps up with the EMG."""
    rows = rows[(rows[:, 0] >= t0) & (rows[:, 0] <= t0 + wall + 5.0)]
    out = []
    edges = np.linspace(t0, t0 + wall, bins + 1)
    edges[-1] += 5.0  # the last health messages after the replay's end
    before = 0.0
    for i in range(bins):
        sel = rows[(rows[:, 0] >= edges[i]) & (rows[:, 0] < edges[i + 1])]
        if len(sel):
            out.append({"bin": i, "gaze_rejected": int(sel[:, 1].max() - before),
                        "max_gaze_pending": int(sel[:, 2].max())})
            before = float(sel[:, 1].max())
    return out


def trend(bins: list[dict[str, float]], hours: float, key: str) -> float | None:
    """Least-squares slope of ``key`` over the bins, ms per recording hour (None with fewer than 3 bins)."""
    if len(bins) < 3:
        return None
    x = np.array([b["bin"] for b in bins], float) * hours / len(bins)
    return float(np.polyfit(x, [b[key] for b in bins], 1)[0])


def memory_summary(series: list[tuple[float, float]], speed: float, hours: float) -> dict[str, object]:
    """RSS after warm-up vs last, growth per recording hour overall and within each recording hour."""
    v = np.array(series)
    warm = v[v[:, 0] >= min(10.0, v[-1, 0] / 4)] if len(v) > 2 else v
    growth = float(warm[-1, 1] - warm[0, 1]) if len(warm) else 0.0
    span_h = (warm[-1, 0] - warm[0, 0]) * speed / 3600 if len(warm) > 1 else 0.0
    per_hour = []
    hour_s = 3600.0 / speed
    for h in range(int(np.ceil(hours))):
        sel = warm[(warm[:, 0] >= h * hour_s) & (warm[:, 0] <= (h + 1) * hour_s)]
        if len(sel) > 1:
            per_hour.append(float(sel[-1, 1] - sel[0, 1]))
    # warm-up (caches filling, bounded buffers reaching their bound) vs growth: the rate after recording hour 1
    late = v[v[:, 0] >= hour_s]
    late_h = (late[-1, 0] - late[0, 0]) * speed / 3600 if len(late) > 1 else 0.0
    return {"rss_first_mb": float(warm[0, 1]), "rss_last_mb": float(warm[-1, 1]), "rss_max_mb": float(v[:, 1].max()),
            "growth_mb": growth, "growth_mb_per_recording_hour": growth / span_h if span_h > 0 else 0.0,
            "per_hour_mb": per_hour,
            "after_first_hour_mb_per_recording_hour": float(late[-1, 1] - late[0, 1]) / late_h if late_h >= 1 else None}


def _stop(proc: subprocess.Popen, timeout: float = 60.0) -> dict:
    """SIGINT, then the peer's last JSON line (its summary)."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
    try:
        out, _ = proc.communicate(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    return supervision.last_json(out or "")


class _HealthLog:
    """Every peer's last health counters, and the fusion peer's tick-to-command latency and gaze alignment over
    time (a Zenoh subscriber's callback)."""

    def __init__(self) -> None:
        self.fusion_started = threading.Event()
        self.fusion_t2c = array("d")  # (arrival, tick-to-command p50 ms, p99 ms) of each fusion health message
        self.fusion_gaze = array("d")  # (arrival, gaze rejected so far, gaze pending) of each fusion health message
        self.last: dict[str, dict] = {}

    def __call__(self, sample: zenoh.Sample) -> None:
        try:
            h = wire.decode_health(sample.payload.to_bytes())
        except wire.WireError:
            return
        self.last[h.device] = dict(h.counters)
        if h.device == "fusion":
            self.fusion_started.set()
            p50, p99 = h.rates.get("tick_to_command_ms.p50"), h.rates.get("tick_to_command_ms.p99")
            if p50 is not None and p99 is not None:
                self.fusion_t2c.extend((time.monotonic(), p50, p99))
            rejected = sum(v for k, v in h.counters.items() if k.startswith("rejected.gaze."))
            self.fusion_gaze.extend((time.monotonic(), rejected, h.counters.get("queue.gaze", 0)))


def _start_listeners(args: argparse.Namespace, configs: dict, endpoint: str, procs: dict[str, subprocess.Popen],
                     work: Path, health: _HealthLog) -> None:
    """The recorder (``--record``), the monitor and the fusion peer (``--fusion``, once its health shows)."""
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.stand_in_model import emg_only_model

    if args.record:
        procs["recorder"] = spawn(configs["recorder"], endpoint, "record", "--out", str(work / "recorded"),
                                  "--json")
    procs["monitor"] = spawn(configs["monitor"], endpoint, "monitor", "--json", "--duration", "1e9")
    if getattr(args, "fusion", False):
        model = emg_only_model(work / "model.npz", n_channels=CHANNELS)
        procs["fusion"] = spawn(configs["fusion"], endpoint, "fusion", "--model", str(model), "--no-vision",
                                "--no-clock-sync", "--quiet", "--json")
        if not health.fusion_started.wait(120):
            raise RuntimeError("the fusion peer did not start: " + procs["fusion"].stderr.read()[-2000:])


def _replay(args: argparse.Namespace, configs: dict, endpoint: str, procs: dict[str, subprocess.Popen], work: Path,
            memory: dict, cpu: dict) -> tuple[float, float]:
    """Both devices replay the recording, sampled until they end: (the replays' start, their wall time)."""
    # device clocks start --hours + 1 h in the past, so the fusion peer (--no-clock-sync, its own monotonic
    # clock as "now") never sees a sample from the future however fast the replay; --linger: the devices
    # keep their sessions open until a back-pressured link has drained
    offset = -(args.hours + 1.0) * 3600.0 - time.monotonic()
    # both replays start at one instant (the same recording time is due at the same wall time in both):
    # at --speed 30 a 0.4 s skew between their starts would put the gaze 12 recording seconds behind the EMG
    start_at = time.monotonic() + DEVICE_START_S
    replay = ["--data", str(work / "rec"), "--speed", str(args.speed), "--wait-subscribers", "10", "--json",
              "--clock-offset", str(offset), "--linger", "5", "--start-at", str(start_at)]
    chunk_ms, gaze_per_message = message_sizes(args)
    procs["armband"] = spawn(configs["armband"], endpoint, "armband", *replay, "--chunk-ms", str(chunk_ms))
    procs["glasses"] = spawn(configs["glasses"], endpoint, "glasses", *replay, "--frames", "off",
                             "--gaze-per-message", str(gaze_per_message))
    time.sleep(max(0.0, start_at - time.monotonic()))
    t0 = time.monotonic()  # the replays' start
    _sample_until_replayed(procs, t0, args, memory, cpu)
    return t0, time.monotonic() - t0


def _stop_listeners(procs: dict[str, subprocess.Popen], counters: dict, health: _HealthLog) -> dict | None:
    """Every peer's last health, then the monitor, fusion and recorder stopped (their summaries in ``counters``):
    the recorder's summary, or None without one."""
    counters["health"] = dict(health.last)  # every peer's last health counters
    counters["monitor"] = _stop(procs["monitor"])
    if "fusion" in procs:
        counters["fusion"] = _stop(procs["fusion"])
    if "recorder" in procs:
        counters["recorder"] = _stop(procs["recorder"])
        return counters["recorder"]
    return None


def run(args: argparse.Namespace) -> dict:
    bins = args.bins or max(1, int(np.ceil(args.hours)))
    work = Path(tempfile.mkdtemp(prefix="gazegrasp-soak-"))
    n_emg, n_gaze = write_recording(work / "rec", args.hours)
    keys = Keys(user="soak")
    port = free_port()
    names = ("router", "armband", "glasses", "fusion", "recorder", "monitor", "observer")
    endpoint, configs, session_config = _profile(args.plain, work, port, names)
    procs: dict[str, subprocess.Popen] = {}
    procs["router"] = spawn(configs["router"], endpoint, "router")
    procs["router"].stdout.readline()
    wait_port(port)
    memory: dict[str, list[tuple[float, float]]] = {}
    cpu: dict[str, list[float]] = {}  # process -> [CPU s at the replay's start, CPU s at its end]
    counters: dict[str, dict] = {}
    with zenoh.open(session_config) as session:
        receiver = Receiver(session, keys)
        health = _HealthLog()
        health_sub = session.declare_subscriber(keys.health_all, health)
        _start_listeners(args, configs, endpoint, procs, work, health)
        time.sleep(1.0)
        t0, wall = _replay(args, configs, endpoint, procs, work, memory, cpu)
        sent = {}
        for name in ("armband", "glasses"):
            out, err = procs[name].communicate(timeout=30)
            sent[name] = counters[name] = supervision.last_json(out)
        t_drain = time.monotonic()
        _wait_while_catching_up(procs, receiver, health.last, sent, n_emg)
        drain_s = time.monotonic() - t_drain  # catching up after the devices ended (0 when all kept up)
        time.sleep(2.0)  # the monitor sees everyone's final health
        receiver.close()
        health_sub.undeclare()
        recorder_summary = _stop_listeners(procs, counters, health)
    _stop(procs["router"], 30)
    streams = _streams(args, receiver, sent, counters, n_emg, n_gaze, work, t0, wall, bins, health.fusion_t2c,
                       health.fusion_gaze, recorder_summary)
    if not args.keep:
        shutil.rmtree(work, ignore_errors=True)
    return _report(args, streams, memory, cpu, counters, receiver, n_emg, wall, drain_s, work)


def _report(args: argparse.Namespace, streams: dict, memory: dict, cpu: dict, counters: dict, receiver, n_emg: int,
            wall: float, drain_s: float, work: Path) -> dict:
    """The soak's result (module doc)."""
    hours_done = streams["emg"]["received_samples"] / FS / 3600
    mem = {name: memory_summary(series, args.speed, args.hours) for name, series in memory.items()}
    lost = [streams["emg"]["emg_lost_received"], streams["emg"].get("emg_lost_recorded", 0)]
    chunk_ms, gaze_per_message = message_sizes(args)
    return {"profile": "plain" if args.plain else "secure", "hours": args.hours, "speed": args.speed,
            "device_rate": args.device_rate, "chunk_ms": chunk_ms, "gaze_per_message": gaze_per_message,
            "wall_s": wall, "drain_s": drain_s, "recording_hours_replayed": hours_done,
            "fusion": bool(getattr(args, "fusion", False)), "emg_lost": max(lost), "streams": streams,
            "memory": mem, "counters": counters,
            "cpu": {name: {"cpu_s": c1 - c0, "cores": (c1 - c0) / wall if wall > 0 else None}
                    for name, (c0, c1) in cpu.items()},
            "rejected_here": receiver.rejected,
            "emg_equal": streams["emg"]["received_samples"] == n_emg and max(lost) == 0
            and streams["emg"]["received_messages"] == streams["emg"]["sent_messages"],
            **({"work_dir": str(work)} if args.keep else {})}


def _profile(plain: bool, work: Path, port: int, names: tuple[str, ...]
             ) -> tuple[str | None, dict[str, Path | None], zenoh.Config]:
    """(the router endpoint of the plain profile, each process's Zenoh config file of the secure one, this
    observer's session config)."""
    configs: dict[str, Path | None] = {d: None for d in names}
    if plain:
        endpoint = f"tcp/127.0.0.1:{port}"
        session_config = zenoh.Config()
        for k, v in (("mode", "peer"), ("connect/endpoints", [endpoint]), ("listen/endpoints", ["tcp/127.0.0.1:0"]),
                     ("scouting/multicast/enabled", False)):
            session_config.insert_json5(k, json.dumps(v))
        return endpoint, configs, session_config
    devices = parse_devices([*names[:-1], "observer:monitor"])
    dep = write_deployment(work / "certs", "soak", devices, router=f"127.0.0.1:{port}")
    configs = {d: dep.config_path(d) for d in names}
    return None, configs, zenoh.Config.from_file(str(configs["observer"]))


def _wait_while_catching_up(procs: dict[str, subprocess.Popen], receiver, last_health: dict[str, dict], sent: dict,
                            n_emg: int) -> None:
    """After the devices ended: wait while each receiver (this observer, the recorder, the fusion peer) still makes
    progress towards what was sent."""
    # a back-pressured recorder, the fusion peer (buffers on its path hold thousands of messages) or this
    # observer may still be catching up: wait while it makes progress (its counts from its 1 Hz health)
    n_sent = sent["armband"].get("sent.emg", 0)
    # (the fusion peer's health, published from its main loop, may pause while its callbacks are busy)
    for what, count, target, patience_s in (
            ("observer", lambda: len(receiver.arrays("emg")), n_sent, 10.0),
            ("observer", lambda: len(receiver.arrays("gaze")), sent["glasses"].get("sent.gaze", 0), 10.0),
            ("recorder", lambda: last_health.get("recorder", {}).get("received.emg", 0), n_sent, 10.0),
            ("fusion", lambda: last_health.get("fusion", {}).get("accepted.emg", 0), n_emg, 30.0)):
        if what not in procs and what != "observer":
            continue
        last, t_last = -1, time.monotonic()
        while count() < target and time.monotonic() - t_last < patience_s:
            if count() != last:
                last, t_last = count(), time.monotonic()
            time.sleep(0.5)


def _sample_until_replayed(procs: dict[str, subprocess.Popen], t0: float, args: argparse.Namespace,
                           memory: dict[str, list[tuple[float, float]]], cpu: dict[str, list[float]]) -> None:
    """Every process's RSS and CPU time every ``--memory-interval`` s until both device peers ended."""
    own = os.getpid()
    progress = None
    if not args.json and sys.stderr.isatty():
        # imported here, not at the top: keeps start-up fast
        from tqdm import tqdm

        progress = tqdm(total=round(args.hours * 3600 / args.speed), unit="s", desc="soak", leave=False)
    while procs["armband"].poll() is None or procs["glasses"].poll() is None:
        t = time.monotonic() - t0
        for name, pid in [*((n, p.pid) for n, p in procs.items()), ("soak_observer", own)]:
            mb = rss_mb(pid)
            if mb is not None:
                memory.setdefault(name, []).append((t, mb))
            c = cpu_s(pid)
            if c is not None:
                cpu.setdefault(name, [c, c])[1] = c
        time.sleep(args.memory_interval)
        if progress is not None:
            progress.n = min(progress.total, round(t))
            progress.refresh()
        if t > args.hours * 3600 / args.speed * 8 + 120:  # back-pressure may slow it, a hang may not
            raise RuntimeError("replay did not finish in 8x its expected wall time")
    if progress is not None:
        progress.close()


def _streams(args: argparse.Namespace, receiver, sent: dict, counters: dict, n_emg: int, n_gaze: int, work: Path,
             t0: float, wall: float, bins: int, fusion_t2c, fusion_gaze, recorder_summary: dict | None) -> dict:
    """Per stream: messages and samples sent, received (and recorded, and accepted by the fusion peer), sequence
    gaps, lateness per time bin and its trend."""
    fusion_on = bool(getattr(args, "fusion", False))
    emg, gaze = receiver.arrays("emg"), receiver.arrays("gaze")
    streams = {}
    for name, rows, total, dev in (("emg", emg, n_emg, "armband"), ("gaze", gaze, n_gaze, "glasses")):
        seq = rows[:, 3].astype(np.int64)
        lat = lateness_bins(rows, args.speed, bins)
        streams[name] = {"sent_messages": sent[dev].get(f"sent.{name}", 0), "received_messages": len(rows),
                         "recording_samples": total, "received_samples": int(rows[:, 2].sum()),
                         "seq_gaps": int(np.count_nonzero(np.diff(seq) != 1)) if len(seq) > 1 else 0,
                         "lateness": lat, "lateness_all": (lateness_bins(rows, args.speed, 1) or [{}])[0],
                         "p50_trend_ms_per_hour": trend(lat, args.hours, "p50_ms"),
                         "p99_trend_ms_per_hour": trend(lat, args.hours, "p99_ms")}
    streams["emg"]["emg_lost_received"] = n_emg - streams["emg"]["received_samples"]
    if args.record:
        # imported here, not at the top: keeps start-up fast
        from sim_sources import load_recording

        rec = load_recording(work / "recorded")
        streams["emg"]["recorded_samples"] = len(rec.emg)
        streams["emg"]["emg_lost_recorded"] = n_emg - len(rec.emg)
        streams["gaze"]["recorded_samples"] = len(rec.gaze_t)
        streams["recorder_counters"] = {k: v for k, v in recorder_summary.items() if isinstance(v, int)}
    if fusion_on:
        fh = counters["health"].get("fusion", {})  # its last health after the replay: per-stream accepted/rejected
        streams["emg"]["fusion_accepted_samples"] = fh.get("accepted.emg")
        streams["emg"]["fusion_rejected"] = {k: v for k, v in fh.items() if k.startswith("rejected.emg.") and v}
        streams["emg"]["fusion_dropped_unsynced"] = counters.get("fusion", {}).get("dropped_unsynced")
        streams["fusion_tick_to_command"] = health_latency_bins(np.frombuffer(fusion_t2c, np.float64).reshape(-1, 3),
                                                                t0, wall, bins, args.hours)
        streams["fusion_gaze_alignment"] = gaze_alignment_bins(np.frombuffer(fusion_gaze, np.float64).reshape(-1, 3),
                                                               t0, wall, bins)
    return streams


def message_sizes(args: argparse.Namespace) -> tuple[float, int]:
    """(EMG chunk length in recording ms, gaze samples per message) the device peers are started with.

    ``--device-rate`` (default): each device sends as many messages per wall second as at 1x (100 EMG chunks
    and 100 gaze messages), each carrying ``--speed`` times the recording time; ``--no-device-rate``: the 1x
    message sizes, so ``--speed`` times the devices' message rates."""
    if not args.device_rate:
        return args.chunk_ms, 1
    return args.chunk_ms * args.speed, max(1, round(args.speed))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--hours", type=float, default=1.0, help="recording hours to replay (default 1)")
    p.add_argument("--speed", type=float, default=20.0, help="replay speed (default 20: 3 min per hour)")
    p.add_argument("--chunk-ms", type=float, default=10.0, help="EMG chunk length at 1x, recording ms (default 10)")
    p.add_argument("--device-rate", action=argparse.BooleanOptionalAction, default=True,
                   help="keep the devices' 1x message rates: at --speed K each message carries K times the "
                        "recording time (default; --no-device-rate: 1x message sizes, K times as many messages)")
    p.add_argument("--bins", type=int, default=None, help="latency time bins (default: one per recording hour)")
    p.add_argument("--memory-interval", type=float, default=1.0, help="seconds between RSS samples")
    p.add_argument("--record", action="store_true", help="also run the recorder and count what it wrote")
    p.add_argument("--plain", action="store_true", help="TCP without TLS or access rules (reference)")
    p.add_argument("--fusion", action=argparse.BooleanOptionalAction, default=True,
                   help="run the fusion peer, dashboard-less (default; --no-fusion: without it). It needs ~0.8 ms "
                        "of CPU per 10 ms EMG chunk: keep --speed <= ~8 on 2 cores")
    p.add_argument("--keep", action="store_true", help="keep the temporary directory")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    args = p.parse_args(argv)
    if args.fusion and not args.device_rate and args.speed * FUSION_CPU_S_PER_CHUNK * 1e3 / args.chunk_ms > 1.0:
        print(f"soak.py: the fusion peer needs ~{FUSION_CPU_S_PER_CHUNK * 1e3:.1f} ms of CPU per "
              f"{args.chunk_ms:g} ms EMG chunk: ~{args.speed * FUSION_CPU_S_PER_CHUNK * 1e3 / args.chunk_ms:.1f} "
              f"cores at --speed {args.speed:g}; where it falls behind it back-pressures the armband and the whole "
              "session runs at its pace (longer wall time, lateness in seconds)", file=sys.stderr)
    result = run(args)
    if args.json:
        print(json.dumps(result))
        return 0 if result["emg_equal"] else 1
    print(f"soak ({result['profile']}{', fusion' if result['fusion'] else ''}): "
          f"{result['recording_hours_replayed']:.2f} recording h in {result['wall_s']:.0f} s wall (x{args.speed:g}; "
          f"then {result['drain_s']:.0f} s catching up), "
          f"EMG equal: {result['emg_equal']}, EMG samples lost: {result['emg_lost']}")
    for name, s in result["streams"].items():
        if name == "recorder_counters":
            print(f"  recorder counters: {s}")
            continue
        if name == "fusion_gaze_alignment":
            print("  fusion gaze rejected / most pending per bin: "
                  + ", ".join(f"{b['gaze_rejected']}/{b['max_gaze_pending']}" for b in s))
            continue
        if name == "fusion_tick_to_command":
            print(f"  fusion tick-to-command trend p50 {s['p50_trend_ms_per_hour']} p99 {s['p99_trend_ms_per_hour']} "
                  "ms per recording h")
            for b in s["bins"]:
                print(f"        bin {b['bin']}  p50 {b['p50_ms']:6.2f} ms  p99 {b['p99_ms']:6.2f} ms")
            continue
        rec = f", recorded {s['recorded_samples']}" if "recorded_samples" in s else ""
        print(f"  {name:5s} messages sent {s['sent_messages']} received {s['received_messages']}; samples "
              f"{s['recording_samples']} received {s['received_samples']}{rec}; seq gaps {s['seq_gaps']}")
        a = s["lateness_all"]
        if a:
            print(f"        all       n={a['n']:6d}  lateness p50 {a['p50_ms']:6.2f} ms  p99 {a['p99_ms']:6.2f} ms  "
                  f"max {a['max_ms']:7.2f} ms")
        print(f"        trend p50 {s['p50_trend_ms_per_hour']} p99 {s['p99_trend_ms_per_hour']} ms per recording h")
        for b in s["lateness"]:
            print(f"        t+{b['t_wall_s']:6.0f} s  n={b['n']:6d}  lateness p50 {b['p50_ms']:6.2f} ms  "
                  f"p99 {b['p99_ms']:6.2f} ms  max {b['max_ms']:7.2f} ms")
    for name, c in result["cpu"].items():
        print(f"  cpu {name:16s} {c['cpu_s']:7.1f} s during the replay ({c['cores']:.2f} cores)")
    for name, m in result["memory"].items():
        print(f"  rss {name:16s} {m['rss_first_mb']:7.1f} -> {m['rss_last_mb']:7.1f} MB "
              f"({m['growth_mb']:+.1f} MB, {m['growth_mb_per_recording_hour']:+.1f} MB per recording hour; per hour "
              f"{' '.join(f'{x:+.1f}' for x in m['per_hour_mb'])})")
    return 0 if result["emg_equal"] else 1


if __name__ == "__main__":
    sys.exit(main())
