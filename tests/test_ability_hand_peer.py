"""``gazegrasp actuator --driver ability-hand`` as a real process on a real Zenoh router (loopback), driving the pty
simulator: grasp commands become frames on the serial line, the hand's feedback is published and recorded,
the hand's state reaches the actuator's health; bad input gives one line and the documented exit code."""

import dataclasses
import json
import time

import numpy as np
import pytest

from edge import wire
from edge.grasp_map import default_grasp_map
from edge.keys import Keys
from edge.taxonomy import GRASPS
from peers.recorder import read_event_log
from peers.runtime.loopback import Router, open_test_session, spawn_peer, stop_peer, wait_for, wait_present
from sim_sources.ability_hand_sim import AbilityHandSim

KEYS = Keys()
MAP = default_grasp_map()


def _command(seq, grasp):
    t = time.monotonic()
    return wire.encode_grasp(wire.GraspCommand(seq, t, grasp, GRASPS[grasp], np.zeros(len(GRASPS), np.float32),
                                               ("emg",), "test-model", {"emg": t}))


def _near(values, goal, tol=1.5):
    return all(abs(a - b) <= tol for a, b in zip(values, goal, strict=True))


def _run(*args, timeout=60):
    from peers.runtime.supervision import spawn

    proc = spawn(list(args))
    out, err = proc.communicate(timeout=timeout)
    return proc.returncode, out, err


def test_actuator_drives_the_hand_publishes_records_and_reports_health(tmp_path):
    sim = AbilityHandSim(tmp_path / "ttyHAND").start()
    out = tmp_path / "rec"
    feedback, health, raw = [], [], []
    with Router() as router, open_test_session(router.endpoint) as s:
        s.declare_subscriber(KEYS.hand, lambda smp: (raw.append(smp.payload.to_bytes()),
                                                     feedback.append(wire.decode_hand_feedback(raw[-1]))))
        s.declare_subscriber(KEYS.health("actuator"),
                             lambda smp: health.append(wire.decode_health(smp.payload.to_bytes())))
        recorder = spawn_peer("record", "--out", str(out), "--json", endpoint=router.endpoint)
        actuator = spawn_peer("actuator", "--driver", "ability-hand", "--driver-opt", f"port={sim.path}",
                              "--driver-opt", "reply_timeout=0.3", "--deadman", "1.0", "--dwell", "0.1", "--json",
                              endpoint=router.endpoint)
        try:
            wait_present(s, ["actuator", "recorder"], 20, KEYS)
            wait_for(lambda: feedback, 10, what="hand feedback on the bus")
            pub = s.declare_publisher(KEYS.grasp)
            goal = MAP.resolve("power_sphere").degrees
            seq = 0
            deadline = time.monotonic() + 10
            while not _near(sim.position, goal) and time.monotonic() < deadline:
                seq += 1
                pub.put(_command(seq, 5))  # the fusion peer's 10 ms command stream
                time.sleep(0.01)
            assert _near(sim.position, goal), sim.position
            assert feedback[-1].grasp_name == "power_sphere"
            wait_for(lambda: health and health[-1].counters.get("hand.replies", 0) > 0
                     and health[-1].status == "ok", 10, what="hand counters in health")
            assert "hand connected" in health[-1].message and health[-1].counters["hand.connected"] == 1
            sim.mode = "silent"  # the hand stops answering while running: degraded, not dead
            wait_for(lambda: health[-1].status == "degraded" and "no answer" in health[-1].message, 10,
                     what="degraded health")
            sim.mode = "normal"
            wait_for(lambda: health[-1].status == "ok", 10, what="healthy again")
        finally:
            code = stop_peer(actuator)
            # the recorder has written the last feedback this session saw (both subscribed before the hand moved)
            wait_for(lambda: raw and (out / "events.log").exists() and raw[-1] in
                     [p for _, k, p in read_event_log(out / "events.log") if k == KEYS.hand], 10,
                     what="the last feedback recorded")
            assert stop_peer(recorder) == 0
            sim.stop()
    assert code == 0, actuator.stderr.read()
    assert _near(sim.position, MAP.resolve("rest").degrees, 3.0)  # the safe posture at exit (dead man, shutdown)
    summary = json.loads(actuator.stdout.read().strip().splitlines()[-1])
    assert summary["final_grasp"] == 0
    rec = json.loads(recorder.stdout.read().strip().splitlines()[-1])
    recorded = [wire.decode_hand_feedback(p) for _, k, p in read_event_log(out / "events.log") if k == KEYS.hand]
    assert rec["hand_feedback"] == len(recorded) > 50
    assert {f.grasp_name for f in recorded} >= {"rest", "power_sphere"}


def test_driver_list_shows_the_hand_drivers():
    code, out, _ = _run("actuator", "--driver", "list")
    assert code == 0
    assert "ability-hand" in out and "port" in out and "baud" in out and "address" in out and "simulated" in out


@pytest.mark.parametrize("opts, code, message", [
    (["--driver-opt", "port=/dev/ttyNOPE9"], 1,
     "gazegrasp actuator: ability-hand: cannot open serial port /dev/ttyNOPE9: No such file or directory"),
    (["--driver-opt", "port=/dev/ttyNOPE9", "--driver-opt", "colour=red"], 2, "driver 'ability-hand' has no option "
                                                                             "colour"),
    (["--driver-opt", "port=/dev/ttyNOPE9", "--driver-opt", "rate=5"], 2,
     "option rate='5': the control/feedback rate must be 50..1000 Hz"),
    ([], 2, "needs --driver-opt port="),
])
def test_bad_driver_options_one_line(opts, code, message):
    rc, _, err = _run("actuator", "--driver", "ability-hand", *opts)
    assert rc == code and message in err and len(err.strip().splitlines()) == 1, err


def test_hand_that_never_answers_exits_1(tmp_path):
    sim = AbilityHandSim(tmp_path / "ttyHAND", mode="silent").start()
    try:
        rc, _, err = _run("actuator", "--driver", "ability-hand", "--driver-opt", f"port={sim.path}",
                          "--driver-opt", "connect_timeout=0.5")
    finally:
        sim.stop()
    assert rc == 1 and "no answer from the hand" in err and "within 0.5 s" in err
    assert len(err.strip().splitlines()) == 1, err


@pytest.mark.parametrize("body, message", [
    ('[grasps.rest]\ngrip = "claw"\nspeed = 100\n', "grasp 'rest': unknown grip 'claw'"),
    ("[grasps.rest]\njoints = [1, 2, 3, 4, 5, 60]\nspeed = 100\n", "joint thumb_rotator target 60 deg out of range"),
    ('[grasps.rest]\ngrip = "open"\nspeed = 100\n', "has no entry for grasps 'medium_wrap', 'lateral'"),
])
def test_bad_grasp_maps_are_refused_at_start(tmp_path, body, message):
    path = tmp_path / "map.toml"
    path.write_text('version = 1\nhand = "ability-hand"\n' + body)
    rc, _, err = _run("actuator", "--driver", "ability-hand", "--driver-opt", "port=/dev/ttyNOPE9",
                      "--grasp-map", str(path))
    assert rc == 2 and message in err and len(err.strip().splitlines()) == 1, err


def test_a_model_grasp_with_no_entry_is_refused_naming_it(tmp_path):
    from peers.actuator import load_checked_map
    from peers.runtime.errors import UsageError
    from peers.runtime.model_files import save_model
    from tests.test_model_io import _model

    model, _, _ = _model()
    fine = save_model(model, tmp_path / "fine.npz")  # rest, lateral, tripod: all in the default map
    assert load_checked_map("ability-hand", None, str(fine), 0) is not None
    odd = save_model(dataclasses.replace(model, class_names=["rest", "key_grip", "tripod"]), tmp_path / "odd.npz")
    with pytest.raises(UsageError, match=r"no entry for grasp 'key_grip' of the model .*odd.npz"):
        load_checked_map("ability-hand", None, str(odd), 0)
    assert load_checked_map(None, None, str(odd), 0) is None  # the simulated hand uses no map
