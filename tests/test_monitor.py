"""The monitor as a real process: presence (leave and return), rates, clocks, grasp, rejections."""

import json
import os

import numpy as np

from edge import wire
from edge.keys import Keys
from peers.monitor import render
from peers.runtime import loopback
from peers.runtime.loopback import (
    HealthWatch,
    Router,
    matched_publisher,
    open_test_session,
    spawn_peer,
    stop_peer,
    wait_absent,
    wait_present,
)

loopback.PEER_ENV["PYTHONPATH"] = os.pathsep.join(
    [os.path.dirname(__file__), loopback.PEER_ENV.get("PYTHONPATH", "")])
KEYS = Keys()


def test_monitor_snapshot_shows_everything():
    with Router() as router:
        arm_args = ("--driver", "replay_fixtures:armband", "--clock-offset", "2.5", "--linger", "30")
        arm = spawn_peer("armband", *arm_args, endpoint=router.endpoint)
        monitor = spawn_peer("monitor", "--json", "--duration", "120", endpoint=router.endpoint)
        with open_test_session(router.endpoint) as s, HealthWatch(s, KEYS) as health:
            wait_present(s, {"monitor", "armband"}, 15, KEYS)
            # streaming to the monitor, which ran a whole clock burst (8 probes) on it
            health.wait_counts("armband", {"sent.emg": 100, "received.clock": 8})
            arm.kill()  # leave ...
            arm.wait()
            wait_absent(s, "armband", 15, KEYS)
            health.forget("armband")
            arm = spawn_peer("armband", *arm_args, endpoint=router.endpoint)  # ... and return
            emg = matched_publisher(s, KEYS.emg)  # the monitor's subscriptions have reached this session
            for bad in (b"junk", wire.encode_gaze(wire.GazeSamples(0, np.zeros(1), np.zeros((1, 2)),
                                                                   np.ones(1, bool)))):
                emg.put(bad)
            s.put(KEYS.grasp, wire.encode_grasp(wire.GraspCommand(1, 5.0, 2, "medium_wrap", np.zeros(11),
                                                                  ("emg", "cnn"), "m", {})))
            s.put(KEYS.health("fusion"), wire.encode_health(wire.Health("fusion", 1.0, 1.0, "degraded",
                                                                        {"rejected.gaze": 4}, {}, "no gaze")))
            wait_present(s, "armband", 15, KEYS)  # its return
            # a clock burst of the new armband, its data, the health messages
            health.wait_counts("armband", {"sent.emg": 100, "received.clock": 8})
            stop_peer(monitor)  # SIGINT: the monitor prints its snapshot and exits
            out, err = monitor.stdout.read(), monitor.stderr.read()
        stop_peer(arm)
    assert monitor.returncode == 0, err[-2000:]
    snap = json.loads(out.strip().splitlines()[-1])
    arm_events = [e["event"] for e in snap["presence_events"] if e["device"] == "armband"]
    assert arm_events[:3] == ["join", "leave", "join"]
    assert snap["peers"]["armband"]["present"] is True
    emg = snap["streams"]["armband/emg"]
    assert emg["received"] > 100 and emg["rejected"] == 2 and emg["gaps"] >= 1  # restart: seq back to 0
    assert snap["rejected"]["monitor"]["armband/emg"]["rejected"] == 2
    assert snap["rejected"]["peers"]["fusion"] == {"rejected.gaze": 4}
    assert snap["peers"]["fusion"]["health"]["status"] == "degraded"
    assert snap["grasp"]["name"] == "medium_wrap" and snap["grasp"]["cues"] == ["emg", "cnn"]
    clock = snap["clocks"]["armband"]
    assert clock["ready"] and clock["bursts"] >= 1
    text = render(snap, KEYS.base)
    assert "armband" in text and "medium_wrap" in text and "REJECTED" in text
