"""Device peers killed and restarted under a running fusion peer, as real processes over loopback Zenoh.

The armband and the glasses replay (``replay_fixtures``) with injected device-clock offsets; each is killed
(SIGKILL) and restarted with another offset (and its replay clock starts afresh), as a rebooted device would
come back. Nothing else is
restarted. The fusion peer must see each device leave and return (presence), re-measure its clock before
mapping its new samples (so none is rejected as late or future), go to safe commands while the armband is away
and EMG-only while the glasses are, and return to full fusion with commands resumed.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time

import zenoh

from edge import wire
from edge.keys import Keys
from peers.runtime.loopback import PEER_ENV, Router, loopback_flags, open_test_session, stop_peer, wait_for
from peers.runtime.stand_in_model import emg_only_model
from peers.runtime.supervision import spawn

KEYS = Keys()
ENV = {**PEER_ENV, "PYTHONPATH": os.pathsep.join([os.path.dirname(__file__), PEER_ENV.get("PYTHONPATH", "")]),
       "GG_TEST_DURATION": "120"}


def _spawn(log_dir, name: str, endpoint: str, *argv: str) -> subprocess.Popen:
    log = open(log_dir / f"{name}.log", "a")  # noqa: SIM115 - closed with the process by the OS
    return spawn([*argv, *loopback_flags(endpoint)], env=ENV, stdout=log, stderr=subprocess.STDOUT)


def _device(log_dir, endpoint: str, device: str, offset_s: float) -> subprocess.Popen:
    return _spawn(log_dir, device, endpoint, device, "--driver", f"replay_fixtures:{device}",
                  "--clock-offset", str(offset_s))


class Watch:
    def __init__(self) -> None:
        self.commands: list[tuple[float, wire.GraspCommand]] = []
        self.health: list[tuple[float, wire.Health]] = []
        self.presence: list[tuple[float, str, bool]] = []

    def on_command(self, s: zenoh.Sample) -> None:
        self.commands.append((time.monotonic(), wire.decode_grasp(s.payload.to_bytes())))

    def on_health(self, s: zenoh.Sample) -> None:
        self.health.append((time.monotonic(), wire.decode_health(s.payload.to_bytes())))

    def on_presence(self, s: zenoh.Sample) -> None:
        device = str(s.key_expr).split("/")[-2]
        self.presence.append((time.monotonic(), device, s.kind == zenoh.SampleKind.PUT))

    def commands_after(self, t: float, cues: tuple[str, ...]) -> list[tuple[float, wire.GraspCommand]]:
        return [(ta, c) for ta, c in list(self.commands) if ta > t and tuple(c.cues) == cues]

    def mode_after(self, t: float, mode: str) -> bool:
        return any(ta > t and json.loads(h.message or "{}").get("mode") == mode for ta, h in list(self.health))

    def last_health(self) -> wire.Health:
        return self.health[-1][1]

    def seen(self, t: float, device: str, here: bool) -> bool:
        return any(ta > t and d == device and p == here for ta, d, p in list(self.presence))


def test_killed_devices_restart_with_new_clocks_and_fusion_follows(tmp_path):
    model = emg_only_model(tmp_path / "model.npz", classes=(1, 2))
    watch = Watch()
    procs: dict[str, subprocess.Popen] = {}
    with Router() as router:
        session = open_test_session(router.endpoint)
        subs = [session.declare_subscriber(KEYS.grasp, watch.on_command),
                session.declare_subscriber(KEYS.health("fusion"), watch.on_health),
                session.liveliness().declare_subscriber(KEYS.alive_all, watch.on_presence, history=True)]
        try:
            procs["fusion"] = _spawn(tmp_path, "fusion", router.endpoint, "fusion", "--model", str(model),
                                     "--no-vision", "--json")
            wait_for(lambda: watch.seen(0, "fusion", True), 60, what="fusion present")
            procs["armband"] = _device(tmp_path, router.endpoint, "armband", 40.0)
            procs["glasses"] = _device(tmp_path, router.endpoint, "glasses", -20.0)
            wait_for(lambda: watch.mode_after(0, "fusion") and watch.commands_after(0, ("emg",)), 40,
                     what="fusion mode and commands")

            offsets = {dev: watch.last_health().rates[f"clock.{dev}.offset_ms"] for dev in ("armband", "glasses")}
            # the armband reboots: gone (safe commands), back on another clock, followed without rejects
            t_kill = time.monotonic()
            procs["armband"].kill()
            procs["armband"].wait()
            wait_for(lambda: watch.seen(t_kill, "armband", False), 10, what="armband leaves")
            wait_for(lambda: watch.commands_after(t_kill, ()), 5, what="safe commands")
            t_safe = watch.commands_after(t_kill, ())[0][0]
            t_back = time.monotonic()
            procs["armband"] = _device(tmp_path, router.endpoint, "armband", 37.0)
            wait_for(lambda: watch.seen(t_back, "armband", True), 30, what="armband returns")
            wait_for(lambda: len(watch.commands_after(t_back, ("emg",))) >= 100, 30, what="commands resume")
            first = watch.commands_after(t_back, ("emg",))[0][0]
            returned = next(ta for ta, d, p in watch.presence if ta > t_back and d == "armband" and p)
            resume_s = first - returned
            # order, not speed: once safe, no EMG command until the armband is back
            assert not [ta for ta, _ in watch.commands_after(t_safe, ("emg",)) if ta < returned]

            # the glasses reboot: EMG-only meanwhile, then full fusion again
            t_kill = time.monotonic()
            procs["glasses"].kill()
            procs["glasses"].wait()
            wait_for(lambda: watch.mode_after(t_kill, "emg_only"), 10, what="emg_only mode")
            t_back = time.monotonic()
            procs["glasses"] = _device(tmp_path, router.endpoint, "glasses", -23.0)
            wait_for(lambda: watch.seen(t_back, "glasses", True), 30, what="glasses return")
            wait_for(lambda: watch.mode_after(t_back, "fusion"), 30, what="fusion mode again")

            n = len(watch.health)
            wait_for(lambda: len(watch.health) > n + 1, 5, what="fresh health")
            h = watch.last_health()
            assert h.counters["clock_resync.armband"] == 1 and h.counters["clock_resync.glasses"] == 1
            for dev in ("armband", "glasses"):  # a replay's clock restarts with the process: it stepped
                assert abs(h.rates[f"clock.{dev}.offset_ms"] - offsets[dev]) > 1000.0
            rejected = {k: v for k, v in h.counters.items() if k.startswith("rejected.") and v}
            assert not any(k.startswith("rejected.emg.") for k in rejected), rejected
            # gaze of the returning glasses held for their clock (one probe, <= 50 ms) while EMG went on alone
            # is older than the EMG already processed: rejected as late, counted; nothing else is rejected
            assert set(rejected) <= {"rejected.gaze.late"} and rejected.get("rejected.gaze.late", 0) <= 10, rejected
            print("RESTART", json.dumps({"armband_return_to_command_s": round(resume_s, 3), "rejected": rejected}))
            assert procs["fusion"].poll() is None
        finally:
            for name in ("armband", "glasses"):
                if name in procs and procs[name].poll() is None:
                    procs[name].kill()
                    procs[name].wait()
            if "fusion" in procs:
                code = stop_peer(procs["fusion"], signal.SIGINT, timeout=20)
                assert code == 0, (tmp_path / "fusion.log").read_text()[-3000:]
            for sub in subs:
                sub.undeclare()
            session.close()
