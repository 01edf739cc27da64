"""The whole chain as real processes: grasp commands -> ``gazegrasp actuator --driver ability-hand`` (pty simulator)
-> its postures and hand feedback -> ``gazegrasp ros2`` -> ROS 2 JointState samples on the rmw_zenoh keys."""

from __future__ import annotations

import queue
import time

import numpy as np
import pytest

from edge import wire
from edge.grasp_map import default_grasp_map
from edge.keys import Keys
from edge.taxonomy import GRASPS
from peers.runtime.loopback import open_test_session, spawn_peer, stop_peer, wait_for, wait_present
from sim_sources.ability_hand_sim import AbilityHandSim

rosbags_typesys = pytest.importorskip("rosbags.typesys")
STORE = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)
KEYS = Keys(user="rosarm")
DOMAIN = 3
JS_KEY = ("sensor_msgs::msg::dds_::JointState_/"
          "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e")


def test_ability_hand_feedback_and_targets_reach_ros2(router, tmp_path):
    grasp_map = default_grasp_map()
    grasp = GRASPS.index("power_sphere")
    goal = np.asarray(grasp_map.resolve("power_sphere").degrees)
    sim = AbilityHandSim(tmp_path / "ttyHAND").start()
    actuator = spawn_peer("actuator", "--user", KEYS.user, "--driver", "ability-hand", "--driver-opt",
                          f"port={sim.path}", "--deadman", "2.0", "--dwell", "0.1", endpoint=router.endpoint)
    ros2 = spawn_peer("ros2", "--user", KEYS.user, "--domain", str(DOMAIN), endpoint=router.endpoint)
    try:
        with open_test_session(router.endpoint) as s:
            wait_present(s, ["actuator", "ros2"], 30, KEYS)
            decode = lambda smp: STORE.deserialize_cdr(smp.payload.to_bytes(), "sensor_msgs/msg/JointState")  # noqa
            targets: queue.Queue = queue.Queue()
            feedback: list = []
            subs = [s.declare_subscriber(f"{DOMAIN}/gazegrasp/hand/joint_targets/{JS_KEY}",
                                         lambda smp: targets.put(decode(smp))),
                    s.declare_subscriber(f"{DOMAIN}/gazegrasp/hand/feedback/{JS_KEY}",
                                         lambda smp: feedback.append(decode(smp)))]
            wait_for(lambda: feedback, 20, what="the hand's feedback as ROS 2 JointState")
            pub = s.declare_publisher(KEYS.grasp)
            seq = [0]

            def command_until_there() -> bool:  # the fusion peer's command stream, until the hand is at the goal
                seq[0] += 1
                t = time.monotonic()
                pub.put(wire.encode_grasp(wire.GraspCommand(seq[0], t, grasp, "power_sphere",
                                                            np.zeros(len(GRASPS), np.float32), ("emg",), "m",
                                                            {"emg": t})))
                last = feedback[-1]
                return np.allclose(np.degrees(last.position), goal, atol=2.0)

            wait_for(command_until_there, 20, interval=0.01, what="the ROS 2 feedback at the grasp's joint targets")
            t = wait_for(lambda: next((m for m in list(targets.queue)
                                       if np.allclose(np.degrees(m.position), goal, atol=1e-6)), None), 10,
                         what="the posture's joint targets on ROS 2")
            assert list(t.name) == list(grasp_map.hand.joints)
            assert len(feedback[-1].effort) == 6  # the motor currents of the reply
            for sub in subs:
                sub.undeclare()
    finally:
        codes = [stop_peer(ros2), stop_peer(actuator)]
        sim.stop()
    assert codes == [0, 0], ros2.stderr.read()[-2000:] + actuator.stderr.read()[-2000:]
