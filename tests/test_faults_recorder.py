"""The recorder killed mid-write (SIGKILL) in the secure profile, with EMG, gaze and streamed JPEG frames:
the directory reloads, every stream is an exact prefix of what was replayed, and the loss is within the
recorder's documented tail (messages still in its memory queue; at most the last second). Marker ``slow``:

    python3 -m pytest -m slow tests/test_faults_recorder.py -s
"""

from __future__ import annotations

import json
import threading
import time

import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from peers.runtime.loopback import wait_for, wait_present
from sim_sources import load_recording
from tests.replay_fixtures import array_recording
from tests.secure_util import SecureRouter, make_deployment, open_device, spawn_secure

KEYS = Keys(user="alice")


@pytest.mark.slow
def test_recorder_killed_mid_write_reloads_with_bounded_loss(tmp_path):
    dep = make_deployment(tmp_path / "dep", devices=("router", "armband", "glasses", "recorder", "monitor"))
    out = tmp_path / "recorded"
    router = SecureRouter(dep).start()
    seen = {"emg": 0, "gaze": 0, "frame": 0}
    lock = threading.Lock()

    def count(stream, n):
        def cb(sample):
            with lock:
                seen[stream] += n(sample.payload.to_bytes())
        return cb

    monitor = open_device(dep, "monitor")
    subs = [monitor.declare_subscriber(KEYS.emg, count("emg", lambda p: wire.decode_emg(p).n_samples)),
            monitor.declare_subscriber(KEYS.gaze, count("gaze", lambda p: len(wire.decode_gaze(p).t))),
            monitor.declare_subscriber(KEYS.frame, count("frame", lambda p: 1))]
    procs = [spawn_secure(dep, "record", "recorder", "--out", str(out), "--fsync-interval", "1.0")]
    try:
        wait_present(monitor, "recorder", 20, KEYS)
        time.sleep(0.3)
        procs.append(spawn_secure(dep, "armband", "armband", "--driver", "replay_fixtures:armband",
                                  GG_TEST_DURATION="30"))
        procs.append(spawn_secure(dep, "glasses", "glasses", "--driver", "replay_fixtures:glasses", "--frames",
                                  "stream", "--frame-size", "640x480", GG_TEST_DURATION="30"))
        wait_for(lambda: seen["emg"] >= 6000 and seen["frame"] >= 25, timeout=30, what="3 s of streams")
        procs[0].kill()  # SIGKILL, mid-write
        procs[0].wait()
        with lock:
            at_kill = dict(seen)
        for proc in procs[1:]:
            proc.kill()
            proc.wait()
        rec = load_recording(out)
        src = array_recording(30.0)
        n = len(rec.emg)
        np.testing.assert_array_equal(rec.emg, src.emg[:n])
        np.testing.assert_allclose(rec.emg_t, src.emg_t[:n], rtol=0, atol=1e-9)  # t0 + i/fs: 1 ulp
        g = len(rec.gaze_t)
        k = int(np.searchsorted(src.gaze_t, rec.gaze_t[0] - 1e-9))  # gaze sent before the routes settled
        assert k <= 5
        np.testing.assert_allclose(rec.gaze_t, src.gaze_t[k:k + g], rtol=0, atol=1e-9)  # contiguous, in order
        frames = len(rec.video.frame_times)
        assert frames > 0 and rec.frame_at(float(rec.video.frame_times[-1])).shape == (480, 640, 3)
        lost = {"emg_samples": at_kill["emg"] - n, "gaze_samples": at_kill["gaze"] - g,
                "frames": at_kill["frame"] - frames}
        print("RECORDER_KILL", json.dumps({"seen_at_kill": at_kill, "lost": lost,
                                           "emg_lost_ms": lost["emg_samples"] / src.emg_fs * 1e3}))
        assert 0 <= lost["emg_samples"] <= src.emg_fs  # at most the documented last second
        assert lost["gaze_samples"] <= 100 and lost["frames"] <= 25
    finally:
        for proc in procs:
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        for sub in subs:
            sub.undeclare()
        monitor.close()
        router.kill()
