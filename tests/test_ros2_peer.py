"""``gazegrasp ros2`` with real Zenoh sessions on loopback: what a ROS 2 machine running rmw_zenoh would see (plain
Zenoh subscribers on the rmw_zenoh key expressions, CDR read by rosbags, liveliness tokens, attachments), and a
JointState published the rmw_zenoh way reaching the peer's feedback subscription."""

from __future__ import annotations

import queue
import subprocess
import sys
import time

import numpy as np
import pytest
import zenoh
import zenoh.ext

from edge import wire
from edge.keys import Keys
from edge.ros2 import rmw
from peers.runtime.loopback import open_test_session, spawn_peer, stop_peer, wait_for, wait_present

rosbags_typesys = pytest.importorskip("rosbags.typesys")
STORE = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)

DOMAIN = 7
KEYS = Keys(user="rosuser")
STRING_KEY = "std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
JS_KEY = ("sensor_msgs::msg::dds_::JointState_/"
          "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e")


@pytest.fixture(scope="module")
def ros2_peer(router):
    proc = spawn_peer("ros2", "--domain", str(DOMAIN), "--namespace", "/gazegrasp", "--user", KEYS.user, "--json",
                      endpoint=router.endpoint)
    session = open_test_session(router.endpoint)
    try:
        wait_present(session, "ros2", keys=KEYS, timeout=30)
        yield proc, session
    finally:
        code = stop_peer(proc)
        out, err = proc.communicate()
        session.close()
        assert code == 0, err


def _tokens(session) -> list[str]:
    return sorted(str(r.ok.key_expr) for r in session.liveliness().get(f"@ros2_lv/{DOMAIN}/**", timeout=5.0)
                  if r.ok is not None)


def _all_tokens(session) -> list[str]:
    """The six tokens of the node (a liveliness get may answer before the router has them all: asked again)."""
    return wait_for(lambda: (t := _tokens(session)) and len(t) == 6 and t, timeout=20, what="6 ROS 2 tokens")


def test_liveliness_tokens_announce_the_node_and_its_endpoints(ros2_peer):
    _, session = ros2_peer
    tokens = _all_tokens(session)
    infos = [rmw.parse_liveliness_token(t) for t in tokens]
    assert {i.session_id for i in infos} == {infos[0].session_id} and len(infos[0].session_id) >= 16
    assert all(i.domain == DOMAIN and i.namespace == "/gazegrasp" and i.node_name == "gazegrasp" for i in infos)
    kinds = sorted((i.kind, i.topic or "") for i in infos)
    assert kinds == [("MP", "/gazegrasp/grasp"), ("MP", "/gazegrasp/hand/feedback"),
                     ("MP", "/gazegrasp/hand/joint_targets"), ("MP", "/gazegrasp/posture"),
                     ("MS", "/gazegrasp/hand/joint_states"), ("NN", "")]
    node = next(t for t in tokens if "/NN/" in t)
    assert node == f"@ros2_lv/{DOMAIN}/{infos[0].session_id}/0/0/NN/%/%gazegrasp/gazegrasp"
    grasp = next(t for t in tokens if "/MP/" in t and "%gazegrasp%grasp/" in t)
    assert grasp.endswith(f"/MP/%/%gazegrasp/gazegrasp/%gazegrasp%grasp/{STRING_KEY}/::,10:,:,:,,")
    # and a liveliness subscriber sees them come (history) the way rmw_zenoh's graph cache does
    seen: queue.Queue = queue.Queue()
    sub = session.liveliness().declare_subscriber(f"@ros2_lv/{DOMAIN}/**", lambda s: seen.put(str(s.key_expr)),
                                                  history=True)
    try:
        wait_for(lambda: seen.qsize() >= 6, timeout=10, what="liveliness history")
        assert sorted(set(seen.queue)) == tokens
    finally:
        sub.undeclare()


def test_grasp_commands_and_postures_arrive_as_cdr_with_attachments(ros2_peer):
    _, session = ros2_peer
    got: dict[str, queue.Queue] = {"grasp": queue.Queue(), "posture": queue.Queue()}
    subs = [session.declare_subscriber(f"{DOMAIN}/gazegrasp/{topic}/{STRING_KEY}",
                                       lambda s, q=q: q.put((s.payload.to_bytes(), s.attachment.to_bytes()
                                                             if s.attachment is not None else None)))
            for topic, q in got.items()]
    # and as rmw_zenoh subscribes (an advanced subscriber: late-publisher history, recovery, detection)
    advanced: queue.Queue = queue.Queue()
    adv = zenoh.ext.declare_advanced_subscriber(
        session, f"{DOMAIN}/gazegrasp/grasp/{STRING_KEY}", lambda s: advanced.put(s.payload.to_bytes()),
        history=zenoh.ext.HistoryConfig(detect_late_publishers=True, max_samples=10),
        recovery=zenoh.ext.RecoveryConfig(heartbeat=True), subscriber_detection=True)
    seq = [0]

    def send_until(kind: str) -> bool:
        seq[0] += 1
        if kind == "grasp":
            session.put(KEYS.grasp, wire.encode_grasp(wire.GraspCommand(seq[0], time.monotonic(), 3, "tripod",
                                                                        np.zeros(4, np.float32))))
        else:
            session.put(KEYS.posture, wire.encode_posture(wire.PostureEvent(time.monotonic(), 5, "lateral",
                                                                            "command", seq[0])))
        return not got[kind].empty()

    try:
        for kind, name in (("grasp", "tripod"), ("posture", "lateral")):
            wait_for(lambda kind=kind: send_until(kind), timeout=20, what=f"a ROS 2 {kind} sample")
            payload, attachment = got[kind].get_nowait()
            msg = STORE.deserialize_cdr(payload, "std_msgs/msg/String")
            assert msg.data == name
            assert payload[:4] == b"\x00\x01\x00\x00"
            att = rmw.Attachment.decode(attachment)
            assert att.sequence_number >= 1
            assert abs(att.source_timestamp - time.time_ns()) < 60e9
            token = next(t for t in _all_tokens(session) if f"%gazegrasp%{kind}/" in t)
            assert att.source_gid == rmw.entity_gid(token)
        # sequence numbers of one publisher increase by one
        before = [rmw.Attachment.decode(a).sequence_number for _, a in list(got["grasp"].queue)]
        got["grasp"] = q2 = queue.Queue()
        subs.append(session.declare_subscriber(f"{DOMAIN}/gazegrasp/grasp/{STRING_KEY}",
                                               lambda s: q2.put(rmw.Attachment.decode(
                                                   s.attachment.to_bytes()).sequence_number)))
        for _ in range(3):
            seq[0] += 1
            session.put(KEYS.grasp, wire.encode_grasp(wire.GraspCommand(seq[0], time.monotonic(), 1, "power",
                                                                        np.zeros(4, np.float32))))
        wait_for(lambda: q2.qsize() >= 3, timeout=10, what="three more grasp samples")
        numbers = list(q2.queue)
        assert numbers == list(range(numbers[0], numbers[0] + len(numbers)))
        assert not before or numbers[0] > max(before)
        assert STORE.deserialize_cdr(advanced.get(timeout=10), "std_msgs/msg/String").data in ("tripod", "power")
    finally:
        adv.undeclare()
        for s in subs:
            s.undeclare()


def _collect(session, key: str, fn):
    q: queue.Queue = queue.Queue()
    return q, session.declare_subscriber(key, lambda s: q.put(fn(s)))


def test_postures_with_joint_targets_and_hand_feedback_become_joint_states(ros2_peer):
    _, session = ros2_peer
    from edge.grasp_map import default_grasp_map

    grasp_map = default_grasp_map()
    decode = lambda s: STORE.deserialize_cdr(s.payload.to_bytes(), "sensor_msgs/msg/JointState")  # noqa: E731
    targets, sub_t = _collect(session, f"{DOMAIN}/gazegrasp/hand/joint_targets/{JS_KEY}", decode)
    hand, sub_h = _collect(session, f"{DOMAIN}/gazegrasp/hand/feedback/{JS_KEY}", decode)
    joints = grasp_map.hand.joints
    fb = wire.HandFeedback(1, time.monotonic(), "ability-hand", joints, np.array([10, 20, 30, 40, 50, -60], np.float32),
                           np.full(6, 0.25, np.float32), np.full(6, np.nan, np.float32), np.zeros(30, np.float32),
                           np.full(6, np.nan, np.float32), 0, 0, 0, "rest")
    try:
        def send() -> bool:
            session.put(KEYS.posture, wire.encode_posture(wire.PostureEvent(time.monotonic(), 0, "rest", "command")))
            session.put(KEYS.hand, wire.encode_hand_feedback(fb))
            return not targets.empty() and not hand.empty()

        wait_for(send, timeout=20, what="joint targets and hand feedback on ROS 2")
        t = targets.get_nowait()
        assert list(t.name) == list(joints)
        assert np.allclose(np.degrees(t.position), grasp_map.entries["rest"].degrees)
        h = hand.get_nowait()
        assert list(h.name) == list(joints) and np.allclose(np.degrees(h.position), fb.position)
        assert np.allclose(h.effort, 0.25) and len(h.velocity) == 0  # velocity not reported: left out
    finally:
        sub_t.undeclare()
        sub_h.undeclare()


def _health(session) -> wire.Health | None:
    replies = []
    sub = session.declare_subscriber(KEYS.health("ros2"), lambda s: replies.append(s.payload.to_bytes()))
    try:
        wait_for(lambda: replies, timeout=5, what="ros2 health")
    except TimeoutError:
        return None
    finally:
        sub.undeclare()
    return wire.decode_health(replies[-1])


def test_joint_state_feedback_published_the_rmw_zenoh_way_is_received(ros2_peer):
    _, session = ros2_peer
    key = f"{DOMAIN}/gazegrasp/hand/joint_states/{JS_KEY}"
    H, T, JS = (STORE.types[n] for n in ("std_msgs/msg/Header", "builtin_interfaces/msg/Time",
                                         "sensor_msgs/msg/JointState"))
    names = ["index", "middle", "ring", "pinky", "thumb_flexor", "thumb_rotator"]
    msg = JS(header=H(stamp=T(sec=1_700_000_000, nanosec=5), frame_id="hand"), name=names,
             position=np.radians([10.0, 20.0, 30.0, 40.0, 50.0, -60.0]), velocity=np.zeros(0), effort=np.zeros(0))
    payload = bytes(STORE.serialize_cdr(msg, "sensor_msgs/msg/JointState"))
    # as rmw_zenoh publishes: an advanced publisher (cache, sample-miss heartbeat, publisher detection)
    pub = zenoh.ext.declare_advanced_publisher(session, key, cache=zenoh.ext.CacheConfig(10),
                                               sample_miss_detection=zenoh.ext.MissDetectionConfig(heartbeat=0.5),
                                               publisher_detection=True)
    republished, sub_r = _collect(session, KEYS.key("ros2", "hand"),
                                  lambda s: wire.decode_hand_feedback(s.payload.to_bytes()))
    gid = bytes(range(16))
    n = [0]

    def publish_until_counted() -> bool:
        n[0] += 1
        pub.put(payload, attachment=rmw.Attachment(n[0], time.time_ns(), gid).encode())
        h = _health(session)
        return h is not None and h.counters.get("received.ros2.feedback", 0) >= 1 and h

    try:
        health = wait_for(publish_until_counted, timeout=30, what="feedback counted in the ros2 peer's health")
        assert "index 10.0" in health.message and "thumb_rotator -60.0" in health.message
        again = wait_for(lambda: not republished.empty() and republished.get_nowait(), timeout=10,
                         what="feedback republished on our key space")
        assert again.joints == tuple(names) and np.allclose(again.position, [10, 20, 30, 40, 50, -60], atol=1e-4)
        assert again.hand == "ros2:/gazegrasp/hand/joint_states" and len(again.touch) == 0
        # malformed CDR and a JointState whose lengths disagree are counted rejections, never a crash
        bad = JS(header=H(stamp=T(sec=0, nanosec=0), frame_id=""), name=names, position=np.zeros(2),
                 velocity=np.zeros(0), effort=np.zeros(0))
        pub.put(payload[:20], attachment=rmw.Attachment(n[0] + 1, time.time_ns(), gid).encode())
        pub.put(bytes(STORE.serialize_cdr(bad, "sensor_msgs/msg/JointState")))

        def rejected() -> bool:
            h = _health(session)
            return h is not None and h.counters.get("rejected.ros2.feedback", 0) >= 2
        wait_for(rejected, timeout=20, what="two rejected feedback samples")
    finally:
        pub.undeclare()
        sub_r.undeclare()


@pytest.mark.parametrize("flags,needle", [(["--domain", "233"], "outside 0..232"), (["--domain", "-1"], "0..232"),
                                          (["--namespace", "gazegrasp"], "namespace"),
                                          (["--node", "my-node"], "node name"),
                                          (["--feedback-topic", "bad topic"], "topic"),
                                          (["--grasp-map", "no_such_map.toml"], "no such file"),
                                          (["--feedback-topic", "hand/feedback"], "this node publishes")])
def test_bad_ros_arguments_are_one_line_exit_2(flags, needle):
    proc = subprocess.run([sys.executable, "-m", "peers.cli", "ros2", *flags, "--no-multicast-scouting"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in proc.stderr
