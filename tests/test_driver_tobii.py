"""``gazegrasp glasses --driver tobii-g2`` against our Tobii Pro Glasses 2 protocol simulator (UDP, loopback).

Gaze: every sample sent arrives once, in order, with its values and validity; device µs -> s; the peer's clock
(estimated from arrivals) maps device times to local send times within 2 ms; garbage, truncated JSON, wrong
shapes, NaN, backwards and far-future times are counted and never published. Loss: the simulator goes away ->
health "degraded" with the reason and presence withdrawn; it comes back with another clock -> reconnected.
Video: an MPEG-TS file written by OpenCV, streamed by the simulator over UDP to the driver's keep-alive socket
(the glasses' live.video.unicast), decoded by OpenCV's FFmpeg backend; and a local video file.
"""

import json
import time

import cv2
import numpy as np

from edge import wire
from peers.drivers import tobii_g2
from peers.runtime.loopback import wait_for
from sim_sources.devices.glasses import TobiiG2Sim
from sim_sources.replay import decode_jpeg
from tests.glasses_driver_util import KEYS, GlassesPeer, check_sent


def _send_stream(sim, n, phase=0.0, period=0.01):
    sent = []
    for i in range(n):
        x, y = 0.5 + 0.4 * np.sin(phase + i / 20), 0.5 + 0.3 * np.cos(phase + i / 30)
        sent.append(sim.send_gaze(float(np.float32(x)), float(np.float32(y)), s=1 if i % 17 == 5 else 0))
        time.sleep(period)
    return sent


def test_tobii_gaze_values_clock_bad_input_and_reconnect(router):
    sim = TobiiG2Sim(offset_s=5000.0)
    port = sim.port
    peer = GlassesPeer(router.endpoint, "tobii-g2", {"host": "127.0.0.1", "port": port, "video": "off",
                                                      "timeout": 2.0}, "--frames", "off")
    try:
        sim.wait_client(15)
        sent = _send_stream(sim, 50)
        peer.wait_synced()
        # bad input between good samples: none of it may be published
        last_ts = int(round(sent[-1][0] * 1e6))
        for bad in (b"\xff\xfe garbage", b'{"ts": 1234', b"[1, 2, 3]", b"{}"):
            sim.send_raw(bad)
        sim.send_object({"ts": last_ts + 1000, "s": 0, "gp": [0.5]})  # wrong shape
        sim.send_object({"ts": "soon", "s": 0, "gp": [0.5, 0.5]})  # wrong type
        sim.send_raw(b'{"ts": %d, "s": 0, "gp": [NaN, 0.5]}' % (last_ts + 2000))
        sim.send_object({"ts": last_ts - 5000, "s": 0, "gp": [0.5, 0.5]})  # backwards
        sim.send_object({"ts": last_ts + 3_600_000_000, "s": 0, "gp": [0.5, 0.5]})  # an hour ahead
        sent += _send_stream(sim, 150, phase=1.0)
        peer.wait_samples(len(sent))
        # a health message counting every gaze message the test has: published after them, so nothing else
        # (an extra, a duplicate) is still on its way
        h = peer.wait_health(lambda h: h.counters.get("rejected.garbage", 0) >= 3
                             and h.counters.get("sent.gaze", 0) >= len(peer.gaze))
        assert h.counters["sent.gaze"] == len(peer.gaze)
        check_sent(peer, sent)
        assert h.counters["rejected.garbage"] == 3 and h.counters["rejected.shape"] == 3
        assert h.counters["rejected.nan"] == 1
        assert h.counters["rejected.backwards"] == 1 and h.counters["rejected.future"] == 1
        assert h.status == "ok"
        wait_for(peer.present, 20, what="the glasses peer present")  # one query may miss on a loaded machine

        sim.close()  # the glasses disappear
        h = peer.wait_health(lambda h: h.status == "degraded")
        assert "device lost" in h.message and "Tobii" in h.message
        wait_for(lambda: not peer.present(), 20, what="presence withdrawn")

        sim = TobiiG2Sim(port=port, offset_s=12.0)  # back, with a restarted (earlier) clock
        sim.wait_client(5)
        n_before = len(sent)
        more = _send_stream(sim, 60, phase=2.0)
        peer.wait_samples(n_before + len(more))
        h = peer.wait_health(lambda h: h.status == "ok" and h.counters.get("device.reconnects") == 1)
        wait_for(peer.present, 5, what="presence back")
        t, _, _ = peer.samples()
        np.testing.assert_allclose(t[n_before:], [s[0] for s in more], atol=1e-6)
        assert t[n_before] < t[n_before - 1]  # the new clock is accepted, not rejected as backwards
    finally:
        summary = peer.stop()
        sim.close()
    assert summary["sent.gaze"] == len(peer.gaze)


def _write_video(path, n=30, fourcc="MPG2"):
    w = cv2.VideoWriter(str(path), cv2.CAP_FFMPEG, cv2.VideoWriter_fourcc(*fourcc), 25, (64, 48))
    assert w.isOpened()
    for i in range(n):
        w.write(np.full((48, 64, 3), (10 + 8 * i) % 256, np.uint8))
    w.release()


def test_tobii_video_over_udp_mpegts_and_from_a_file(router, tmp_path):
    ts_file = tmp_path / "scene.ts"
    _write_video(ts_file, 50)
    sim = TobiiG2Sim()
    data = ts_file.read_bytes()
    sim.stream_video(data, len(data) / 2.0)  # 50 frames in 2 s: the glasses' 25 fps
    peer = GlassesPeer(router.endpoint, "tobii-g2", {"host": "127.0.0.1", "port": sim.port, "video": "udp"},
                       "--frames", "stream")
    try:
        sim.wait_client(15, video=True)
        wait_for(lambda: len(peer.frames) >= 20, 30, what="frames over UDP")
        for _ in range(10):
            sim.send_gaze(0.5, 0.5)
            time.sleep(0.01)
        peer.wait_samples(10)
        frames = list(peer.frames)
        assert all(np.diff([f.seq for f in frames]) > 0)  # in order (a loaded peer may skip, counted, frames)
        assert all(np.diff([f.t for f in frames]) > 0)
        assert (frames[0].width, frames[0].height) == (64, 48)
        levels = {int(decode_jpeg(f.jpeg)[24, 32].mean()) for f in frames}
        assert len(levels) > 5  # frames of the file, not a repeated one
        reply = list(peer.session.get(KEYS.frame_query, payload=wire.encode_frame_query(
            wire.FrameQuery(frames[-1].t, "before")), timeout=3.0))
        assert reply and reply[0].ok is not None
    finally:
        peer.stop()
        sim.close()

    # a local file through the same driver, played once at its frame rate (stands in for a stream)
    avi = tmp_path / "scene.avi"
    _write_video(avi, 25, "MJPG")
    drv = tobii_g2.create(host="127.0.0.1", port=9, video=str(avi), rtsp_port=8554, keepalive=1.0, timeout=1.0,
                          max_jump=5.0, jpeg_quality=90)
    try:
        frames = []
        started = time.monotonic()
        while len(frames) < 25 and time.monotonic() - started < 10:
            item = drv.read(0.1)
            if item is not None and not isinstance(item, wire.GazeSamples):
                frames.append(item)
        elapsed = time.monotonic() - started
    finally:
        drv.close()
    assert [f.seq for f in frames] == list(range(25))
    levels = [int(decode_jpeg(f.jpeg())[24, 32].mean()) for f in frames]
    np.testing.assert_allclose(levels, [(10 + 8 * i) % 256 for i in range(25)], atol=4)
    assert elapsed >= 0.9  # paced at 25 fps, not decoded as fast as possible
    np.testing.assert_allclose(np.diff([f.t for f in frames]), 0.04, atol=1e-6)  # the file's own times
    assert json.dumps(drv.counters())  # counters are plain ints


def _drain(drv, until, timeout=10.0):
    got = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline and not until(got):
        item = drv.read(0.05)
        if isinstance(item, wire.GazeSamples):
            got.append(item)
    return got


def test_tobii_clock_step_without_loss_is_taken_after_a_run_of_samples():
    """The glasses restart (or their clock is set back) faster than the loss timeout: the first 24 samples of
    the new clock are rejected as backwards, then the run is taken as a clock step and gaze flows again."""
    sim = TobiiG2Sim(offset_s=900.0)
    drv = tobii_g2.create(host="127.0.0.1", port=sim.port, video="off", rtsp_port=8554, keepalive=1.0, timeout=5.0,
                          max_jump=5.0, jpeg_quality=85)
    try:
        sim.wait_client(10)
        old = [sim.send_gaze(0.2, 0.2) for _ in range(30)]
        sim.offset_s = 10.0
        new = []
        for _ in range(40):
            new.append(sim.send_gaze(0.7, 0.7))
            time.sleep(0.002)
        got = _drain(drv, lambda g: sum(len(m.t) for m in g) >= 30 + 16)
        t = np.concatenate([m.t for m in got])
        np.testing.assert_allclose(t, [s[0] for s in old] + [s[0] for s in new[24:]], atol=1e-6)
        c = drv.counters()
        assert c["rejected.backwards"] == 24 and c["device.clock_steps"] == 1 and c["device.reconnects"] == 0
        assert abs(drv.clock() - (time.monotonic() + 10.0)) < 0.01  # the clock estimate follows the new clock
    finally:
        drv.close()
        sim.close()
