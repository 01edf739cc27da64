"""Fault behaviour over real processes on loopback, in the secure profile (mTLS + access rules).

One scenario runs the router, the replaying armband and glasses, the fusion peer (signing its commands) and
the actuator (accepting only commands signed by the fusion device, ``--verify-cert``) as separate processes
(``gazegrasp ... -c <deployment>/<device>/zenoh.json5``), watches commands with the actuator's identity, the
fusion's health and the hand's postures with the monitor's, and injects, in turn: router killed (SIGKILL)
and restarted, glasses killed, armband silenced without closing (SIGSTOP: link up, no data) and resumed,
hostile commands from a session holding the fusion peer's own certificate (rejected and counted, the hand
never takes the forbidden grasp), fusion killed (the dead man takes the hand to rest). Measured times are
printed (``pytest -s``) as one JSON line ``FAULTS {...}``.
"""

from __future__ import annotations

import json
import signal
import threading
import time

import msgpack
import numpy as np
import pytest
import zenoh

from edge import wire
from edge.keys import Keys
from edge.taxonomy import GRASPS
from peers.runtime.loopback import wait_for, wait_present
from peers.runtime.security import CommandSigner
from peers.runtime.stand_in_model import emg_only_model
from tests.secure_util import SecureRouter, make_deployment, model_id_of, open_device, spawn_secure

KEYS = Keys(user="alice")
DEADMAN_S = 0.5  # actuator --deadman default
FORBIDDEN = 7  # a grasp the test model (classes 1, 2) never predicts: if the hand takes it, a forgery got through


class Watch:
    """Commands (arrival time, GraspCommand) and fusion health (arrival time, Health) as they arrive."""

    def __init__(self) -> None:
        self.commands: list[tuple[float, wire.GraspCommand]] = []
        self.raw: list[bytes] = []
        self.health: list[tuple[float, wire.Health]] = []
        self.actuator_health: list[wire.Health] = []
        self.postures: list[tuple[float, wire.PostureEvent]] = []
        self.lock = threading.Lock()

    def on_command(self, sample) -> None:
        payload = sample.payload.to_bytes()
        try:
            msg = wire.decode_grasp(payload)
        except wire.WireError:  # the hostile phase's payloads reach this observer too
            return
        with self.lock:
            self.commands.append((time.monotonic(), msg))
            self.raw.append(payload)

    def on_posture(self, sample) -> None:
        with self.lock:
            self.postures.append((time.monotonic(), wire.decode_posture(sample.payload.to_bytes())))

    def on_actuator_health(self, sample) -> None:
        with self.lock:
            self.actuator_health.append(wire.decode_health(sample.payload.to_bytes()))

    def posture_after(self, t: float, reason: str):
        with self.lock:
            return next(((ta, p) for ta, p in self.postures if ta > t and p.reason == reason), None)

    def actuator_counters(self) -> dict[str, int]:
        with self.lock:
            return dict(self.actuator_health[-1].counters)

    def on_health(self, sample) -> None:
        msg = wire.decode_health(sample.payload.to_bytes())
        with self.lock:
            self.health.append((time.monotonic(), msg))

    def commands_after(self, t: float, pred=lambda c: True) -> list[tuple[float, wire.GraspCommand]]:
        with self.lock:
            return [(ta, c) for ta, c in self.commands if ta > t and pred(c)]

    def mode_after(self, t: float, mode: str) -> float | None:
        with self.lock:
            for ta, h in self.health:
                if ta > t and json.loads(h.message or "{}").get("mode") == mode:
                    return ta
        return None

    def max_gap(self, t0: float, t1: float) -> float:
        with self.lock:
            times = np.array([ta for ta, _ in self.commands if t0 <= ta <= t1])
        return float(np.diff(np.concatenate([[t0], times, [t1]])).max())


def _first(items):
    return items[0][0] if items else None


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


def test_router_restart_device_loss_hostile_commands_and_fusion_kill(tmp_path):
    dep = make_deployment(tmp_path / "dep")
    model = emg_only_model(tmp_path / "model.npz", classes=(1, 2))
    act_dir, fusion_dir = dep.out / "actuator", dep.out / "fusion"
    figures: dict[str, float] = {}
    router = SecureRouter(dep).start()
    procs = {}
    watch = Watch()
    actuator = open_device(dep, "actuator")
    monitor = open_device(dep, "monitor")
    hostile = open_device(dep, "fusion")  # the fusion peer's own certificate: the access rules let it through
    subs = [actuator.declare_subscriber(KEYS.grasp, watch.on_command),
            monitor.declare_subscriber(KEYS.health("fusion"), watch.on_health),
            monitor.declare_subscriber(KEYS.posture, watch.on_posture),
            monitor.declare_subscriber(KEYS.health("actuator"), watch.on_actuator_health)]
    try:
        procs["actuator"] = spawn_secure(dep, "actuator", "actuator", "--verify-cert", str(act_dir / "fusion-cert.pem"),
                                         "--ca", str(act_dir / "ca.pem"), "--expected-model", model_id_of(model))
        procs["fusion"] = spawn_secure(dep, "fusion", "fusion", "--model", str(model), "--no-vision", "--quiet",
                                       "--sign-key", str(fusion_dir / "key.pem"))
        procs["armband"] = spawn_secure(dep, "armband", "armband", "--driver", "replay_fixtures:armband",
                                        GG_TEST_DURATION="120")
        procs["glasses"] = spawn_secure(dep, "glasses", "glasses", "--driver", "replay_fixtures:glasses",
                                        GG_TEST_DURATION="120")
        wait_for(lambda: watch.mode_after(0, "fusion"), timeout=40, interval=0.1, what="fusion mode (all streams)")
        wait_for(lambda: watch.commands_after(time.monotonic() - 0.5, lambda c: c.cues), timeout=10,
                 what="commands")

        # 1. router killed and restarted: peers stay linked directly; new joiners get in through the router
        t_kill = time.monotonic()
        router.kill()
        wait_for(lambda: not actuator.info.routers_zid(), timeout=10, what="the router's loss seen by a peer")
        t_down = time.monotonic()
        # the outage lasts until 50 commands (~0.5 s at 100 Hz) have come over the direct peer links
        wait_for(lambda: len(watch.commands_after(t_down)) >= 50, timeout=20, what="commands while the router is down")
        t_restart = time.monotonic()
        router.start()
        late = open_device(dep, "recorder")  # joins only after the restart: needs the router and its gossip
        late_cmds = []
        late_sub = late.declare_subscriber(KEYS.grasp, lambda s: late_cmds.append(time.monotonic()))
        wait_for(lambda: late_cmds, timeout=10, interval=0.02, what="a command at a peer joining after restart")
        figures["router_restart_to_new_peer_command_s"] = late_cmds[0] - t_restart
        wait_for(lambda: actuator.info.routers_zid(), timeout=5, what="actuator re-linked to the router")
        figures["router_restart_to_actuator_relinked_s"] = time.monotonic() - t_restart
        figures["command_gap_during_router_outage_s"] = watch.max_gap(t_kill, time.monotonic())
        late_sub.undeclare()
        late.close()

        # 2. glasses killed: detected within the stale timeout, fusion degrades to EMG-only, commands go on
        t_kill = time.monotonic()
        procs["glasses"].kill()
        wait_for(lambda: watch.mode_after(t_kill, "emg_only"), timeout=5, what="emg_only mode")
        t_degraded = watch.mode_after(t_kill, "emg_only")
        figures["glasses_kill_to_emg_only_s"] = t_degraded - t_kill
        # commands go on, EMG-only: 30 of them after the health message that reported the change
        wait_for(lambda: len(watch.commands_after(t_degraded)) >= 30, timeout=10, what="EMG-only commands")
        figures["command_gap_after_glasses_kill_s"] = watch.max_gap(t_kill, time.monotonic())
        assert all(c.cues == ("emg",) for _, c in watch.commands_after(t_degraded))

        # 3. armband silenced without closing (SIGSTOP): stale → safe commands (no cue), then it comes back
        t_stop = time.monotonic()
        procs["armband"].send_signal(signal.SIGSTOP)
        wait_for(lambda: watch.commands_after(t_stop, lambda c: not c.cues), timeout=5, what="safe commands")
        figures["armband_silenced_to_safe_command_s"] = _first(watch.commands_after(t_stop, lambda c: not c.cues)) \
            - t_stop
        t_safe = _first(watch.commands_after(t_stop, lambda c: not c.cues))
        # the stall goes on until 20 safe commands more: no command with a cue while the armband is stopped
        wait_for(lambda: len(watch.commands_after(t_safe)) >= 20, timeout=10, what="safe commands go on")
        assert all(not c.cues for _, c in watch.commands_after(t_safe))
        t_cont = time.monotonic()
        procs["armband"].send_signal(signal.SIGCONT)
        wait_for(lambda: watch.commands_after(t_cont, lambda c: c.cues), timeout=10, what="commands after SIGCONT")
        figures["armband_resumed_to_command_s"] = _first(watch.commands_after(t_cont, lambda c: c.cues)) - t_cont

        # 4. hostile commands with the fusion peer's credentials: rejected, counted, the hand never obeys them
        wait_for(lambda: watch.posture_after(0, "command") and watch.actuator_health, timeout=10,
                 what="hand moved by commands")
        n_health = len(watch.actuator_health)
        wait_for(lambda: len(watch.actuator_health) > n_health, timeout=5, what="actuator health")
        c0 = watch.actuator_counters()
        assert c0["actuator.malformed"] == 0  # the real, signed commands all pass the origin check
        with watch.lock:
            real = watch.raw[-30]  # ~0.3 s old: surely processed by the actuator already (no race with it)
        attacks, ordering_rejects = hostile_commands(real, CommandSigner(fusion_dir / "key.pem"),
                                                     CommandSigner(dep.out / "armband" / "key.pem"))
        # the hostile session is linked to the router again after its restart and knows the commands'
        # subscribers: a peer sends a put only to the subscribers it has been told of, and the router's
        # declarations arrive just after the link, so a put made in between is dropped at the source and the
        # counters would wait for it in vain
        # BLOCK: a loaded machine's full queue must delay the attack, not drop it (this checks the counting)
        publisher = hostile.declare_publisher(KEYS.grasp, congestion_control=zenoh.CongestionControl.BLOCK)
        wait_for(lambda: hostile.info.routers_zid() and publisher.matching_status.matching, timeout=10,
                 what="the hostile session re-linked to the router and matching the commands' subscribers")
        # the rest of the router's declarations: the actuator declares its token after its subscriber
        wait_present(hostile, "actuator", 10, KEYS)
        t_attack = time.monotonic()
        for payload, attachment in attacks.values():
            publisher.put(payload, attachment=attachment)
        expected = len(attacks) - ordering_rejects

        def all_counted() -> bool:  # a loaded machine may deliver the large attack payloads a health period late
            c = watch.actuator_counters()
            return (c["actuator.malformed"] - c0["actuator.malformed"] >= expected
                    and c["actuator.out_of_order"] - c0["actuator.out_of_order"] >= ordering_rejects)

        try:
            wait_for(all_counted, timeout=20, interval=0.1, what="every hostile command counted")
        except TimeoutError as exc:  # which counter fell short, for the next reader of a CI log
            raise TimeoutError(f"{exc}: expected {expected} malformed and {ordering_rejects} out of order beyond "
                               f"{c0}, have {watch.actuator_counters()}") from None
        n_health = len(watch.actuator_health)
        wait_for(lambda: len(watch.actuator_health) >= n_health + 1, timeout=5, what="fresh actuator health")
        c1 = watch.actuator_counters()
        figures["hostile_commands_sent"] = len(attacks)
        figures["hostile_rejected_malformed_or_origin"] = c1["actuator.malformed"] - c0["actuator.malformed"]
        figures["hostile_rejected_out_of_order"] = c1["actuator.out_of_order"] - c0["actuator.out_of_order"]
        assert figures["hostile_rejected_malformed_or_origin"] == len(attacks) - ordering_rejects
        assert figures["hostile_rejected_out_of_order"] == ordering_rejects
        with watch.lock:
            assert all(p.grasp != FORBIDDEN for _, p in watch.postures)
            assert [p for ta, p in watch.postures if ta > t_attack and p.reason == "deadman"] == []
            assert watch.postures[-1][1].grasp != 0

        # 5. fusion killed: commands stop at once, the dead man takes the hand to the safe posture
        t_kill = time.monotonic()
        procs["fusion"].kill()
        wait_for(lambda: watch.posture_after(t_kill, "deadman"), timeout=5, what="dead-man posture")
        ta, posture = watch.posture_after(t_kill, "deadman")
        figures["fusion_kill_to_safe_posture_s"] = ta - t_kill
        tail = watch.commands_after(t_kill)
        figures["last_command_after_fusion_kill_s"] = (tail[-1][0] - t_kill) if tail else 0.0
        # order, not speed: the commands stopped, and the dead man (on the actuator's clock, this process's
        # monotonic clock) came a whole dead-man period after the last command sent before the kill
        assert posture.grasp == 0
        assert not watch.commands_after(ta)
        last_before = max((c.t for _, c in watch.commands_after(t_kill - 1.0)), default=None)
        assert last_before is not None and posture.t - last_before >= DEADMAN_S - 0.05
        assert procs["actuator"].poll() is None
        print("FAULTS", json.dumps({k: round(v, 4) for k, v in figures.items()}))
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.send_signal(signal.SIGCONT)
                proc.kill()
            proc.wait()
        for sub in subs:
            sub.undeclare()
        actuator.close()
        monitor.close()
        hostile.close()
        router.kill()


@pytest.mark.slow  # ~20 s: python3 -m pytest -m slow tests/test_faults.py -s
def test_router_restart_in_client_mode_commands_resume(tmp_path):
    """Star topology (``gazegrasp certs --mode client``): every message crosses the router, so its loss stops
    commands; they resume once the devices have reconnected (connect retry 100 ms .. 500 ms)."""
    dep = make_deployment(tmp_path / "dep", mode="client", devices=("router", "armband", "fusion", "actuator"))
    model = emg_only_model(tmp_path / "model.npz")
    router = SecureRouter(dep).start()
    watch = Watch()
    actuator = open_device(dep, "actuator")
    sub = actuator.declare_subscriber(KEYS.grasp, watch.on_command)
    procs = [spawn_secure(dep, "fusion", "fusion", "--model", str(model), "--no-vision", "--quiet"),
             spawn_secure(dep, "armband", "armband", "--driver", "replay_fixtures:armband", GG_TEST_DURATION="120")]
    try:
        wait_for(lambda: len(watch.commands_after(0, lambda c: c.cues)) >= 50, timeout=40, interval=0.1,
                 what="commands")
        t_kill = time.monotonic()
        router.kill()
        wait_for(lambda: not actuator.info.routers_zid(), timeout=10, what="the router's loss seen by a client")
        t_restart = time.monotonic()
        router.start()
        wait_for(lambda: watch.commands_after(t_restart, lambda c: c.cues), timeout=15, interval=0.02,
                 what="commands after the restart")
        resumed = _first(watch.commands_after(t_restart, lambda c: c.cues)) - t_restart
        during = watch.commands_after(t_kill + 0.05)
        print("CLIENT_MODE", json.dumps({"router_restart_to_commands_s": round(resumed, 4),
                                         "commands_during_outage": len([1 for ta, _ in during if ta < t_restart])}))
        assert resumed < 3.0
    finally:
        for proc in procs:
            proc.kill()
            proc.wait()
        sub.undeclare()
        actuator.close()
        router.kill()
