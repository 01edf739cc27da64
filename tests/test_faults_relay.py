"""Flaky links (``tests/flaky_relay.py``): the armband's and the actuator's links to the router go through
relays that stall 50–500 ms at random; the armband's link is dropped once. Real processes in the secure
profile: router, replaying armband (client, through its relay), fusion peer, recorder.

- EMG the armband's session accepted reaches the recorder, all of it, except around the dropped connection,
  and that gap is counted (recorder health ``missing``) and written to the recording (``recorder/gap``);
- grasp commands reach the actuator again within one dead-man period after every stall of its link;
- the fusion peer's armband-stale detection fires for long stalls and only during stalls (no flapping).
"""

from __future__ import annotations

import json
import signal
import threading
import time

import msgpack
import numpy as np
import pytest

from edge import wire
from edge.actuator_logic import ActuatorParams
from edge.keys import Keys
from peers.recorder import read_event_log
from peers.runtime.loopback import wait_for
from peers.runtime.stand_in_model import emg_only_model
from sim_sources import load_recording
from tests.flaky_relay import FlakyRelay
from tests.secure_util import SecureRouter, make_deployment, open_device, router_port, spawn_secure

KEYS = Keys(user="alice")
DURATION_S = 14.0
STALE_S = 0.25  # the fusion peer's default stale_after_s


def _relayed(relay: FlakyRelay) -> list[str]:
    """Flags: a client session connecting through ``relay`` only (no direct peer links around it)."""
    return ["--cfg", 'mode:"client"', "--cfg", f'connect/endpoints:["tls/{relay.endpoint}"]',
            "--cfg", "listen/endpoints:[]"]


@pytest.mark.slow
def test_stalling_and_dropping_links_lose_no_accepted_emg_silently(tmp_path):
    dep = make_deployment(tmp_path / "dep", devices=("router", "armband", "fusion", "actuator", "recorder",
                                                     "monitor"))
    model = emg_only_model(tmp_path / "model.npz")
    router = SecureRouter(dep).start()
    relay_arm = FlakyRelay(router_port(dep), seed=1).start(chaos=False)
    relay_act = FlakyRelay(router_port(dep), seed=2).start(chaos=False)
    lock = threading.Lock()
    commands: list[float] = []
    alerts: list[tuple[float, str]] = []
    health_seen: list[wire.Health] = []

    def on_command(_sample) -> None:
        with lock:
            commands.append(time.monotonic())

    def on_health(sample) -> None:
        h = wire.decode_health(sample.payload.to_bytes())
        health_seen.append(h)
        alert = json.loads(h.message or "{}").get("last_alert", "")
        with lock:
            if alert and (not alerts or alerts[-1][1] != alert):
                alerts.append((time.monotonic(), alert))

    actuator = open_device(dep, "actuator", mode="client", connect__endpoints=[f"tls/{relay_act.endpoint}"],
                           listen__endpoints=[])
    monitor = open_device(dep, "monitor")
    subs = [actuator.declare_subscriber(KEYS.grasp, on_command),
            monitor.declare_subscriber(KEYS.health("fusion"), on_health)]
    procs = {}
    try:
        procs["recorder"] = spawn_secure(dep, "record", "recorder", "--out", str(tmp_path / "rec"), "--json")
        procs["fusion"] = spawn_secure(dep, "fusion", "fusion", "--model", str(model), "--no-vision", "--quiet",
                                       "--json")
        wait_for(lambda: health_seen, timeout=40, interval=0.1, what="fusion health (up and subscribed)")
        procs["armband"] = spawn_secure(dep, "armband", "armband", "--driver", "replay_fixtures:armband", "--json",
                                        "--wait-subscribers", "10", *_relayed(relay_arm),
                                        GG_TEST_DURATION=str(DURATION_S))
        wait_for(lambda: relay_arm.connections >= 1, timeout=20, what="armband linked through its relay")
        wait_for(lambda: commands, timeout=20, interval=0.05, what="commands at the actuator")
        time.sleep(1.0)
        relay_arm.chaos(True)
        relay_act.chaos(True)
        time.sleep(DURATION_S / 2)
        relay_arm.drop_all()  # the link dies once, mid-run
        out, err = procs["armband"].communicate(timeout=DURATION_S + 30)
        relay_arm.chaos(False)
        relay_act.chaos(False)
        sent = json.loads(out.strip().splitlines()[-1])
        time.sleep(1.5)
        with lock:
            cmd_t, alert_log = np.asarray(commands), list(alerts)
        for name in ("recorder", "fusion"):
            procs[name].send_signal(signal.SIGINT)
        rec_summary = json.loads(procs["recorder"].communicate(timeout=30)[0].strip().splitlines()[-1])
        procs["fusion"].communicate(timeout=30)
    finally:
        for p in procs.values():
            if p.poll() is None:
                p.kill()
                p.wait()
        for s in subs:
            s.undeclare()
        actuator.close()
        monitor.close()
        relay_arm.close()
        relay_act.close()
        router.kill()
    print("RELAY", json.dumps({"arm_stalls": len(relay_arm.stalls), "act_stalls": len(relay_act.stalls),
                               "arm_connections": relay_arm.connections, "sent": sent.get("sent.emg"),
                               "recorder": {k: v for k, v in rec_summary.items() if "emg" in k},
                               "alerts": [a for _, a in alert_log]}))
    assert relay_arm.stalls and relay_act.stalls and relay_arm.connections >= 2  # it reconnected after the drop

    # EMG: everything the armband published is in the recording but for counted, recorded gaps
    rec = load_recording(tmp_path / "rec")
    k = np.rint(rec.emg[:, 0].astype(np.float64) / 16e-6).astype(np.int64)
    assert np.all(np.diff(k) > 0)  # in order, no duplicates
    missing = rec_summary.get("missing.emg", 0)
    assert len(rec.emg) + 20 * missing == 20 * sent["sent.emg"], (len(rec.emg), missing, sent)
    gaps = [msgpack.unpackb(p) for _, key, p in read_event_log(tmp_path / "rec" / "events.log")
            if key == KEYS.base + "/recorder/gap"]
    assert [g for g in gaps if g["stream"] == "emg"] == [] if missing == 0 else \
        sum(g["missing"] for g in gaps if g["stream"] == "emg") == missing
    assert len([g for g in gaps if g["stream"] == "emg"]) <= len(relay_arm.drops)  # only where the link died
    holes = np.diff(k)[np.diff(k) > 1]
    assert int((holes - 1).sum()) == 20 * missing

    # commands: back at the actuator within one dead-man period after every stall of its link
    deadman = ActuatorParams().deadman_s
    for start, end in relay_act.stalls:
        if end < cmd_t[-1] - deadman:
            after = cmd_t[cmd_t >= end]
            assert after.size and after[0] - end <= deadman, (start, end, after[:3])

    # stale detection: every long stall of the armband's link is noticed; no stale outside stalls / the drop
    windows = [(s, e + 0.3) for s, e in relay_arm.stalls] + [(d, d + 1.5) for d in relay_arm.drops]
    stale_t = [t for t, a in alert_log if a == "emg stale"]
    for t in stale_t:
        assert any(s <= t <= e for s, e in windows), (t, windows)
    for s, e in relay_arm.stalls:
        if e - s >= STALE_S + 0.2 and e < cmd_t[-1]:
            assert any(s <= t <= e + 0.3 for t in stale_t), (s, e, alert_log)
