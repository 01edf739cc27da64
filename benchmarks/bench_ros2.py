"""What ROS 2 publishing adds to the actuator's path (goal: <= 0.5 ms p50).

    python3 benchmarks/bench_ros2.py [--json] [--messages 3000] [--paced 1000]

1. per message: the actuator's own posture publish (``edge.wire`` msgpack + Zenoh put) against the ROS 2 side of
   the same event: ``std_msgs/msg/String`` CDR + rmw_zenoh attachment + put, and ``sensor_msgs/msg/JointState``
   (six joints) CDR + attachment + put, each through :class:`peers.ros2.Ros2Bridge`'s publish path (lock, sequence
   number, put). A subscriber session is connected so every put goes out on the loopback link. Per-call wall time
   p50 / p99 and the CPU time per call, rounds interleaved, ratios to the posture publish (same run).
2. added latency: a session plays the actuator (puts postures, paced at 200 Hz), a second runs the ROS 2 bridge, a
   third observes both the posture key and the rmw_zenoh ``posture`` topic; for each posture, ROS 2 arrival minus
   posture arrival at the observer (one process: one clock): p50 / p99. This is what a ROS 2 listener waits on top
   of what any subscriber of the actuator waits.

The machine may be shared: compare the figures of one run (ratios), not runs with each other.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from pathlib import Path

import numpy as np
import zenoh

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from edge import wire  # noqa: E402
from edge.keys import Keys  # noqa: E402
from edge.ros2 import node  # noqa: E402
from peers.ros2 import Ros2Bridge, Ros2Options  # noqa: E402
from peers.runtime.session import ZenohOptions  # noqa: E402
from peers.runtime.stats import StreamStats  # noqa: E402
from peers.runtime.supervision import free_port  # noqa: E402

KEYS = Keys(user="bench")


def _session(listen: str | None = None, connect: str | None = None) -> zenoh.Session:
    opts = ZenohOptions(mode="peer", listen=(listen,) if listen else (), connect=(connect,) if connect else (),
                        multicast_scouting=False)
    return zenoh.open(opts.to_config())


def _options() -> Ros2Options:
    return Ros2Options(domain=0, namespace="/gazegrasp", node_name="gazegrasp", feedback_topic=None, depth=10)


def _pct(values: list[float]) -> dict[str, float]:
    a = np.asarray(values) * 1e6
    return {"p50_us": float(np.percentile(a, 50)), "p99_us": float(np.percentile(a, 99))}


def bench_per_message(n: int) -> dict:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    with _session(listen=endpoint) as pub_s, _session(connect=endpoint) as sub_s:
        counts = {"posture": 0, "ros2": 0}
        subs = [sub_s.declare_subscriber(KEYS.posture, lambda _s: counts.__setitem__("posture", counts["posture"] + 1)),
                sub_s.declare_subscriber("0/gazegrasp/**", lambda _s: counts.__setitem__("ros2", counts["ros2"] + 1))]
        bridge = Ros2Bridge(pub_s, KEYS, _options().layout(str(pub_s.zid())), StreamStats())
        for topic, p in bridge.publications.items():
            bridge.publishers[topic] = pub_s.declare_publisher(p.keyexpr)
        posture_pub = pub_s.declare_publisher(KEYS.posture)
        deadline = time.monotonic() + 10
        while (counts["posture"] == 0 or counts["ros2"] == 0) and time.monotonic() < deadline:
            posture_pub.put(wire.encode_posture(wire.PostureEvent(time.monotonic(), 1, "tripod", "command", 0)))
            bridge.publish("posture", node.string_message("tripod"))
            time.sleep(0.01)  # (warm-up only: until both links are matched)
        targets = [10.0, 20.0, 30.0, 40.0, 50.0, 60.0]
        cases = {
            "posture_msgpack_put": lambda i: posture_pub.put(wire.encode_posture(
                wire.PostureEvent(time.monotonic(), 3, "tripod", "command", i))),
            "ros2_string_cdr_put": lambda i: bridge.publish("posture", node.string_message("tripod")),
            "ros2_joint_state_cdr_put": lambda i: bridge.publish("hand/joint_targets", node.targets_joint_state(
                time.time_ns(), targets)),
        }
        wall = {k: [] for k in cases}
        cpu = dict.fromkeys(cases, 0.0)
        rounds = 10
        for r in range(rounds):
            for name, fn in cases.items():
                c0 = time.process_time()
                for i in range(n // rounds):
                    t0 = time.perf_counter()
                    fn(r * n + i)
                    wall[name].append(time.perf_counter() - t0)
                cpu[name] += time.process_time() - c0
        for s in subs:
            s.undeclare()
        out = {name: {**_pct(w), "cpu_us": cpu[name] / len(w) * 1e6} for name, w in wall.items()}
        base = out["posture_msgpack_put"]
        for name in ("ros2_string_cdr_put", "ros2_joint_state_cdr_put"):
            out[name]["ratio_p50_to_posture"] = out[name]["p50_us"] / base["p50_us"]
            out[name]["ratio_cpu_to_posture"] = out[name]["cpu_us"] / base["cpu_us"]
        out["delivered"] = dict(counts)
        return out


def bench_added_latency(n: int, rate_hz: float = 200.0) -> dict:
    router_ep = f"tcp/127.0.0.1:{free_port()}"
    with _session(listen=router_ep) as act_s, _session(connect=router_ep) as bridge_s, \
            _session(connect=router_ep) as obs_s:
        bridge = Ros2Bridge(bridge_s, KEYS, _options().layout(str(bridge_s.zid())), StreamStats()).start()
        lock = threading.Lock()
        posture_at: dict[int, float] = {}
        ros_at: list[float] = []
        ros_seen = threading.Event()

        def on_posture(sample) -> None:
            ev = wire.decode_posture(sample.payload.to_bytes())
            with lock:
                posture_at[ev.command_seq] = time.perf_counter()

        def on_ros(_sample) -> None:
            with lock:
                ros_at.append(time.perf_counter())
            ros_seen.set()

        subs = [obs_s.declare_subscriber(KEYS.posture, on_posture),
                obs_s.declare_subscriber(bridge.publications["/gazegrasp/posture"].keyexpr, on_ros)]
        pub = act_s.declare_publisher(KEYS.posture)
        seq = 0
        deadline = time.monotonic() + 10
        while not ros_seen.is_set() and time.monotonic() < deadline:  # until the whole chain is matched
            seq += 1
            pub.put(wire.encode_posture(wire.PostureEvent(time.monotonic(), 1, "tripod", "command", seq)))
            ros_seen.wait(0.02)
        time.sleep(0.2)
        with lock:
            posture_at.clear()
            ros_at.clear()
        first = seq + 1
        period = 1.0 / rate_hz
        t_next = time.perf_counter()
        for i in range(n):
            t_next += period
            while time.perf_counter() < t_next:
                time.sleep(max(0.0, t_next - time.perf_counter() - 0.0005))
            pub.put(wire.encode_posture(wire.PostureEvent(time.monotonic(), 1, "tripod", "command", first + i)))
        time.sleep(0.5)
        for s in subs:
            s.undeclare()
        bridge.stop()
        with lock:
            # the ROS samples arrive in posture order (one publisher, one link): pair them in order
            order = [posture_at[k] for k in sorted(posture_at)]
            pairs = list(zip(order, ros_at, strict=False))
        added = [r - p for p, r in pairs]
        return {"postures": n, "received_posture": len(posture_at), "received_ros2": len(ros_at),
                "added_latency": _pct(added)}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--messages", type=int, default=3000, help="messages per case (part 1)")
    ap.add_argument("--paced", type=int, default=1000, help="paced postures (part 2)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    result = {"load_avg_1min_before": os.getloadavg()[0], "per_message": bench_per_message(args.messages),
              "added_latency": bench_added_latency(args.paced), "load_avg_1min_after": os.getloadavg()[0]}
    if args.json:
        print(json.dumps(result, indent=1))
        return 0
    pm = result["per_message"]
    print(f"load average (1 min): {result['load_avg_1min_before']:.2f} before, "
          f"{result['load_avg_1min_after']:.2f} after (shared machine)")
    print("per message (wall p50 / p99, CPU per call):")
    for name in ("posture_msgpack_put", "ros2_string_cdr_put", "ros2_joint_state_cdr_put"):
        r = pm[name]
        ratio = f"  x{r['ratio_p50_to_posture']:.2f} p50, x{r['ratio_cpu_to_posture']:.2f} CPU of the posture publish" \
            if "ratio_p50_to_posture" in r else ""
        print(f"  {name:26s} {r['p50_us']:7.1f} / {r['p99_us']:7.1f} us, {r['cpu_us']:6.1f} us CPU{ratio}")
    al = result["added_latency"]
    print(f"added latency posture -> ROS 2 topic over the posture itself ({al['received_ros2']}/{al['postures']} "
          f"received): p50 {al['added_latency']['p50_us']:.0f} us, p99 {al['added_latency']['p99_us']:.0f} us "
          f"(goal p50 <= 500 us)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
