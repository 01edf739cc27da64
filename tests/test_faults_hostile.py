"""Hostile input with valid credentials: a second session holding the armband's own certificate injects bad
EMG into a running secure deployment (router, replaying armband, fusion peer as real processes).

Every injected message must be rejected and counted by the fusion peer, which keeps running and keeps
commanding from the real armband's samples only: at the end, the fusion peer has accepted exactly the
samples the real armband sent, and exactly as many rejections as messages injected.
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
from peers.runtime.loopback import wait_for
from peers.runtime.stand_in_model import emg_only_model
from tests.secure_util import SecureRouter, make_deployment, open_device, spawn_secure

KEYS = Keys(user="alice")


def hostile_emg(real: wire.EmgChunk, real_payload: bytes, near_future: bool = False) -> dict[str, bytes]:
    """Named hostile payloads built around a real chunk (same channel count and rate)."""
    x = real.samples.copy()
    nan = x.copy()
    nan[3, 2] = np.nan
    inf = x.copy()
    inf[0, 0] = np.inf
    raw = msgpack.unpackb(real_payload, raw=False)

    def repack(**changes) -> bytes:
        return msgpack.packb({**raw, **changes}, use_bin_type=True)

    def chunk(**changes) -> bytes:
        fields = {"seq": real.seq + 10_000, "t0": real.t0, "fs": real.fs, "samples": x, **changes}
        return wire.encode_emg(wire.EmgChunk(**fields))

    if near_future:  # plausible samples 2 s ahead: inside the pipeline's 5 s future tolerance
        return {"near_future": chunk(t0=real.t0 + 2.0)}
    return {
        "garbage": b"\xc1\xff\x00 not msgpack",
        "truncated": real_payload[: len(real_payload) // 2],
        "not_a_map": msgpack.packb([1, 2, 3]),
        "wrong_version": repack(v=99),
        "wrong_kind": repack(k="grasp"),
        "oversized": b"\x00" * (wire.MAX_EMG_SAMPLES * wire.MAX_EMG_CHANNELS * 4 + 4096),
        "length_mismatch": repack(n=real.n_samples + 1),
        "nan_samples": repack(x=nan.astype("<f4").tobytes()),
        "inf_samples": repack(x=inf.astype("<f4").tobytes()),
        "nan_time": repack(t0=float("nan")),
        "bool_as_int": repack(seq=True),
        "wrong_channels": chunk(samples=np.zeros((x.shape[0], x.shape[1] - 1), np.float32)),
        "replayed": real_payload,  # an exact copy of a chunk already processed
        "time_travel_past": chunk(t0=real.t0 - 3600.0),
        "time_travel_future": chunk(t0=real.t0 + 3600.0),
    }


def _rejected(health: wire.Health) -> int:
    return sum(v for k, v in health.counters.items() if k.startswith("rejected.emg"))


def test_hostile_emg_from_a_credentialed_peer_is_rejected_and_counted(tmp_path):
    _run_attack(tmp_path, near_future=False)


def test_near_future_emg_does_not_displace_real_samples(tmp_path):
    """A forged chunk 2 s ahead (inside future_tolerance_s) is held, displaced by the real chunk for that time
    and counted as rejected; it never makes real EMG 'late' (edge.pipeline, future_hold_s)."""
    _run_attack(tmp_path, near_future=True)


def _run_attack(tmp_path, near_future: bool) -> None:
    dep = make_deployment(tmp_path / "dep", devices=("router", "armband", "fusion", "actuator", "monitor"))
    model = emg_only_model(tmp_path / "model.npz")
    router = SecureRouter(dep).start()
    commands: list[tuple[float, wire.GraspCommand]] = []
    health: list[wire.Health] = []
    real: list[tuple[wire.EmgChunk, bytes]] = []
    lock = threading.Lock()

    def on_command(s):
        with lock:
            commands.append((time.monotonic(), wire.decode_grasp(s.payload.to_bytes())))

    def on_health(s):
        with lock:
            health.append(wire.decode_health(s.payload.to_bytes()))

    def on_emg(s):
        payload = s.payload.to_bytes()
        try:
            chunk = wire.decode_emg(payload)
        except wire.WireError:  # the injected payloads reach this observer too
            return
        with lock:
            real.append((chunk, payload))

    actuator, monitor = open_device(dep, "actuator"), open_device(dep, "monitor")
    hostile = open_device(dep, "armband")  # the armband's own, valid certificate
    subs = [actuator.declare_subscriber(KEYS.grasp, on_command),
            monitor.declare_subscriber(KEYS.health("fusion"), on_health)]
    fusion = spawn_secure(dep, "fusion", "fusion", "--model", str(model), "--no-vision", "--quiet", "--json")
    armband = None
    try:
        wait_for(lambda: health, timeout=40, interval=0.1, what="fusion health")  # fusion up and subscribed
        armband = spawn_secure(dep, "armband", "armband", "--driver", "replay_fixtures:armband", "--json",
                               "--wait-subscribers", "10", GG_TEST_DURATION="6")
        wait_for(lambda: [c for _, c in commands if c.cues], timeout=20, interval=0.05, what="commands")
        subs.append(monitor.declare_subscriber(KEYS.emg, on_emg))
        wait_for(lambda: len(real) >= 20, timeout=5, what="real EMG seen")
        with lock:
            chunk, payload = real[-10]
        attacks = hostile_emg(chunk, payload, near_future)
        t_attack = time.monotonic()
        for _ in range(2):
            for payload in attacks.values():
                hostile.put(KEYS.emg, payload)
            time.sleep(0.1)
        injected = 2 * len(attacks)
        out, err = armband.communicate(timeout=20)  # the replay ends by itself
        sent = json.loads(out.strip().splitlines()[-1])
        n_before = len(health)
        wait_for(lambda: len(health) >= n_before + 2, timeout=5, what="fresh fusion health")
        assert fusion.poll() is None, fusion.stderr.read()
        with lock:
            last = health[-1]
            cmds = list(commands)
        fusion.send_signal(signal.SIGINT)
        fout, ferr = fusion.communicate(timeout=30)
        assert fusion.returncode == 0, ferr
        summary = json.loads(fout.strip().splitlines()[-1])
        rejected_by_reason = {k: v for k, v in last.counters.items() if k.startswith("rejected.emg") and v}
        print("HOSTILE", json.dumps({"injected": injected, "kinds": sorted(attacks), "rejected": _rejected(last),
                                     "by_reason": rejected_by_reason, "fusion_rejected_total": summary["rejected"]}))
        # every injected message was rejected and counted, and nothing of it entered the pipeline
        assert _rejected(last) == injected
        # (chunks that arrived before the fusion peer's first clock burst and were too old by then are dropped
        # and counted apart: peers.fusion ``dropped_unsynced``)
        real_chunks = sent["sent.emg"] - last.counters.get("dropped_unsynced.emg", 0)
        assert last.counters["accepted.emg"] == real_chunks * 20, json.dumps([sent, last.counters])
        # commands went on during the attack, and none answers a time-travelled sample
        during = [ta for ta, c in cmds if c.cues and ta > t_attack - 0.2]
        assert during and float(np.diff([t_attack - 0.2, *during]).max()) < 0.5
        emg_t = np.array([c.source_t["emg"] for _, c in cmds if c.cues])
        assert np.all(np.diff(emg_t) >= 0) and emg_t.max() < chunk.t0 + 10.0
    finally:
        for proc in (fusion, armband):
            if proc is not None and proc.poll() is None:
                proc.kill()
                proc.wait()
        for sub in subs:
            sub.undeclare()
        for s in (actuator, monitor, hostile):
            s.close()
        router.kill()


def test_actuator_rejects_a_command_from_the_future():  # fixed by H5: ActuatorParams.max_future_s
    from edge.actuator_logic import ActuatorLogic
    from edge.taxonomy import GRASPS

    logic = ActuatorLogic()
    logic.start(0.0)
    assert logic.on_command(1.0, 100.0, 1, GRASPS[1], 1, t_local=0.99) is not None  # a real command, 10 ms old
    logic.on_command(1.4, 3700.0, 7, GRASPS[7], 2, t_local=3600.4)  # forged: an hour ahead of the clock map
    assert logic.grasp == 1  # the forged one must not move the hand...
    change = logic.on_command(1.71, 100.71, 2, GRASPS[2], 3, t_local=1.70)
    assert change is not None and logic.grasp == 2  # ...nor lock out the real ones
