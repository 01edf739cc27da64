"""Device drivers: device-sample -> Zenoh put latency through gazegrasp, beside the bare library's own delivery.

    python3 benchmarks/bench_drivers.py [--drivers trigno,lsl,brainflow] [--seconds 8] [--json]

For each driver, one run on loopback measures two paths from the same source at the same time (or right after
each other when the source serves one reader):
- ``library``: the device library (or plain socket) read by a minimal reader in this process, no gazegrasp:
  the sample's emission -> the moment the reader has it;
- ``put``: the real ``gazegrasp armband --driver NAME`` peer process: emission -> its Zenoh ``put`` of the
  chunk holding the sample returned (the peer's ``--release-log``; the same monotonic clock on one host);
- ``sub``: emission -> a Zenoh subscriber in this process has the chunk (adds the loopback hop).
Each figure is taken at the last sample of each chunk (the sample that lets the chunk go). ``added_p50_ms`` is
``put`` p50 minus ``library`` p50: what gazegrasp adds on top of the library (target <= 1 ms).

Sources and emission times:
- ``trigno``: our Trigno Control Utility simulator (sim_sources/devices/trigno.py, 1925.926 Hz, a block every 5 ms);
  emission = just before the block's bytes are written to the socket; library = a plain socket reader
  (command port START, EMG bytes cut into 64-byte samples) - run before the peer, the TCU serves one reader;
- ``lsl``: a pylsl StreamOutlet here (12 ch x 2 kHz, 10 ms chunks); emission = just before ``push_chunk``;
  library = a plain pylsl inlet with ``pull_chunk(min_samples=1)``, running alongside the peer's inlet;
- ``brainflow``: BrainFlow's SYNTHETIC_BOARD (250 Hz); emission = BrainFlow's own timestamp of the sample
  (wall time, moved onto the monotonic clock); library = a second synthetic board polled with
  ``get_board_data`` every 2 ms (the driver's default ``poll_ms``), alongside the peer; for the peer the
  sample time is the published one (BrainFlow's stamps dejittered onto the lower envelope, so never later).

Adding a device (e.g. glasses drivers): write ``bench_NAME(seconds, endpoint) -> {"library": [...],
"put": [...], "sub": [...]}`` (latencies in seconds) and add it to ``BENCHES``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from edge import wire  # noqa: E402
from edge.device_stream import GridClock  # noqa: E402
from edge.keys import Keys  # noqa: E402
from sim_sources.devices.trigno import TrignoSimulator  # noqa: E402

KEYS = Keys()


class PeerRun:
    """A router, the armband peer with ``driver_args`` and ``--release-log``, and a subscriber here."""

    def __init__(self, endpoint: str, *driver_args: str) -> None:
        self.endpoint, self.driver_args = endpoint, driver_args
        self.chunks: list[wire.EmgChunk] = []
        self.received: list[float] = []
        self.log = Path(tempfile.mkdtemp()) / "release.npy"
        self.measure_from = np.inf

    def __enter__(self) -> PeerRun:
        # imported here, not at the top: keeps start-up fast
        from peers.runtime.loopback import open_test_session, spawn_peer

        self.session = open_test_session(self.endpoint)
        self.sub = self.session.declare_subscriber(KEYS.emg, self._on)
        self.stderr = tempfile.TemporaryFile(mode="w+")  # not a pipe nobody reads while the peer runs
        self.proc = spawn_peer("armband", *self.driver_args, "--release-log", str(self.log), endpoint=self.endpoint,
                               stderr=self.stderr)
        return self

    def _on(self, smp) -> None:
        t = time.monotonic()
        self.chunks.append(wire.decode_emg(smp.payload.to_bytes()))
        self.received.append(t)

    def wait_first(self, timeout: float = 30.0) -> None:
        end = time.monotonic() + timeout
        while not self.chunks and time.monotonic() < end:
            time.sleep(0.01)
        if not self.chunks:
            self.stderr.seek(0)
            raise RuntimeError(f"no EMG from the armband peer: {self.stderr.read()[-2000:]}")
        time.sleep(0.5)  # connections settle; only samples emitted from now on are measured, on both paths
        self.measure_from = time.monotonic()

    def stop(self) -> np.ndarray:
        """Stop the peer; its (taken from device, put done) monotonic times per chunk, in seq order."""
        # imported here, not at the top: keeps start-up fast
        from peers.runtime.loopback import stop_peer

        stop_peer(self.proc)
        self.sub.undeclare()
        self.session.close()
        return np.load(self.log)

    def __exit__(self, *_exc) -> None:
        if self.proc.poll() is None:
            self.stop()


def _after(run: PeerRun, emitted: float | None) -> float | None:
    return emitted if emitted is not None and emitted >= run.measure_from else None


def _put_and_sub(run: PeerRun, release: np.ndarray, emitted_of: Callable[[int, wire.EmgChunk], float | None]):
    """Per chunk: put done - emission, subscriber receive - emission (seconds)."""
    put, sub = [], []
    for i, (chunk, recv) in enumerate(zip(run.chunks, run.received, strict=True)):
        if chunk.seq >= len(release):
            continue
        emitted = emitted_of(i, chunk)
        if emitted is None:
            continue
        put.append(release[chunk.seq, 1] - emitted)
        sub.append(recv - emitted)
    return put, sub


# ------------------------------------------------------------------------------------------------- trigno
def bench_trigno(seconds: float, endpoint: str) -> dict[str, list[float]]:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import free_port

    cmd_port, emg_port = free_port(), free_port()
    with TrignoSimulator(cmd_port, emg_port, fs=1925.926, seed=1) as sim:
        library = _trigno_plain_reader(sim, cmd_port, emg_port, seconds)
        with PeerRun(endpoint, "--driver", "trigno", "--driver-opt", "host=127.0.0.1", "--driver-opt",
                     f"cmd_port={cmd_port}", "--driver-opt", f"emg_port={emg_port}") as run:
            run.wait_first()
            time.sleep(seconds)
            release = run.stop()
        start = len(sim.starts) - 1
        log = np.array([(k, t) for s, k, t in sim.send_log if s == start])
        ends = np.cumsum([c.n_samples for c in run.chunks]) - 1  # the peer's samples are 0, 1, ... of its START

        def emitted(i, _chunk):
            j = np.searchsorted(log[:, 0], ends[i])  # the block that carried the chunk's last sample
            return _after(run, float(log[j, 1])) if j < len(log) else None

        put, sub = _put_and_sub(run, release, emitted)
    return {"library": library, "put": put, "sub": sub}


def _trigno_plain_reader(sim, cmd_port: int, emg_port: int, seconds: float) -> list[float]:
    """pytrigno-style: command port, START, read the EMG port; emission -> recv of each block's last sample."""
    cmd = socket.create_connection(("127.0.0.1", cmd_port))
    cmd.recv(1024)
    data = socket.create_connection(("127.0.0.1", emg_port))
    time.sleep(0.1)  # the simulator accepts the EMG connection
    cmd.sendall(b"START\r\n\r\n")
    cmd.recv(128)
    got, arrivals = 0, []  # (samples complete, monotonic)
    end = time.monotonic() + seconds + 0.5
    while time.monotonic() < end:
        n = len(data.recv(1 << 16))
        got += n
        arrivals.append((got // 64, time.monotonic()))
    cmd.sendall(b"STOP\r\n\r\n")
    cmd.close()
    data.close()
    start = len(sim.starts) - 1
    complete = np.array(arrivals)
    out = []
    for s, k, t in sim.send_log:
        if s != start or t < sim.starts[start] + 0.5:  # the same 0.5 s settling as the peer's runs
            continue
        j = np.searchsorted(complete[:, 0], k + 1)  # first read after which sample k was whole
        if j < len(complete):
            out.append(complete[j, 1] - t)
    return out


# ------------------------------------------------------------------------------------------------- lsl
def bench_lsl(seconds: float, endpoint: str) -> dict[str, list[float]]:
    # imported here, not at the top: an optional extra (lsl)
    import pylsl

    fs, n_ch = 2000.0, 12
    name = f"gg-bench-emg-{os.getpid()}"
    info = pylsl.StreamInfo(name, "EMG", n_ch, fs, pylsl.cf_float32, name)
    chans = info.desc().append_child("channels")
    for i in range(n_ch):
        c = chans.append_child("channel")
        c.append_child_value("label", f"EMG{i + 1}")
        c.append_child_value("unit", "microvolts")
    outlet = pylsl.StreamOutlet(info, 20)
    inlet = pylsl.StreamInlet(pylsl.resolve_bypred(f"name='{name}'", 1, 5.0)[0],
                              processing_flags=pylsl.proc_clocksync | pylsl.proc_threadsafe)
    inlet.open_stream(5.0)
    pushed: dict[int, float] = {}  # last sample index of each pushed chunk -> monotonic before push
    plain: dict[int, float] = {}  # sample index -> when the plain inlet had it
    stop = threading.Event()

    def plain_reader():
        while not stop.is_set():
            x, _ = inlet.pull_chunk(timeout=0.05, max_samples=1024, min_samples=1, as_numpy=True)
            t = time.monotonic()
            for k in np.asarray(x)[:, 0].astype(np.int64) if len(x) else ():
                plain[int(k)] = t

    def pusher():
        k0, t0 = 0, pylsl.local_clock()
        while not stop.is_set():
            k = np.arange(k0, k0 + 20)
            due = t0 + (k[-1] + 1) / fs
            while pylsl.local_clock() < due:
                time.sleep(0.0002)
            x = np.repeat(k[:, None].astype(np.float32), n_ch, axis=1)  # value = sample index (µV)
            pushed[int(k[-1])] = time.monotonic()
            outlet.push_chunk(x, (t0 + k / fs).tolist())
            k0 += 20

    threads = [threading.Thread(target=plain_reader, daemon=True), threading.Thread(target=pusher, daemon=True)]
    with PeerRun(endpoint, "--driver", "lsl", "--driver-opt", f"name={name}") as run:
        for t in threads:
            t.start()
        run.wait_first()
        time.sleep(seconds)
        release = run.stop()
    stop.set()
    for t in threads:
        t.join()
    keys = np.array(sorted(pushed))

    def emitted(_i, chunk):
        k_last = int(round(float(chunk.samples[-1, 0]) / 1e-6))
        j = np.searchsorted(keys, k_last)
        return _after(run, pushed[int(keys[j])]) if j < len(keys) else None

    put, sub = _put_and_sub(run, release, emitted)
    library = [plain[k] - pushed[k] for k in pushed if k in plain and pushed[k] >= run.measure_from]
    return {"library": library, "put": put, "sub": sub}


# ------------------------------------------------------------------------------------------------- brainflow
def bench_brainflow(seconds: float, endpoint: str) -> dict[str, list[float]]:
    # imported here, not at the top: keeps start-up fast
    from peers.drivers.brainflow_board import BrainFlowDriver, import_brainflow

    bf = import_brainflow()
    bid = int(bf.BoardIds.SYNTHETIC_BOARD.value)
    bf.BoardShim.disable_board_logger()
    board = bf.BoardShim(bid, bf.BrainFlowInputParams())
    board.prepare_session()
    board.start_stream()
    ts_row = bf.BoardShim.get_timestamp_channel(bid)
    library: list[tuple[float, float]] = []  # (sample time, latency)
    stop = threading.Event()
    grid = GridClock(float(bf.BoardShim.get_sampling_rate(bid)))

    def poller():
        k0 = 0
        while not stop.is_set():
            time.sleep(0.002)
            data = board.get_board_data()
            if data.shape[1]:
                now = time.monotonic()
                k = np.arange(k0, k0 + data.shape[1])
                k0 += data.shape[1]
                # the same reference as the peer's published times: the stamps on their lower envelope
                t = grid.stamp(k, data[ts_row] - BrainFlowDriver.wall_minus_monotonic())
                library.append((float(t[-1]), now - float(t[-1])))

    thread = threading.Thread(target=poller, daemon=True)
    with PeerRun(endpoint, "--driver", "brainflow", "--driver-opt", "board=SYNTHETIC_BOARD") as run:
        thread.start()
        run.wait_first()
        time.sleep(seconds)
        release = run.stop()
    stop.set()
    thread.join()
    board.stop_stream()
    board.release_session()
    put, sub = _put_and_sub(run, release, lambda _i, chunk: _after(run, float(chunk.times()[-1])))
    return {"library": [lat for t, lat in library if t >= run.measure_from], "put": put, "sub": sub}


BENCHES: dict[str, Callable[[float, str], dict[str, list[float]]]] = {
    "trigno": bench_trigno,
    "lsl": bench_lsl,
    "brainflow": bench_brainflow,
}


def summary(values: list[float]) -> dict[str, float | int | None]:
    if not values:
        return {"n": 0, "p50_ms": None, "p99_ms": None}
    v = np.asarray(values) * 1e3
    return {"n": int(len(v)), "p50_ms": round(float(np.percentile(v, 50)), 3),
            "p99_ms": round(float(np.percentile(v, 99)), 3)}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--drivers", default=",".join(BENCHES), help=f"comma-separated, of {', '.join(BENCHES)}")
    parser.add_argument("--seconds", type=float, default=8.0, help="measured seconds per driver (default 8)")
    parser.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = parser.parse_args(argv)
    names = [n.strip() for n in args.drivers.split(",") if n.strip()]
    unknown = sorted(set(names) - set(BENCHES))
    if unknown:
        parser.error(f"unknown driver(s) {', '.join(unknown)}; choose from {', '.join(BENCHES)}")
    os.environ.setdefault("LSLAPICFG", str(ROOT / "tests" / "lsl_api.cfg"))  # LSL stays on this machine
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import Router

    results = {}
    with Router() as router:
        for name in names:
            raw = BENCHES[name](args.seconds, router.endpoint)
            res = {path: summary(v) for path, v in raw.items()}
            lib, put = res["library"]["p50_ms"], res["put"]["p50_ms"]
            res["added_p50_ms"] = None if lib is None or put is None else round(put - lib, 3)
            results[name] = res
            if not args.json:
                print(f"{name:<10} library p50/p99 {lib} / {res['library']['p99_ms']} ms (n={res['library']['n']})"
                      f" | put {put} / {res['put']['p99_ms']} ms (n={res['put']['n']})"
                      f" | sub {res['sub']['p50_ms']} / {res['sub']['p99_ms']} ms"
                      f" | gazegrasp adds {res['added_p50_ms']} ms p50", flush=True)
    if args.json:
        print(json.dumps(results, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
