"""Reconnect storm: a device (the armband's own certificate) restarts 100 times within a minute (each time a
new process opens its session, publishes, closes it and exits), against a secure router and a running fusion
peer (real processes). Neither runs out of sessions or memory: their open file descriptors (one per link)
come back to where they were, their resident memory stays bounded, and the deployment works normally after.

(A session closed inside a process that keeps running leaves its peer links open in zenoh-python 1.10.2,
and the other side keeps its end until that process exits; our peers open one session per process run.)"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from peers.runtime.loopback import wait_for
from peers.runtime.stand_in_model import emg_only_model
from tests.secure_util import Collector, SecureRouter, make_deployment, open_device, peer_env, spawn_secure

KEYS = Keys(user="alice")
STORM = 100
PARALLEL = 3  # device restarts under way at once
DEVICE = ("import sys, time, zenoh\n"  # exits 1 unless it really linked to the router (a peer opens alone)
          "with zenoh.open(zenoh.Config.from_file(sys.argv[1])) as s:\n"
          "    deadline = time.monotonic() + 5\n"
          "    while not s.info.routers_zid() and time.monotonic() < deadline:\n"
          "        time.sleep(0.01)\n"
          "    s.put(sys.argv[2], bytes.fromhex(sys.argv[3]))\n"
          "    sys.exit(0 if s.info.routers_zid() else 1)\n")


def _fds(pid: int) -> int:
    return len(os.listdir(f"/proc/{pid}/fd"))


def _rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("RssAnon:"):
            return int(line.split()[1]) / 1024.0
    raise RuntimeError("no RssAnon")


@pytest.mark.slow
def test_reconnect_storm_does_not_exhaust_router_or_fusion(tmp_path):
    dep = make_deployment(tmp_path / "dep", devices=("router", "armband", "fusion", "monitor"))
    model = emg_only_model(tmp_path / "model.npz")
    router = SecureRouter(dep).start()
    fusion = spawn_secure(dep, "fusion", "fusion", "--model", str(model), "--no-vision", "--quiet", "--json")
    monitor = open_device(dep, "monitor")
    health = Collector()
    sub = monitor.declare_subscriber(KEYS.health("fusion"), health)
    try:
        wait_for(lambda: health.items, timeout=40, interval=0.1, what="fusion up")
        chunk = wire.encode_emg(wire.EmgChunk(0, 0.0, 2000.0, np.zeros((20, 12), np.float32)))
        pids = {"router": router.proc.pid, "fusion": fusion.pid}
        samples: dict[str, list[tuple[int, int, float]]] = {k: [] for k in pids}
        t0 = time.monotonic()
        running: list[subprocess.Popen] = []
        failed = 0
        for i in range(STORM):
            while len(running) >= PARALLEL:
                for p in [p for p in running if p.poll() is not None]:
                    failed += p.returncode != 0
                    running.remove(p)
                time.sleep(0.01)
            running.append(subprocess.Popen([sys.executable, "-c", DEVICE, str(dep.config_path("armband")),
                                             KEYS.emg, chunk.hex()], env=peer_env(), stderr=subprocess.DEVNULL))
            if i in (0, 20):
                for name, pid in pids.items():
                    samples[name].append((i, _fds(pid), _rss_mb(pid)))
        for p in running:
            failed += p.wait(timeout=30) != 0
        storm_s = time.monotonic() - t0
        time.sleep(3.0)  # links of the last sessions close
        after = {name: (_fds(pid), _rss_mb(pid)) for name, pid in pids.items()}
        print("STORM", {"sessions": STORM, "seconds": round(storm_s, 1), "samples": samples, "after": after})
        assert storm_s < 60.0 and failed == 0, f"{STORM} reconnects took {storm_s:.0f} s, {failed} failed"
        assert router.proc.poll() is None and fusion.poll() is None
        for name in pids:
            fds0 = samples[name][0][1]
            assert after[name][0] <= fds0 + 4, (name, samples[name], after[name])  # no link left behind
            rss20 = samples[name][1][2]
            assert after[name][1] - rss20 < 15.0, (name, samples[name], after[name])  # bounded, no per-session leak
        # and the deployment still works: a fresh device's samples arrive, the fusion peer reports
        n = len(health.items)
        wait_for(lambda: len(health.items) > n + 1, timeout=5, what="fusion health after the storm")
        seen = Collector()
        sub2 = monitor.declare_subscriber(KEYS.emg, seen)
        armband = open_device(dep, "armband")

        def delivered() -> bool:
            armband.put(KEYS.emg, chunk)
            return bool(seen.items)

        wait_for(delivered, timeout=8, interval=0.2, what="EMG after the storm")
        sub2.undeclare()
        armband.close()
        fusion.send_signal(signal.SIGINT)
        fusion.communicate(timeout=30)
        assert fusion.returncode == 0
    finally:
        if fusion.poll() is None:
            fusion.kill()
            fusion.wait()
        sub.undeclare()
        monitor.close()
        router.kill()
