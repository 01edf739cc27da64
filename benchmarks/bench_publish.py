"""What a grasp command's put costs the fusion peer, with and without Zenoh's ``express`` flag.

    python3 benchmarks/bench_publish.py [--rounds 300] [--json]

Two peer sessions on loopback (multicast scouting off, one explicit TCP endpoint): one publishes 120-byte
payloads (a grasp command's size) on a REAL_TIME, BLOCK publisher, the other subscribes. Every 10 ms it puts
either one message (a live 1x tick: one command per 10 ms EMG chunk) or a burst of 30 (a 300 ms chunk: a delayed
burst or an accelerated replay), once with ``express=True`` and once with ``express=False`` (Zenoh batches
messages only while its link is busy). Prints, per case, the caller's time per put (median over rounds, us) and
the put-to-callback latency (p50 / p99 ms; one process, one monotonic clock) and the express / batched ratio of
the put cost (same run).
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import zenoh  # noqa: E402

from peers.runtime.loopback import free_port  # noqa: E402

PAYLOAD_BYTES = 120
KEY = "bench/publish"


def _config(listen: str | None = None, connect: str | None = None) -> zenoh.Config:
    c = zenoh.Config()
    c.insert_json5("mode", '"peer"')
    c.insert_json5("scouting/multicast/enabled", "false")
    for key, ep in (("listen/endpoints", listen), ("connect/endpoints", connect)):
        if ep:
            c.insert_json5(key, json.dumps([ep]))
    return c


def measure(pub_session: zenoh.Session, arrivals: list[float], express: bool, burst: int, rounds: int) -> dict:
    pub = pub_session.declare_publisher(KEY, priority=zenoh.Priority.REAL_TIME,
                                        congestion_control=zenoh.CongestionControl.BLOCK, express=express)
    time.sleep(0.3)
    arrivals.clear()
    cost = []
    pad = b"x" * (PAYLOAD_BYTES - 8)
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(burst):
            pub.put(struct.pack("d", time.perf_counter()) + pad)
        cost.append((time.perf_counter() - t) / burst)
        time.sleep(0.01)
    time.sleep(0.3)
    pub.undeclare()
    lat = np.asarray(arrivals) * 1e3
    return {"express": express, "burst": burst, "put_us": float(np.median(cost) * 1e6),
            "latency_ms_p50": float(np.percentile(lat, 50)), "latency_ms_p99": float(np.percentile(lat, 99)),
            "received": len(lat), "sent": burst * rounds}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--rounds", type=int, default=300, help="10 ms rounds per case")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.rounds < 10:
        print("--rounds: at least 10", file=sys.stderr)
        return 2
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    a = zenoh.open(_config(listen=endpoint))
    b = zenoh.open(_config(connect=endpoint))
    arrivals: list[float] = []
    sub = b.declare_subscriber(KEY, lambda s: arrivals.append(
        time.perf_counter() - struct.unpack("d", s.payload.to_bytes()[:8])[0]))
    time.sleep(1.0)
    cases = [measure(a, arrivals, express, burst, args.rounds) for burst in (1, 30) for express in (True, False)]
    sub.undeclare()
    ratios = {f"burst_{burst}": next(c["put_us"] for c in cases if c["burst"] == burst and c["express"])
              / next(c["put_us"] for c in cases if c["burst"] == burst and not c["express"]) for burst in (1, 30)}
    out = {"cases": cases, "put_cost_express_over_batched": ratios}
    if args.json:
        print(json.dumps(out))
    else:
        for c in cases:
            print(f"burst {c['burst']:2d} express {c['express']!s:5}: put {c['put_us']:6.1f} us, latency p50 "
                  f"{c['latency_ms_p50']:.3f} ms p99 {c['latency_ms_p99']:.3f} ms ({c['received']}/{c['sent']})")
        print("put cost express / batched:", {k: round(v, 2) for k, v in ratios.items()})
    b.close()
    a.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
