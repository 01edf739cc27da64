"""A frame burst and a slow frame subscriber must not cost EMG: every EMG sample arrives, in order, on time.

Real processes in the secure profile: router, replaying armband (2 kHz, 10 ms chunks), glasses streaming
1920x1080 JPEG frames at 4x speed (100 frames/s), and a subscriber process that takes 0.2 s per frame.
The EMG subscriber (the fusion peer's identity) measures each chunk's arrival lateness: arrival time minus
the time its last sample was captured, relative to the least-late chunk (the clocks' offset cancels).
Figures (``pytest -s``): ``BURST {...}`` with lateness p50/p99/max before and during the burst.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from peers.runtime.loopback import wait_for
from tests.secure_util import SecureRouter, make_deployment, open_device, peer_env, spawn_secure

KEYS = Keys(user="alice")

SLOW_SUBSCRIBER = """
import sys, time, zenoh
seen = []
with zenoh.open(zenoh.Config.from_file(sys.argv[1])) as s:
    sub = s.declare_subscriber(sys.argv[2], lambda smp: (seen.append(1), time.sleep(0.2)))
    print("ready", flush=True)
    sys.stdin.read()
    sub.undeclare()
print(len(seen), flush=True)
"""


@pytest.mark.slow  # ~16 s: run with  python3 -m pytest -m slow tests/test_faults_burst.py -s
def test_frame_burst_and_slow_subscriber_do_not_delay_or_drop_emg(tmp_path):
    dep = make_deployment(tmp_path / "dep", devices=("router", "armband", "glasses", "fusion", "recorder"))
    router = SecureRouter(dep).start()
    arrivals: list[tuple[float, wire.EmgChunk]] = []
    lock = threading.Lock()

    def on_emg(s) -> None:
        t = time.monotonic()
        msg = wire.decode_emg(s.payload.to_bytes())
        with lock:
            arrivals.append((t, msg))

    fusion = open_device(dep, "fusion")
    sub = fusion.declare_subscriber(KEYS.emg, on_emg)
    procs = []
    try:
        slow = subprocess.Popen([sys.executable, "-c", SLOW_SUBSCRIBER, str(dep.config_path("recorder")), KEYS.frame],
                                stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, env=peer_env())
        procs.append(slow)
        assert slow.stdout.readline().strip() == "ready"
        armband = spawn_secure(dep, "armband", "armband", "--driver", "replay_fixtures:armband", "--json",
                               "--wait-subscribers", "10", GG_TEST_DURATION="9")
        procs.append(armband)
        wait_for(lambda: len(arrivals) >= 150, timeout=20, what="1.5 s of EMG before the burst")
        t_burst = time.monotonic()
        glasses = spawn_secure(dep, "glasses", "glasses", "--driver", "replay_fixtures:glasses", "--frames", "stream",
                               "--frame-size", "1920x1080", "--speed", "4", "--json", GG_TEST_DURATION="20")
        procs.append(glasses)
        out, _ = armband.communicate(timeout=30)
        sent = json.loads(out.strip().splitlines()[-1])
        time.sleep(0.3)
        gout, _ = glasses.communicate(timeout=30)
        frames_sent = json.loads(gout.strip().splitlines()[-1]).get("sent.frame", 0)
        slow.stdin.close()
        slow_out = slow.stdout.readline()  # (the process may then linger at exit: killed below)
        with lock:
            got = list(arrivals)
        seqs = np.array([c.seq for _, c in got])
        assert len(got) == sent["sent.emg"] and np.array_equal(seqs, np.arange(seqs[0], seqs[0] + len(seqs)))
        end_t = np.array([c.t0 + (c.n_samples - 1) / c.fs for _, c in got])
        arrival = np.array([t for t, _ in got])
        late = (arrival - end_t) - (arrival - end_t).min()
        before, during = late[arrival < t_burst], late[arrival >= t_burst + 0.5]
        figures = {"emg_chunks": len(got), "emg_lost": int(sent["sent.emg"] - len(got)), "frames_sent": frames_sent,
                   "frames_taken_by_slow_subscriber": int(slow_out.strip() or 0)}
        for name, v in (("before", before), ("during", during)):
            figures.update({f"late_{name}_ms_p50": float(np.percentile(v, 50) * 1e3),
                            f"late_{name}_ms_p99": float(np.percentile(v, 99) * 1e3),
                            f"late_{name}_ms_max": float(v.max() * 1e3)})
        print("BURST", json.dumps({k: round(v, 2) for k, v in figures.items()}))
        assert frames_sent > 100  # the burst really happened
        assert figures["late_during_ms_p99"] < 50.0  # EMG kept its deadline (a few 10 ms ticks at most)
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        sub.undeclare()
        fusion.close()
        router.kill()
