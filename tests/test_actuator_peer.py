"""The actuator peer as a real process: follows commands, dwell, dead man, rejects malformed/out-of-order."""

import json
import time

import numpy as np

from edge import wire
from edge.keys import Keys
from edge.taxonomy import GRASPS
from peers.runtime.loopback import Router, open_test_session, spawn_peer, stop_peer, wait_for, wait_present

KEYS = Keys()


def _command(seq, t, grasp):
    return wire.encode_grasp(wire.GraspCommand(seq, t, grasp, GRASPS[grasp], np.zeros(len(GRASPS), np.float32),
                                               ("emg",), "test-model", {"emg": t}))


def test_actuator_follows_dwells_and_fails_safe(tmp_path):
    postures = []
    hand_log = tmp_path / "hand.jsonl"
    # the hand through the driver factory path: FACTORY(**--driver-opt), as a serial/CAN hand would be loaded
    with Router() as router, open_test_session(router.endpoint) as s:
        sub = s.declare_subscriber(KEYS.posture, lambda smp: postures.append(
            (time.monotonic(), wire.decode_posture(smp.payload.to_bytes()))))
        proc = spawn_peer("actuator", "--deadman", "0.4", "--dwell", "0.3", "--json",
                          "--driver", "peers.actuator:SimulatedHand", "--driver-opt", f"log_path={hand_log}",
                          endpoint=router.endpoint)
        try:
            wait_present(s, "actuator", 15, KEYS)
            time.sleep(0.3)
            pub = s.declare_publisher(KEYS.grasp)
            t = time.monotonic()
            seq = 0

            def send(grasp, duration, period=0.01):
                nonlocal seq
                end = time.monotonic() + duration
                while time.monotonic() < end:
                    seq += 1
                    pub.put(_command(seq, time.monotonic(), grasp))
                    time.sleep(period)

            send(3, 0.1)
            send(5, 0.5)  # the change to 5 waits for the dwell since the change to 3
            t_last_sent = time.monotonic()
            for bad in (b"", b"\x00garbage", _command(999, 1.0, 2)[:-4]):
                pub.put(bad)
            pub.put(_command(10**6, t - 100.0, 7))  # out of order (older than the newest accepted)
            time.sleep(0.05)
            # silence: dead man must bring the hand to rest
            wait_for(lambda: postures and postures[-1][1].reason == "deadman", 3, what="dead man")
        finally:
            assert stop_peer(proc) == 0
            sub.undeclare()
    summary = json.loads(proc.stdout.read().strip().splitlines()[-1])
    seqs = [(p.grasp, p.reason) for _, p in postures]
    assert seqs[-3:] == [(3, "command"), (5, "command"), (0, "deadman")]
    change3 = next(ts for ts, p in postures if p.grasp == 3)
    change5 = next(ts for ts, p in postures if p.grasp == 5)
    assert change5 - change3 >= 0.28  # minimum dwell (measured at the subscriber)
    t_dead = postures[-1][0]
    assert 0.35 < t_dead - t_last_sent < 0.8  # dead man 0.4 s (+ tick and transport)
    assert summary["malformed"] == 3 and summary["out_of_order"] == 1 and summary["deadman_trips"] == 1
    assert summary["final_grasp"] == 0
    logged = [json.loads(line)["grasp"] for line in hand_log.read_text().splitlines()]
    assert logged[-3:] == [3, 5, 0] and logged[-1] == summary["final_grasp"]
