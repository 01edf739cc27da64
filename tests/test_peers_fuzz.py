"""Hostile payloads sent over real Zenoh to every peer input: no peer crashes, every rejection is counted."""

import os

import msgpack
import numpy as np

from edge import wire
from edge.keys import Keys
from edge.taxonomy import GRASPS
from peers.runtime import loopback
from peers.runtime.loopback import (
    HealthWatch,
    Router,
    matched_publisher,
    open_test_session,
    spawn_peer,
    stop_peer,
    wait_for,
    wait_present,
)

loopback.PEER_ENV["PYTHONPATH"] = os.pathsep.join(
    [os.path.dirname(__file__), loopback.PEER_ENV.get("PYTHONPATH", "")])
KEYS = Keys()


def hostile_payloads(valid: bytes, decoder, n_random: int = 40, seed: int = 0) -> list[bytes]:
    """Random bytes, truncations, bit flips, wrong version/kind, NaN, huge lengths — only those the decoder
    rejects (checked here), so the peers' counters must match exactly."""
    rng = np.random.default_rng(seed)
    obj = msgpack.unpackb(valid)
    out = [rng.bytes(int(rng.integers(0, 200))) for _ in range(n_random)]
    out += [valid[: int(rng.integers(0, len(valid)))] for _ in range(10)]
    for _ in range(10):
        b = bytearray(valid)
        b[int(rng.integers(0, len(b)))] ^= 0xFF
        out.append(bytes(b))
    out += [msgpack.packb({**obj, "v": 2}), msgpack.packb({**obj, "k": "emg"}), msgpack.packb([obj]),
            msgpack.packb({**obj, **{k: float("nan") for k, v in obj.items() if isinstance(v, float)}}),
            b"\xc6\xff\xff\xff\xff", b"\xdf\xff\xff\xff\xff", b"", msgpack.packb(None)]
    rejected = []
    for p in out:
        try:
            decoder(p)
        except wire.WireError:
            rejected.append(p)
    return rejected


def test_hostile_payloads_to_every_peer_input():
    with Router() as router:
        procs = {"armband": spawn_peer("armband", "--driver", "replay_fixtures:armband", "--linger", "60",
                                       endpoint=router.endpoint),
                 "glasses": spawn_peer("glasses", "--driver", "replay_fixtures:glasses", "--frames", "query",
                                       "--linger", "60", endpoint=router.endpoint),
                 "actuator": spawn_peer("actuator", "--no-fusion-clock", endpoint=router.endpoint)}
        try:
            with open_test_session(router.endpoint) as s, HealthWatch(s, KEYS) as health:
                for d in procs:
                    wait_present(s, d, 20, KEYS)
                valid_probe = wire.encode_clock_probe(wire.ClockProbe(1, 1.0))
                for d in ("armband", "glasses"):
                    wait_for(lambda d=d: [r for r in s.get(KEYS.clock(d), payload=valid_probe, timeout=1.0) if r.ok],
                             10, what=f"{d} clock")
                grasp_pub = matched_publisher(s, KEYS.grasp)  # the actuator's subscription reached us
                grasp = hostile_payloads(wire.encode_grasp(wire.GraspCommand(
                    1, 1.0, 2, GRASPS[2], np.zeros(3, np.float32))), wire.decode_grasp, seed=1)
                probe = hostile_payloads(wire.encode_clock_probe(wire.ClockProbe(1, 1.0)), wire.decode_clock_probe,
                                         seed=2)
                fq = hostile_payloads(wire.encode_frame_query(wire.FrameQuery(1.0)), wire.decode_frame_query, seed=3)
                for p in grasp:
                    grasp_pub.put(p)
                for key in (KEYS.clock("armband"), KEYS.clock("glasses")):
                    for p in probe:
                        replies = list(s.get(key, payload=p, timeout=2.0))
                        assert len(replies) == 1 and replies[0].err is not None
                for p in fq:
                    replies = list(s.get(KEYS.frame_query, payload=p, timeout=2.0))
                    assert len(replies) == 1 and replies[0].err is not None
                # still serving valid requests
                ok = list(s.get(KEYS.clock("armband"), payload=wire.encode_clock_probe(wire.ClockProbe(7, 1.0)),
                                timeout=2.0))
                assert wire.decode_clock_reply(ok[0].ok.payload.to_bytes()).id == 7
                # the health messages that carry the counters (then checked exactly)
                counters = {"actuator": health.wait_counts("actuator", {"rejected.grasp": len(grasp)}),
                            "armband": health.wait_counts("armband", {"rejected.clock": len(probe)}),
                            "glasses": health.wait_counts("glasses", {"rejected.clock": len(probe),
                                                                      "rejected.frame_query": len(fq)})}
            assert all(p.poll() is None for p in procs.values())
            assert counters["actuator"]["actuator.malformed"] == len(grasp)
            assert counters["actuator"]["rejected.grasp"] == len(grasp)
            assert counters["armband"]["rejected.clock"] == len(probe)
            assert counters["glasses"]["rejected.clock"] == len(probe)
            assert counters["glasses"]["rejected.frame_query"] == len(fq)
        finally:
            for p in procs.values():
                assert stop_peer(p) == 0
