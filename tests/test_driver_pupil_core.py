"""``gazegrasp glasses --driver pupil-core`` against our simulator of Pupil Capture's network API (ZMQ, loopback).

Gaze: every sample arrives once, in order; y flipped from Pupil's bottom-left origin; confidence below
min_confidence -> invalid; Pupil time published as is and mapped to local send times within 2 ms through the
peer's clock (synced to Pupil Remote's ``t`` with the lowest round trip). Frames (Frame Publisher formats bgr,
jpeg, gray) on the frame stream and the frame query. Bad input counted, never published. Loss: Pupil Capture
goes away -> degraded + presence withdrawn; it restarts with another SUB port and clock -> reconnected.
"""

import time

import msgpack
import numpy as np
import pytest

from peers.runtime.loopback import free_port, wait_for
from sim_sources.devices.glasses import PupilCoreSim
from tests.glasses_driver_util import KEYS, GlassesPeer, check_sent

pytest.importorskip("zmq")

from peers.glasses import fetch_frame
from sim_sources.replay import decode_jpeg


def _gaze(sim, n, phase=0.0):
    sent = []
    for i in range(n):
        x, yb = float(np.float32(0.5 + 0.4 * np.sin(phase + i / 15))), float(np.float32(0.5 + 0.3 * np.cos(i / 25)))
        conf = 0.3 if i % 13 == 4 else 0.95
        ts, local, x, y, conf = sim.send_gaze(x, yb, conf)
        sent.append((ts, local, x, float(np.float32(1.0 - yb)), conf >= 0.6))
        time.sleep(0.005)
    return sent


def _img(level, w=80, h=60):
    img = np.zeros((h, w, 3), np.uint8)
    img[...] = (level, 255 - level, 128)
    return img


def test_pupil_core_gaze_frames_bad_input_and_reconnect(router):
    remote = free_port()
    sim = PupilCoreSim(remote, offset_s=-300.0)
    peer = GlassesPeer(router.endpoint, "pupil-core", {"host": "127.0.0.1", "port": remote, "timeout": 3.0,
                                                        "sync_interval": 0.5}, "--frames", "stream")
    try:
        sim.wait_subscribed(b"gaze.", 15)
        sim.wait_subscribed(b"frame.world", 5)
        sent = _gaze(sim, 60)
        frames_t = [sim.send_frame(_img(40), 0, "bgr")[0]]
        sent += _gaze(sim, 20, 1.0)
        frames_t.append(sim.send_frame(_img(120), 1, "jpeg")[0])
        frames_t.append(sim.send_frame(_img(200)[..., 0].copy(), 2, "gray")[0])
        # bad input on the link
        last = sent[-1][0]
        sim.send_multipart([b"gaze.3d.01.", b"\xc1\xc1 not msgpack"])
        sim.send_multipart([b"gaze.3d.01.", msgpack.packb({"norm_pos": [0.5, 0.5], "confidence": 0.9})[:-4]])
        sim.send_multipart([b"gaze.3d.01."])
        sim.send_multipart([b"gaze.3d.01.", msgpack.packb([1, 2])])
        sim.send_multipart([b"gaze.3d.01.", msgpack.packb({"norm_pos": [0.5], "confidence": 0.9,
                                                           "timestamp": last + 1})])
        sim.send_multipart([b"gaze.3d.01.", msgpack.packb({"norm_pos": [float("nan"), 0.5], "confidence": 0.9,
                                                           "timestamp": last + 1})])
        sim.send_gaze(0.5, 0.5, 0.9, t=last - 0.5)  # backwards
        sim.send_multipart([b"frame.world", msgpack.packb({"width": 80, "height": 60, "index": 3, "format": "bgr",
                                                           "timestamp": sim.pupil_time()}), b"\x00" * 100])
        sent += _gaze(sim, 60, 2.0)
        peer.wait_synced()
        peer.wait_samples(len(sent))
        wait_for(lambda: len(peer.frames) >= 3, 10, what="3 frames")
        # a health message counting every message the test has: published after them, nothing else on its way
        h = peer.wait_health(lambda h: h.counters.get("sent.gaze", 0) >= len(peer.gaze)
                             and h.counters.get("sent.frame", 0) >= len(peer.frames))
        assert h.counters["sent.gaze"] == len(peer.gaze) and h.counters["sent.frame"] == len(peer.frames)
        check_sent(peer, sent)
        assert [f.seq for f in peer.frames] == [0, 1, 2]
        np.testing.assert_allclose([f.t for f in peer.frames], frames_t, atol=1e-9)
        assert decode_jpeg(peer.frames[0].jpeg)[5, 5].tolist() == pytest.approx([128, 215, 40], abs=3)  # BGR in
        assert decode_jpeg(peer.frames[1].jpeg)[5, 5].tolist() == pytest.approx([128, 135, 120], abs=3)
        assert decode_jpeg(peer.frames[2].jpeg)[5, 5, 0] == pytest.approx(200, abs=3)
        assert fetch_frame(peer.session, KEYS.frame_query, frames_t[1], "before").t == frames_t[1]
        h = peer.wait_health(lambda h: h.counters.get("rejected.frame_shape", 0) == 1)
        c = h.counters
        assert c["rejected.garbage"] == 3 and c["rejected.shape"] == 2 and c["rejected.nan"] == 1, c
        assert c["rejected.backwards"] == 1 and h.status == "ok"
        wait_for(peer.present, 20, what="the glasses peer present")  # one query may miss on a loaded machine

        sim.close()  # Pupil Capture quits
        h = peer.wait_health(lambda h: h.status == "degraded")
        assert "device lost" in h.message and "Pupil Remote" in h.message
        wait_for(lambda: not peer.present(), 20, what="presence withdrawn")

        sim = PupilCoreSim(remote, offset_s=50.0)  # restarted: new SUB port, new Pupil clock
        sim.wait_subscribed(b"gaze.", 15)
        n_before = len(sent)
        more = _gaze(sim, 40)
        peer.wait_samples(n_before + len(more))
        peer.wait_health(lambda h: h.status == "ok" and h.counters.get("device.reconnects", 0) >= 1)
        wait_for(peer.present, 5, what="presence back")
        t, xy, _ = peer.samples()
        np.testing.assert_allclose(t[n_before:], [s[0] for s in more], atol=1e-9)
        np.testing.assert_allclose(xy[n_before:, 1], [s[3] for s in more], atol=1e-6)
    finally:
        peer.stop()
        sim.close()


def test_pupil_core_starts_the_frame_publisher_and_says_when_frames_are_missing(router):
    # the usual case: Pupil Capture runs without its Frame Publisher plugin, so no frame.world arrives
    remote = free_port()
    sim = PupilCoreSim(remote, offset_s=-300.0)
    peer = GlassesPeer(router.endpoint, "pupil-core", {"host": "127.0.0.1", "port": remote, "frame_timeout": 1.0,
                                                        "frame_format": "bgr"}, "--frames", "stream")
    try:
        sim.wait_subscribed(b"frame.world", 15)
        wait_for(lambda: sim.notifications, 10, what="a notification to Pupil Remote")
        assert sim.notifications[0] == {"subject": "start_plugin", "name": "Frame_Publisher",
                                        "args": {"format": "bgr"}}
        assert "notify.start_plugin" in sim.requests
        _gaze(sim, 10)  # gaze flows, frames do not: degraded with the reason, the device stays present
        h = peer.wait_health(lambda h: h.status == "degraded")
        assert "no scene frames within 1 s" in h.message and "Frame Publisher" in h.message, h.message
        wait_for(peer.present, 20, what="the glasses peer still present while degraded")
        sim.send_frame(_img(40), 0, "bgr")  # the plugin started after all
        wait_for(lambda: len(peer.frames) >= 1, 10, what="a frame")
        peer.wait_health(lambda h: h.status == "ok")
    finally:
        peer.stop()
        sim.close()


def test_pupil_core_frame_options_are_checked(tmp_path):
    import subprocess
    import sys

    r = subprocess.run([sys.executable, "-m", "peers.cli", "glasses", "--driver", "pupil-core", "--driver-opt",
                        "frame_format=png", "-e", "tcp/127.0.0.1:1", "--no-multicast-scouting"],
                       capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "frame_format must be one of jpeg, bgr, gray, yuv" in r.stderr, r.stderr
