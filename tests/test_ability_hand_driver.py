"""The hand's safety/link state machine (edge.hand_control) and the Ability Hand driver against the pty simulator
(sim_sources.ability_hand_sim: the documented framing over os.openpty, joints moving at a finite speed)."""

import pytest

from edge import ability_hand as ah
from edge.grasp_map import GripTarget, JointTarget, default_grasp_map
from edge.hand_control import HandController, HandLimits, LinkParams
from peers.drivers import create_driver
from peers.runtime.errors import RuntimeFailure
from peers.runtime.loopback import wait_for
from sim_sources.ability_hand_sim import AbilityHandSim

MAP = default_grasp_map()


def _reply(pos=(0.0,) * 6, cur=(0.0,) * 6, touch=(0,) * 30, hot=0):
    return ah.decode_reply(ah.encode_reply(0, pos, cur, None, touch, hot))


def _approx(values):
    return pytest.approx(values, abs=0.01)  # replies carry angles as int16 (1/218 degree)


def _headers(frames: bytes) -> list[int]:
    return [ah.unstuff(b)[1] for b in frames.split(b"\x7e") if b]


def _up(ctrl, now=0.0, **kw):
    ctrl.on_reply(_reply(**kw), now)
    return ctrl


# ------------------------------------------------------------------------------------- pure controller
def test_setpoint_moves_at_the_capped_speed_from_the_measured_posture():
    ctrl = _up(HandController(HandLimits(max_speed=100.0)), pos=(10.0,) * 5 + (-10.0,))
    assert ctrl.set_target(JointTarget((60.0,) * 5 + (-60.0,), 500.0), 5, "power_sphere", 0.0)
    frames = ctrl.next_frames(0.05)  # 50 ms at min(500, 100) deg/s = 5 degrees
    assert _headers(frames) == [0x10]
    assert ctrl.setpoint == _approx((15.0,) * 5 + (-15.0,))
    ctrl.next_frames(0.5)  # a stalled loop: at most 0.1 s worth of motion in one step
    assert ctrl.setpoint == _approx((25.0,) * 5 + (-25.0,))
    for k in range(1, 100):
        ctrl.next_frames(0.5 + 0.05 * k)
    assert ctrl.setpoint == _approx((60.0,) * 5 + (-60.0,))


def test_current_limit_latches_a_joint_until_the_next_posture():
    ctrl = _up(HandController(HandLimits(current_limit=1.0, max_speed=1000.0)))
    ctrl.set_target(JointTarget((80.0,) * 5 + (-80.0,), 1000.0), 1, "x", 0.0)
    ctrl.next_frames(0.02)
    ctrl.on_reply(_reply(pos=(30.0,) * 5 + (-20.0,), cur=(0.2, 1.5, 0.2, 0.2, 0.2, -1.2)), 0.03)
    assert ctrl.limited == 0b100010 and ctrl.counters["limit_current"] == 2
    ctrl.on_reply(_reply(pos=(30.0,) * 5 + (-20.0,), cur=(0.0,) * 6), 0.04)  # current falls: still latched
    for k in range(20):
        ctrl.next_frames(0.05 + 0.01 * k)
    assert ctrl.setpoint[1] == _approx(30.0) and ctrl.setpoint[5] == _approx(-20.0)  # held where the limit tripped
    assert ctrl.setpoint[0] == 80.0  # the others go on
    assert ctrl.status(0.3) == ("ok", "limited: middle, thumb_rotator")
    ctrl.set_target(JointTarget((5.0,) * 5 + (-5.0,), 1000.0), 0, "rest", 0.3)  # opening releases
    assert ctrl.limited == 0


def test_grip_force_cap_stops_a_built_in_grip_where_it_is():
    ctrl = _up(HandController(HandLimits(force_cap=4.0)))
    ctrl.set_target(JointTarget((5.0,) * 5 + (-5.0,), 100.0), 0, "rest", 0.0)
    ctrl.next_frames(0.01)
    ctrl.set_target(GripTarget(1, 250), 1, "medium_wrap", 0.1)
    assert _headers(ctrl.next_frames(0.11)) == [ah.EXIT_API_HEADER, ah.GRIP_HEADER]  # leave API mode first
    assert _headers(ctrl.next_frames(0.12)) == [0xA0]  # then only polled
    assert ctrl.target_degrees() is None
    touch = [0] * 6 + [4000] * 6 + [0] * 18  # the middle finger presses hard (~6.9 N)
    ctrl.on_reply(_reply(pos=(40.0, 35.0, 40.0, 40.0, 30.0, -50.0), touch=touch), 0.2)
    assert ctrl.limited == 0b10 and ctrl.counters["limit_force"] == 1
    assert _headers(ctrl.next_frames(0.21)) == [0x10]  # joint control now, holding the measured posture
    assert ctrl.setpoint == _approx((40.0, 35.0, 40.0, 40.0, 30.0, -50.0))


def test_grip_speed_is_capped():
    ctrl = _up(HandController(HandLimits(max_grip_speed=100)))
    ctrl.set_target(GripTarget(2, 250), 2, "lateral", 0.0)
    frame = ah.unstuff(ctrl.next_frames(0.0).split(b"\x7e")[1])
    assert list(frame[:4]) == [0x50, 0x1D, 2, 100]


def test_link_refuses_until_the_hand_answers_and_backs_off():
    ctrl = HandController(link=LinkParams(reply_timeout=0.5, backoff_initial=0.25, backoff_max=1.0))
    assert not ctrl.set_target(JointTarget((50.0,) * 5 + (-50.0,), 100.0), 5, "power_sphere", 0.0)
    assert ctrl.counters["refused"] == 1 and _headers(ctrl.next_frames(0.0)) == [0xA0]
    assert ctrl.status(0.0)[0] == "degraded"
    ctrl.on_reply(_reply(), 0.1)  # answers: drives to the kept posture at once
    assert ctrl.link == "up" and ctrl.active[2] == "power_sphere" and _headers(ctrl.next_frames(0.11)) == [0x10]
    ctrl.tick(0.5)
    assert ctrl.link == "up"
    ctrl.tick(0.7)
    assert ctrl.link == "silent" and ctrl.status(0.7) == ("degraded", "no answer for 0.6 s (commands refused)")
    assert not ctrl.set_target(JointTarget((5.0,) * 5 + (-5.0,), 100.0), 0, "rest", 0.8)
    assert _headers(ctrl.next_frames(0.8)) == [0xA0]
    waits = []
    for t in (1.0, 2.0, 3.0, 4.0):
        ctrl.on_io_error(t)
        waits.append(ctrl.retry_at - t)
        assert not ctrl.should_reopen(t) and ctrl.should_reopen(ctrl.retry_at)
    assert waits == [0.25, 0.5, 1.0, 1.0]
    ctrl.on_open(5.0)
    assert ctrl.link == "connecting" and ctrl.counters["reconnects"] == 1
    ctrl.on_reply(_reply(hot=0b100001), 5.1)
    assert ctrl.active[2] == "rest"
    assert ctrl.status(5.1) == ("degraded", "hot: index, thumb_rotator")
    ctrl.on_bad_frames(10, 5.2)
    assert ctrl.faulted and "10 bad frames in a row" in ctrl.status(5.2)[1]


# ------------------------------------------------------------------------------------- driver + pty simulator
@pytest.fixture
def sim(tmp_path):
    s = AbilityHandSim(tmp_path / "ttyHAND", speed=400.0).start()
    yield s
    s.stop()


def _driver(sim, **opts):
    given = {"port": sim.path, "connect_timeout": "5", **{k: str(v) for k, v in opts.items()}}
    drv = create_driver("hand", "ability-hand", given, context={"grasp_map": MAP, "safe_grasp": (0, "rest")})
    feedback = []
    drv.on_feedback = feedback.append
    return drv, feedback


def _near(values, goal, tol=1.0):
    return all(abs(a - b) <= tol for a, b in zip(values, goal, strict=True))


def test_driver_follows_joint_targets_and_grips_and_ends_in_the_safe_posture(sim):
    drv, feedback = _driver(sim)
    try:
        wait_for(lambda: feedback and _near(feedback[-1].position, MAP.resolve("rest").degrees), 5, what="rest")
        drv.set_posture(5, "power_sphere")
        goal = MAP.resolve("power_sphere").degrees
        wait_for(lambda: _near(sim.position, goal), 5, what="power sphere reached")
        fb = feedback[-1]
        assert fb.hand == "ability-hand" and fb.grasp_name == "power_sphere" and fb.touch.shape == (30,)
        assert list(fb.target) == _approx(goal) and fb.joints == ah.JOINTS
        drv.set_posture(2, "lateral")
        wait_for(lambda: any(h == ah.GRIP_HEADER and p[2] == 0x02 for _, h, p in sim.received), 5, what="key grip")
        wait_for(lambda: feedback[-1].grasp_name == "lateral" and all(v != v for v in feedback[-1].target), 5,
                 what="grip feedback")
        seqs = [f.seq for f in feedback]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # none lost between reader and sink
    finally:
        drv.close()
    assert _near(sim.position, MAP.resolve("rest").degrees, 3.0)  # safe posture at exit
    assert drv.health()[0] == "ok" or not drv.connected


def test_driver_feedback_payload_is_the_encoded_feedback(tmp_path):
    """The actuator publishes the payload hook's bytes: the same message as encoding the HandFeedback, touch
    (object in the hand) and a built-in grip (no joint target) included."""
    from edge import wire

    sim = AbilityHandSim(tmp_path / "ttyHAND", speed=400.0, obstacle=(40.0,) * 4 + (None, None)).start()
    drv, feedback = _driver(sim, force_cap=50.0)
    payloads: list[bytes] = []
    drv.on_feedback_payload = payloads.append
    try:
        drv.set_posture(5, "power_sphere")
        wait_for(lambda: feedback and max(feedback[-1].touch) > 0, 5, what="touch on the object")
        drv.set_posture(2, "lateral")
        wait_for(lambda: feedback and feedback[-1].grasp_name == "lateral", 5, what="grip feedback")
    finally:
        drv.close()
        sim.stop()
    by_seq = {wire.decode_hand_feedback(p).seq: p for p in payloads}
    both = [f for f in feedback if f.seq in by_seq]
    assert len(both) > 10 and any(max(f.touch) > 0 for f in both) and any(f.target[0] != f.target[0] for f in both)
    assert all(by_seq[f.seq] == wire.encode_hand_feedback(f) for f in both)


def test_driver_caps_current_on_an_object(tmp_path):
    sim = AbilityHandSim(tmp_path / "ttyHAND", speed=400.0, obstacle=(40.0,) * 4 + (None, None)).start()
    drv, feedback = _driver(sim, current_limit=1.0, force_cap=50.0)  # force cap out of reach: the current trips
    try:
        drv.set_posture(5, "power_sphere")  # fingers to 55 degrees, the object is at 40
        wait_for(lambda: feedback and feedback[-1].limited & 0b1111 == 0b1111, 5, what="current limit")
        c = drv.counters()
        assert c["limit_current"] >= 4 and c["limited"] & 0b1111 == 0b1111
        n = len(feedback)
        wait_for(lambda: len(feedback) > n + 5, 5, what="feedback while held")
        held = [f for f in feedback if f.limited & 0b1111 == 0b1111]
        assert held and all(max(f.target[:4]) <= 40.1 for f in held)  # held at the object, not pushing on to 55
        assert max(sim.position[:4]) <= 40.0
        assert drv.health() == ("ok", "limited: index, middle, ring, pinky")
    finally:
        drv.close()
        sim.stop()


def test_driver_counts_garbage_and_corrupt_frames_and_keeps_going(sim):
    drv, feedback = _driver(sim)
    try:
        sim.mode = "garbage"
        n0 = len(feedback)
        wait_for(lambda: drv.counters()["garbage_bytes"] > 200 and len(feedback) > n0 + 20, 10, what="garbage")
        sim.mode = "corrupt"
        wait_for(lambda: drv.counters()["checksum_errors"] >= 5, 10, what="checksum errors")
        sim.mode = "normal"
        n1 = len(feedback)
        wait_for(lambda: len(feedback) > n1 + 10, 5, what="feedback after the faults")
        assert drv.connected
    finally:
        drv.close()


def test_silent_hand_degrades_refuses_and_resumes(sim):
    drv, feedback = _driver(sim, reply_timeout=0.3)
    try:
        sim.mode = "silent"
        wait_for(lambda: drv.health()[0] == "degraded", 5, what="degraded")
        assert "no answer" in drv.health()[1]
        drv.set_posture(9, "adducted_thumb")
        assert drv.counters()["refused"] == 1
        n = len(sim.received)
        sim.mode = "normal"
        wait_for(lambda: drv.connected, 5, what="answering again")
        headers_back = [h for _, h, _ in sim.received[n:]]
        assert headers_back[0] == 0xA0  # the first frame the hand hears again is a poll, not a target
        goal = MAP.resolve("adducted_thumb").degrees
        wait_for(lambda: _near(sim.position, goal), 5, what="the kept posture driven after the silence")
        assert drv.health()[0] == "ok"
    finally:
        drv.close()


def test_unplugged_port_degrades_and_reconnects(sim):
    drv, feedback = _driver(sim)
    try:
        sim.unplug()
        wait_for(lambda: drv.counters()["io_errors"] >= 1, 5, what="port failure")
        assert drv.health()[0] == "degraded" and "serial port lost" in drv.health()[1]
        sim.replug()
        wait_for(lambda: drv.connected and drv.counters()["reconnects"] >= 1, 10, what="reconnected")
        n = len(feedback)
        wait_for(lambda: len(feedback) > n + 5, 5, what="feedback again")
    finally:
        drv.close()


def test_hand_that_never_answers_fails_start_with_one_line(sim):
    sim.mode = "silent"
    with pytest.raises(RuntimeFailure, match=r"no answer from the hand on .*ttyHAND \(address 0x50, 460800 baud\) "
                                             r"within 0.5 s"):
        create_driver("hand", "ability-hand", {"port": sim.path, "connect_timeout": "0.5"},
                      context={"grasp_map": MAP, "safe_grasp": (0, "rest")})


def test_wrong_address_is_never_answered(sim):
    with pytest.raises(RuntimeFailure, match="address 0x51"):
        create_driver("hand", "ability-hand", {"port": sim.path, "connect_timeout": "0.3", "address": "0x51"},
                      context={"grasp_map": MAP, "safe_grasp": (0, "rest")})
    assert sim.counters["other_address"] > 0 and sim.counters["replies"] == 0
