"""The actuator in the secure profile over real processes: signed commands only (defence in depth behind the
access rules), hostile commands from a session holding the fusion peer's own certificate rejected and
counted without moving the hand, and the dead man taking the hand to the safe posture when the fusion peer
is killed. Figures are printed (``pytest -s``) as ``ACTUATOR {...}``.
"""

from __future__ import annotations

import json
import signal
import threading
import time

import msgpack
import numpy as np

from edge import wire
from edge.keys import Keys
from edge.taxonomy import GRASPS
from peers.security import CommandSigner
from tests.secure_util import SecureRouter, emg_only_model, make_deployment, open_device, spawn_secure
from tests.zenoh_util import wait_for

KEYS = Keys(user="alice")
DEADMAN_S = 0.5  # actuator --deadman default
FORBIDDEN = 7  # a grasp the test model never predicts: if the hand ever takes it, a hostile command got through


class Watch:
    def __init__(self) -> None:
        self.postures: list[tuple[float, wire.PostureEvent]] = []
        self.health: list[wire.Health] = []
        self.commands: list[tuple[bytes, bytes | None]] = []  # real signed commands (payload, attachment)
        self.lock = threading.Lock()

    def on_posture(self, s) -> None:
        with self.lock:
            self.postures.append((time.monotonic(), wire.decode_posture(s.payload.to_bytes())))

    def on_health(self, s) -> None:
        with self.lock:
            self.health.append(wire.decode_health(s.payload.to_bytes()))

    def on_command(self, s) -> None:
        with self.lock:
            self.commands.append((s.payload.to_bytes(), s.attachment.to_bytes() if s.attachment else None))

    def posture_after(self, t: float, reason: str):
        with self.lock:
            return next(((ta, p) for ta, p in self.postures if ta > t and p.reason == reason), None)

    def counters(self) -> dict[str, int]:
        with self.lock:
            return dict(self.health[-1].counters)


def hostile_commands(real: bytes, fusion_key, armband_key) -> tuple[dict[str, tuple[bytes, bytes | None]], int]:
    """(name -> (payload, attachment)), and how many of them the ordering check (not the decoder) rejects."""
    cmd = wire.decode_grasp(real)
    raw = msgpack.unpackb(real, raw=False)

    def make(**changes) -> bytes:
        fields = {"seq": cmd.seq + 1, "t": cmd.t + 0.001, "grasp": FORBIDDEN, "name": GRASPS[FORBIDDEN],
                  "scores": np.zeros(2, np.float32), "cues": ("emg",), "model_id": cmd.model_id,
                  "source_t": {}, **changes}
        return wire.encode_grasp(wire.GraspCommand(**fields))

    def signed(payload: bytes) -> tuple[bytes, bytes]:
        return payload, fusion_key.sign(payload)

    good = make()
    nan_scores = msgpack.packb({**raw, "g": FORBIDDEN, "name": GRASPS[FORBIDDEN],
                                "sc": np.array([np.nan, 1], "<f4").tobytes()}, use_bin_type=True)
    attacks = {
        "garbage": signed(b"\xc1 not msgpack"),
        "oversized": signed(b"\x00" * (wire.MAX_SMALL_PAYLOAD + 1)),
        "nan_scores": signed(nan_scores),
        "nan_time": signed(msgpack.packb({**raw, "t": float("nan")}, use_bin_type=True)),
        "grasp_out_of_range": signed(msgpack.packb({**raw, "g": 200}, use_bin_type=True)),
        "name_mismatch": signed(msgpack.packb({**raw, "g": FORBIDDEN, "name": GRASPS[1]}, use_bin_type=True)),
        "unsigned": (good, None),
        "signed_by_armband": (good, armband_key.sign(good)),
        "bad_signature": (good, b"\x30\x06\x02\x01\x01\x02\x01\x01"),
        "wrong_model": signed(make(model_id="evil-model")),
        "replayed": signed(make(t=cmd.t)),  # the time of a command already accepted (a replay of it)
        "time_travel_past": signed(make(t=cmd.t - 3600.0)),
    }
    return attacks, 2


def test_actuator_signed_commands_hostile_input_and_deadman(tmp_path):
    dep = make_deployment(tmp_path / "dep", devices=("router", "armband", "fusion", "actuator", "monitor"))
    model = emg_only_model(tmp_path / "model.npz", classes=(1, 2))
    act_dir, fusion_dir = dep.out / "actuator", dep.out / "fusion"
    router = SecureRouter(dep).start()
    watch = Watch()
    monitor = open_device(dep, "monitor")
    hostile = open_device(dep, "fusion")  # the fusion peer's own certificate: the access rules let it through
    subs = [monitor.declare_subscriber(KEYS.posture, watch.on_posture),
            monitor.declare_subscriber(KEYS.health("actuator"), watch.on_health),
            monitor.declare_subscriber(KEYS.grasp, watch.on_command)]
    procs = {}
    figures: dict[str, float] = {}
    try:
        procs["actuator"] = spawn_secure(dep, "actuator", "actuator", "--verify-cert", str(act_dir / "fusion-cert.pem"),
                                         "--ca", str(act_dir / "ca.pem"), "--expected-model", "test-model")
        procs["fusion"] = spawn_secure(dep, "fusion", "fusion", "--model", str(model), "--no-vision", "--quiet",
                                       "--sign-key", str(fusion_dir / "key.pem"))
        procs["armband"] = spawn_secure(dep, "armband", "armband", "--driver", "replay_fixtures:armband",
                                        GG_TEST_DURATION="120")
        wait_for(lambda: watch.posture_after(0, "command"), timeout=45, interval=0.1, what="hand moved by commands")
        wait_for(lambda: watch.health, timeout=5, what="actuator health")
        c0 = watch.counters()
        assert c0["actuator.malformed"] == 0  # the real, signed commands all pass the origin check

        with watch.lock:
            real = watch.commands[-1][0]
        attacks, ordering_rejects = hostile_commands(real, CommandSigner(fusion_dir / "key.pem"),
                                                     CommandSigner(dep.out / "armband" / "key.pem"))
        t_attack = time.monotonic()
        for payload, attachment in attacks.values():
            hostile.put(KEYS.grasp, payload, attachment=attachment)
        n_health = len(watch.health)
        wait_for(lambda: len(watch.health) >= n_health + 2, timeout=5, what="fresh actuator health")
        c1 = watch.counters()
        figures["hostile_sent"] = len(attacks)
        figures["rejected_malformed_or_origin"] = c1["actuator.malformed"] - c0["actuator.malformed"]
        figures["rejected_out_of_order"] = c1["actuator.out_of_order"] - c0["actuator.out_of_order"]
        assert figures["rejected_malformed_or_origin"] == len(attacks) - ordering_rejects
        assert figures["rejected_out_of_order"] == ordering_rejects
        assert procs["actuator"].poll() is None
        with watch.lock:
            assert all(p.grasp != FORBIDDEN for _, p in watch.postures)
            assert [p for ta, p in watch.postures if ta > t_attack and p.reason == "deadman"] == []

        # fusion killed: the dead man takes the hand to the safe posture
        with watch.lock:
            assert watch.postures[-1][1].grasp != 0
        t_kill = time.monotonic()
        procs["fusion"].kill()
        wait_for(lambda: watch.posture_after(t_kill, "deadman"), timeout=5, what="dead-man posture")
        ta, posture = watch.posture_after(t_kill, "deadman")
        figures["fusion_kill_to_safe_posture_s"] = ta - t_kill
        assert posture.grasp == 0 and ta - t_kill < DEADMAN_S + 0.3
        print("ACTUATOR", json.dumps({k: round(v, 4) for k, v in figures.items()}, sort_keys=True))
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGINT)
                try:
                    proc.wait(timeout=10)
                except Exception:
                    proc.kill()
                    proc.wait()
        for sub in subs:
            sub.undeclare()
        monitor.close()
        hostile.close()
        router.kill()
