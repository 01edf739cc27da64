"""The actuator peer as a real process: follows commands, dwell, dead man, rejects malformed/out-of-order."""

import json
import time

import numpy as np

from edge import wire
from edge.keys import Keys
from edge.taxonomy import GRASPS
from peers.runtime.loopback import (
    Router,
    matched_publisher,
    open_test_session,
    spawn_peer,
    stop_peer,
    wait_for,
    wait_present,
)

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
            pub = matched_publisher(s, KEYS.grasp)  # the actuator's subscription reached this session
            t = time.monotonic()
            seq = 0

            def send(grasp, until, timeout=10.0, period=0.01):
                """Stream ``grasp`` commands at 100 Hz until ``until()`` (or ``timeout`` s: the test fails)."""
                nonlocal seq
                end = time.monotonic() + timeout
                while not until():
                    assert time.monotonic() < end, f"no posture change to {grasp}"
                    seq += 1
                    pub.put(_command(seq, time.monotonic(), grasp))
                    time.sleep(period)

            def moved_to(grasp):
                return lambda: postures and postures[-1][1].grasp == grasp

            send(3, moved_to(3))  # held by the dwell since the start posture, then applied
            send(5, moved_to(5))  # applied once the dwell since the change to 3 is over (checked below)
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
    # the actuator's own stamps (its monotonic clock is this process's): the dwell and the dead man are lower
    # bounds a loaded machine cannot break; their exact timing is tested with injected time in test_actuator_logic
    change3 = next(p.t for _, p in postures if p.grasp == 3)
    change5 = next(p.t for _, p in postures if p.grasp == 5)
    assert change5 - change3 >= 0.3 - 1e-6  # minimum dwell
    t_dead = postures[-1][1].t
    assert t_dead - t_last_sent > 0.35  # dead man 0.4 s after the last command received (sent <= 10 ms before)
    assert all(ts >= t_dead for ts, _ in postures[-1:])  # published after it was decided
    assert summary["malformed"] == 3 and summary["out_of_order"] == 1 and summary["deadman_trips"] == 1
    assert summary["final_grasp"] == 0
    logged = [json.loads(line)["grasp"] for line in hand_log.read_text().splitlines()]
    assert logged[-3:] == [3, 5, 0] and logged[-1] == summary["final_grasp"]
