"""Latency of the glasses drivers: device sample sent -> gaze received on Zenoh, beside the bare library's delivery.

For each source (our Tobii Pro Glasses 2 protocol simulator over UDP, our Pupil Capture ZMQ simulator, a pylsl
outlet) the same samples go at the same time to (a) a bare receiver in this process (a plain UDP socket after a
keep-alive / a plain ZMQ SUB socket / a plain pylsl inlet with ``pull_chunk(min_samples=1)``) and (b) the real
``gazegrasp glasses --driver ...`` peer process, whose ``P/U/glasses/gaze`` this process subscribes to over a
loopback router. Latency = receive time - send time (both ``time.monotonic()`` of this host). The gazegrasp
figure therefore includes one Zenoh hop through the router to the subscriber (an upper bound of "sample ->
put"); the difference to the bare figure is what the driver, the peer and that hop add.

Usage: ``python benchmarks/bench_glasses_drivers.py [--n 1000] [--rate 200] [--json]``
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import sys
import threading
import time
import uuid
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import msgpack  # noqa: E402

from edge import wire  # noqa: E402
from edge.keys import Keys  # noqa: E402
from sim_sources.devices.glasses import PupilCoreSim, TobiiG2Sim  # noqa: E402

KEYS = Keys()


class GazeArrivals:
    """Zenoh subscriber recording the arrival time of every gaze sample, in order."""

    def __init__(self, session) -> None:
        self.times: list[float] = []
        self._lock = threading.Lock()
        self.sub = session.declare_subscriber(KEYS.gaze, self._on)

    def _on(self, sample) -> None:
        now = time.monotonic()
        msg = wire.decode_gaze(sample.payload.to_bytes())
        with self._lock:
            self.times += [now] * len(msg.t)

    def count(self) -> int:
        with self._lock:
            return len(self.times)

    def reset(self) -> None:
        with self._lock:
            self.times.clear()


def _warm_up(n: int, rate: float, send, arrivals: GazeArrivals, bare_got: list) -> None:
    """1 s of samples nobody measures: connection set-up and LSL's first clock-sync estimate (its first
    samples wait for it, ~0.7 s) are start-up costs, not per-sample latency."""
    _pace(n, rate, send)
    _wait(lambda: arrivals.count() >= n and len(bare_got) >= n, 10)
    time.sleep(0.2)
    arrivals.reset()
    bare_got.clear()


def _stats(sent: list[float], got: list[float]) -> dict:
    n = min(len(sent), len(got))
    lat = (np.asarray(got[:n]) - np.asarray(sent[:n])) * 1e3
    return {"n": n, "lost": len(sent) - len(got), "p50_ms": float(np.percentile(lat, 50)),
            "p99_ms": float(np.percentile(lat, 99))}


def _peer(endpoint: str, driver: str, opts: dict):
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import spawn_peer

    args = ["--driver", driver, "--frames", "off"]
    for k, v in opts.items():
        args += ["--driver-opt", f"{k}={v}"]
    return spawn_peer("glasses", *args, endpoint=endpoint)


def _pace(n: int, rate: float, send) -> list[float]:
    sent = []
    start = time.monotonic()
    for i in range(n):
        due = start + i / rate
        time.sleep(max(0.0, due - time.monotonic()))
        sent.append(send(i))
    return sent


def _wait(pred, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while not pred() and time.monotonic() < deadline:
        time.sleep(0.01)


def bench_tobii(endpoint: str, session, n: int, rate: float) -> dict:
    sim = TobiiG2Sim()
    bare = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    bare.settimeout(0.1)
    bare.sendto(json.dumps({"type": "live.data.unicast", "key": str(uuid.uuid4()), "op": "start"}).encode(),
                ("127.0.0.1", sim.port))
    bare_got: list[float] = []
    stop = threading.Event()

    def recv() -> None:
        while not stop.is_set():
            try:
                data = bare.recv(65536)
            except (TimeoutError, OSError):
                continue
            now = time.monotonic()
            if b'"gp"' in data:
                json.loads(data)  # what a bare client does with the datagram
                bare_got.append(now)

    threading.Thread(target=recv, daemon=True).start()
    arrivals = GazeArrivals(session)
    proc = _peer(endpoint, "tobii-g2", {"host": "127.0.0.1", "port": sim.port, "video": "off"})
    try:
        _wait(lambda: len(sim.data_clients) >= 2, 20)
        time.sleep(0.5)
        _warm_up(int(rate), rate, lambda i: sim.send_gaze(0.5, 0.5)[1], arrivals, bare_got)
        sent = _pace(n, rate, lambda i: sim.send_gaze(0.5, 0.5)[1])
        _wait(lambda: arrivals.count() >= n and len(bare_got) >= n, 10)
    finally:
        # imported here, not at the top: keeps start-up fast
        from peers.runtime.loopback import stop_peer

        stop_peer(proc)
        stop.set()
        arrivals.sub.undeclare()
        sim.close()
        bare.close()
    return {"bare_udp": _stats(sent, bare_got), "gazegrasp": _stats(sent, arrivals.times)}


def bench_pupil(endpoint: str, session, n: int, rate: float) -> dict:
    # imported here, not at the top: keeps start-up fast
    import zmq

    from peers.runtime.loopback import free_port, stop_peer

    remote = free_port()
    sim = PupilCoreSim(remote)
    ctx = zmq.Context()
    sub = ctx.socket(zmq.SUB)
    sub.connect(f"tcp://127.0.0.1:{sim.sub_port}")
    sub.setsockopt_string(zmq.SUBSCRIBE, "gaze.")
    bare_got: list[float] = []
    stop = threading.Event()

    def recv() -> None:
        while not stop.is_set():
            if sub.poll(100):
                parts = sub.recv_multipart()
                now = time.monotonic()
                msgpack.unpackb(parts[1])
                bare_got.append(now)

    reader = threading.Thread(target=recv, daemon=True)
    reader.start()
    arrivals = GazeArrivals(session)
    proc = _peer(endpoint, "pupil-core", {"host": "127.0.0.1", "port": remote, "frames": "no"})
    try:
        _wait(lambda: sim.subscriptions.count(b"gaze.") >= 2, 20)
        time.sleep(0.5)
        _warm_up(int(rate), rate, lambda i: sim.send_gaze(0.5, 0.5, 0.9)[1], arrivals, bare_got)
        sent = _pace(n, rate, lambda i: sim.send_gaze(0.5, 0.5, 0.9)[1])
        _wait(lambda: arrivals.count() >= n and len(bare_got) >= n, 10)
    finally:
        stop_peer(proc)
        stop.set()
        reader.join(timeout=2)
        arrivals.sub.undeclare()
        sub.close(0)
        ctx.term()
        sim.close()
    return {"bare_zmq": _stats(sent, bare_got), "gazegrasp": _stats(sent, arrivals.times)}


def bench_lsl(endpoint: str, session, n: int, rate: float) -> dict:
    # imported here, not at the top: keeps start-up fast
    import pylsl

    from peers.runtime.loopback import stop_peer

    name = f"bench_gaze_{uuid.uuid4().hex[:8]}"
    info = pylsl.StreamInfo(name, "Gaze", 3, rate, pylsl.cf_double64, name)
    chans = info.desc().append_child("channels")
    for label in ("confidence", "norm_pos_x", "norm_pos_y"):
        chans.append_child("channel").append_child_value("label", label)
    outlet = pylsl.StreamOutlet(info)
    inlet = pylsl.StreamInlet(pylsl.resolve_bypred(f"name='{name}'", 1, 10)[0],
                              processing_flags=pylsl.proc_clocksync | pylsl.proc_threadsafe)
    inlet.open_stream(timeout=5)
    bare_got: list[float] = []
    stop = threading.Event()

    def recv() -> None:
        while not stop.is_set():
            _, stamps = inlet.pull_chunk(timeout=0.1, min_samples=1)
            now = time.monotonic()
            bare_got.extend([now] * len(stamps))

    threading.Thread(target=recv, daemon=True).start()
    arrivals = GazeArrivals(session)
    proc = _peer(endpoint, "lsl", {"name": name})
    try:
        time.sleep(3.0)  # the peer resolves and opens its inlet

        def send(i: int) -> float:
            t = time.monotonic()
            outlet.push_sample([0.9, 0.5, 0.5], pylsl.local_clock())
            return t
        _warm_up(int(rate), rate, send, arrivals, bare_got)
        sent = _pace(n, rate, send)
        _wait(lambda: arrivals.count() >= n and len(bare_got) >= n, 10)
    finally:
        stop_peer(proc)
        stop.set()
        arrivals.sub.undeclare()
    return {"bare_pylsl": _stats(sent, bare_got), "gazegrasp": _stats(sent, arrivals.times)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=1000, help="samples per source (default 1000)")
    ap.add_argument("--rate", type=float, default=200.0, help="samples per second (default 200)")
    ap.add_argument("--sources", default="tobii-g2,pupil-core,lsl")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    os.environ.setdefault("LSLAPICFG", str(Path(__file__).resolve().parents[1] / "tests" / "lsl_api.cfg"))
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.loopback import Router, open_test_session

    benches = {"tobii-g2": bench_tobii, "pupil-core": bench_pupil, "lsl": bench_lsl}
    results = {}
    with Router() as router, open_test_session(router.endpoint) as session:
        for name in args.sources.split(","):
            results[name] = benches[name](router.endpoint, session, args.n, args.rate)
    for name, r in results.items():
        bare_key = next(k for k in r if k != "gazegrasp")
        b, g = r[bare_key], r["gazegrasp"]
        r["added_p50_ms"] = g["p50_ms"] - b["p50_ms"]
        if not args.json:
            print(f"{name:<11} {bare_key:<11} p50 {b['p50_ms']:.3f} ms p99 {b['p99_ms']:.3f} ms (lost {b['lost']}) | "
                  f"gazegrasp p50 {g['p50_ms']:.3f} ms p99 {g['p99_ms']:.3f} ms (lost {g['lost']}) | "
                  f"added p50 {r['added_p50_ms']:.3f} ms")
    if args.json:
        print(json.dumps(results))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
