"""The Ability Hand driver: command received -> first byte on the serial line, and the actuator peer's CPU.

    python3 benchmarks/bench_hand.py [--changes 200] [--seconds 10] [--json]

No hardware: the hand is the pty simulator (sim_sources/ability_hand_sim.py) in its own process, which stamps the
arrival of every frame's first byte with ``time.monotonic()`` (the system-wide clock, so its times compare with
this process's). Two parts, each beside the default ``SimulatedHand`` in the same run:

1. ``latency``: the actuator's own code (:class:`peers.actuator.Actuator`, a real Zenoh session on a loopback
   router) in this process with the Ability Hand driver, commands published here alternating between a joint
   posture (rest) and built-in grips (dwell 0, so every command is a change). ``received_to_first_byte`` =
   the command's receipt time in the actuator's subscriber (``Received.t``, before decoding) -> the first byte
   of its frame at the simulator (the exit-API + grip frames for a grip, the first position frame for rest:
   while a grip runs only read-only polls go out, so that frame is the command's; the simulator's read, so its
   process's wake-up is included). ``received_to_write_returned``: -> the driver's ``write`` of that frame
   returned (the bytes are in the tty's kernel buffer, which a UART sends at once). Goal p99 <= 2 ms. Beside it,
   a second Actuator (another user's keys) with the ``SimulatedHand`` receives the same commands:
   ``received_to_simulated_hand`` = receipt -> its ``set_posture`` returned (the JSON log line written).
2. ``cpu``: ``gazegrasp actuator --driver ability-hand`` as a process, 100 Hz command stream (as the fusion
   peer sends), feedback at the driver's default 60 Hz: the process's CPU time over the window / wall time (100 % =
   one core; goal <= 5 %) and the feedback rate a subscriber here received (goal >= 50 Hz); beside it the same
   command stream to ``gazegrasp actuator`` with the SimulatedHand, measured in the same window.

The machine may be shared (other processes compete for the cores): read the ratios, which are same-run.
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
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from benchmarks.bench_dashboard import _cpu_s  # noqa: E402
from edge import ability_hand as ah  # noqa: E402
from edge import wire  # noqa: E402
from edge.actuator_logic import ActuatorLogic, ActuatorParams  # noqa: E402
from edge.keys import Keys  # noqa: E402
from edge.taxonomy import GRASPS  # noqa: E402
from peers.actuator import Actuator, SimulatedHand  # noqa: E402
from peers.drivers import create_driver  # noqa: E402
from peers.runtime.session import ZenohOptions, open_session  # noqa: E402
from peers.runtime.stats import StreamStats  # noqa: E402
from peers.runtime.supervision import free_port, loopback_flags, peer_env, spawn, stop_process, wait_port, wait_present  # noqa: E402

GRIPS = (1, 2, 7, 8)  # medium_wrap (power), lateral (key), prismatic_pinch (pinch), index_finger_extension (point)
HAND_KEYS, SIM_KEYS = Keys(user="bench-hand"), Keys(user="bench-sim")


class SimProcess:
    """The pty simulator as a subprocess (``python -m sim_sources.ability_hand_sim``)."""

    def __init__(self, link: Path) -> None:
        self.proc = subprocess.Popen([sys.executable, "-m", "sim_sources.ability_hand_sim", "--link", str(link)],
                                     stdout=subprocess.PIPE, text=True, cwd=ROOT,
                                     env={**os.environ, "PYTHONPATH": str(ROOT)})
        self.port = json.loads(self.proc.stdout.readline())["port"]

    def stop(self) -> dict:
        self.proc.send_signal(signal.SIGTERM)
        out, _ = self.proc.communicate(timeout=20)
        return json.loads(out.strip().splitlines()[-1])


def _command(seq: int, grasp: int) -> bytes:
    t = time.monotonic()
    return wire.encode_grasp(wire.GraspCommand(seq, t, grasp, GRASPS[grasp], np.zeros(len(GRASPS), np.float32),
                                               ("emg",), "bench", {"emg": t}))


def _pct(values, q):
    return round(float(np.percentile(values, q)) * 1e3, 3) if len(values) else None


def _stats(values) -> dict:
    over = round(float(np.mean(np.asarray(values) > 2e-3)), 3) if len(values) else None
    return {"n": len(values), "p50_ms": _pct(values, 50), "p99_ms": _pct(values, 99), "max_ms": _pct(values, 100),
            "share_over_2ms": over}


def bench_latency(endpoint: str, changes: int, tmp: Path) -> dict:
    sim = SimProcess(tmp / "ttyLAT")
    received: dict[str, list[tuple[float, int]]] = {"hand": [], "sim": []}
    sim_done: list[tuple[float, float]] = []

    class TimedHand(SimulatedHand):
        def set_posture(self, grasp: int, name: str) -> None:
            super().set_posture(grasp, name)
            sim_done.append((time.monotonic(), grasp))

    params = ActuatorParams(deadman_s=2.0, min_dwell_s=0.0, max_age_s=1.0)
    driver = create_driver("hand", "ability-hand", {"port": sim.port}, context={"safe_grasp": (0, "rest")})
    writes: list[tuple[float, int]] = []
    write = driver._write_locked

    def timed_write(frames: bytes) -> None:  # the bytes handed to the tty (its kernel buffer: on the line)
        write(frames)
        writes.append((time.monotonic(), ah.unstuff(frames.split(b"\x7e")[1])[1]))

    driver._write_locked = timed_write
    session = open_session(ZenohOptions.loopback(endpoint, "peer"))
    actuators = []
    try:
        for which, keys, hand in (("hand", HAND_KEYS, driver), ("sim", SIM_KEYS, TimedHand())):
            act = Actuator(session, keys, ActuatorLogic(params), hand, StreamStats())
            inner = act._on_command

            def timed(rx, inner=inner, which=which):
                received[which].append((rx.t, rx.msg.grasp))
                inner(rx)

            act._on_command = timed
            actuators.append(act.start())
        pubs = [session.declare_publisher(k.grasp) for k in (HAND_KEYS, SIM_KEYS)]
        time.sleep(1.0)  # subscriptions matched, the hand in its safe posture
        t_start = time.monotonic()
        for i in range(changes):
            grasp = 0 if i % 2 else GRIPS[(i // 2) % len(GRIPS)]
            for pub in pubs:
                pub.put(_command(i + 1, grasp))
            time.sleep(0.04)
        time.sleep(0.3)
    finally:
        for act in actuators:
            act.stop()
        driver.close()
        session.close()
    arrivals = [(t, h) for t, h in sim.stop()["arrivals"] if t >= t_start]
    lat, lat_write = [], []
    for t_rx, grasp in received["hand"]:
        want = (ah.EXIT_API_HEADER, ah.GRIP_HEADER) if grasp else (0x10,)
        first = next((t for t, h in arrivals if t >= t_rx and h in want), None)
        if first is not None:
            lat.append(first - t_rx)
        written = next((t for t, h in writes if t >= t_rx and h in want), None)
        if written is not None:
            lat_write.append(written - t_rx)
    done = [t for t, _ in sim_done]
    sim_lat = [next((t for t in done if t >= t_rx), np.nan) - t_rx for t_rx, _ in received["sim"]]
    sim_lat = [v for v in sim_lat if np.isfinite(v)]
    out = {"received_to_first_byte": _stats(lat), "received_to_write_returned": _stats(lat_write),
           "received_to_simulated_hand": _stats(sim_lat),
           "commands": len(received["hand"]), "matched": len(lat)}
    if lat and sim_lat:
        out["p50_ratio_vs_simulated_hand"] = round(float(np.median(lat) / np.median(sim_lat)), 2)
    return out


def bench_cpu(endpoint: str, seconds: float, tmp: Path) -> dict:
    sim = SimProcess(tmp / "ttyCPU")
    env = peer_env({"RUST_LOG": "error"})
    peers = {
        "ability_hand": spawn(["actuator", *loopback_flags(endpoint, "peer"), "--user", HAND_KEYS.user,
                               "--driver", "ability-hand", "--driver-opt", f"port={sim.port}"], env=env,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
        "simulated_hand": spawn(["actuator", *loopback_flags(endpoint, "peer"), "--user", SIM_KEYS.user], env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL),
    }
    feedback: list[float] = []
    out: dict = {}
    try:
        with open_session(ZenohOptions.loopback(endpoint, "peer")) as s:
            wait_present(s, "actuator", 60, HAND_KEYS)
            wait_present(s, "actuator", 60, SIM_KEYS)
            s.declare_subscriber(HAND_KEYS.hand, lambda _smp: feedback.append(time.monotonic()))
            pubs = [s.declare_publisher(k.grasp) for k in (HAND_KEYS, SIM_KEYS)]
            stop = threading.Event()

            def commands():
                seq, t_next = 0, time.monotonic()
                while not stop.is_set():
                    seq += 1
                    grasp = 5 if (seq // 150) % 2 else 1  # a change every 1.5 s
                    for pub in pubs:
                        pub.put(_command(seq, grasp))
                    t_next += 0.01
                    time.sleep(max(0.0, t_next - time.monotonic()))

            th = threading.Thread(target=commands, daemon=True)
            th.start()
            time.sleep(2.0)  # warm up
            cpu0 = {k: _cpu_s([p.pid]) for k, p in peers.items()}
            n0, t0 = len(feedback), time.monotonic()
            time.sleep(seconds)
            cpu1 = {k: _cpu_s([p.pid]) for k, p in peers.items()}
            n1, t1 = len(feedback), time.monotonic()
            stop.set()
            th.join()
        wall = t1 - t0
        out = {f"{k}_cpu_pct": round(100.0 * (cpu1[k] - cpu0[k]) / wall, 2) for k in peers}
        out["feedback_hz"] = round((n1 - n0) / wall, 1)
        if out["simulated_hand_cpu_pct"] > 0:
            out["cpu_ratio_vs_simulated_hand"] = round(out["ability_hand_cpu_pct"] / out["simulated_hand_cpu_pct"], 2)
    finally:
        for p in peers.values():
            stop_process(p, signal.SIGINT, 15)
        sim.stop()
    return out


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--changes", type=int, default=200, help="posture changes in the latency part")
    ap.add_argument("--seconds", type=float, default=10.0, help="CPU measurement window, s")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = spawn(["router", "-l", endpoint, "--no-multicast-scouting"], env=peer_env({"RUST_LOG": "error"}),
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        wait_port(port)
        with tempfile.TemporaryDirectory() as d:
            result = {"latency": bench_latency(endpoint, args.changes, Path(d)),
                      "cpu": bench_cpu(endpoint, args.seconds, Path(d)),
                      "cores": os.cpu_count(), "load_avg_1min": round(os.getloadavg()[0], 2)}
    finally:
        stop_process(router, signal.SIGINT, 10)
    if args.json:
        print(json.dumps(result))
    else:
        lat, cpu = result["latency"], result["cpu"]
        print(f"machine: {result['cores']} cores, load average {result['load_avg_1min']} (shared: read the ratios)")
        print(f"command received -> first byte on the serial line: {lat['received_to_first_byte']} (goal p99 <= 2 ms)")
        print(f"command received -> its frame written to the tty:   {lat['received_to_write_returned']}")
        print(f"command received -> SimulatedHand done (same run):  {lat['received_to_simulated_hand']}")
        print(f"p50 ratio ability-hand / simulated hand: {lat.get('p50_ratio_vs_simulated_hand')}")
        print(f"actuator CPU with the Ability Hand (feedback {cpu['feedback_hz']} Hz, goal >= 50): "
              f"{cpu['ability_hand_cpu_pct']} % of a core (goal <= 5 %); with the SimulatedHand: "
              f"{cpu['simulated_hand_cpu_pct']} %; ratio {cpu.get('cpu_ratio_vs_simulated_hand')}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
