"""``gazegrasp glasses --driver lsl --frames off`` against real pylsl outlets in the layouts of Pupil Capture's
LSL relay (labelled channels confidence / norm_pos_x / norm_pos_y, bottom-left origin) and Pupil Labs' Neon
relay (x, y in scene pixels). Every sample arrives in order with its values and LSL-clock timestamps (mapped
to local time within 2 ms); NaN times and backwards times are counted; the outlet closing -> device lost;
a new outlet -> reconnected."""

import time
import uuid

import numpy as np
import pytest

from peers.runtime.loopback import wait_for
from tests.glasses_driver_util import GlassesPeer, check_sent

pylsl = pytest.importorskip("pylsl")


def _outlet(name, labels):
    info = pylsl.StreamInfo(name, "Gaze", len(labels), 200.0, pylsl.cf_double64, str(uuid.uuid4()))
    chans = info.desc().append_child("channels")
    for label in labels:
        chans.append_child("channel").append_child_value("label", label)
    return pylsl.StreamOutlet(info)


def _wait_consumer(outlet):
    assert outlet.wait_for_consumers(15)  # the inlet is connected: it gets every sample pushed from now on


def _push_pupil(outlet, n, phase=0.0):
    sent = []
    for i in range(n):
        conf = 0.2 if i % 11 == 3 else 0.9
        x, yb = 0.5 + 0.4 * np.sin(phase + i / 10), 0.5 + 0.3 * np.cos(i / 17)
        local = time.monotonic()
        ts = pylsl.local_clock()
        outlet.push_sample([conf, x, yb, 1.0], ts)
        sent.append((ts, local, float(np.float32(x)), float(np.float32(1 - yb)), conf >= 0.6))
        time.sleep(0.005)
    return sent


def test_lsl_gaze_pupil_capture_layout_bad_input_and_reconnect(router):
    name = f"pupil_capture_{uuid.uuid4().hex[:8]}"
    labels = ["confidence", "norm_pos_x", "norm_pos_y", "gaze_point_3d_x"]
    outlet = _outlet(name, labels)
    peer = GlassesPeer(router.endpoint, "lsl", {"name": name, "layout": "auto", "timeout": 3.0}, "--frames", "off")
    try:
        _wait_consumer(outlet)
        sent = _push_pupil(outlet, 80)
        outlet.push_sample([0.9, 0.5, 0.5, 1.0], sent[-1][0] - 0.5)  # backwards
        outlet.push_sample([0.9, 0.5, 0.5, 1.0], float("nan"))  # NaN time
        sent += _push_pupil(outlet, 40, 1.0)
        peer.wait_synced()
        peer.wait_samples(len(sent))
        # a health message counting every gaze message the test has: published after them, nothing else on its way
        h = peer.wait_health(lambda h: h.counters.get("sent.gaze", 0) >= len(peer.gaze))
        assert h.counters["sent.gaze"] == len(peer.gaze)
        check_sent(peer, sent, t_atol=1e-3)  # LSL's clock-sync correction (same host: µs)
        h = peer.wait_health(lambda h: h.counters.get("rejected.backwards", 0) >= 1)
        assert h.counters["rejected.backwards"] == 1 and h.counters["rejected.nan"] == 1
        assert h.status == "ok"
        wait_for(peer.present, 20, what="the glasses peer present")  # one query may miss on a loaded machine

        del outlet  # the relay stops
        h = peer.wait_health(lambda h: h.status == "degraded", 15)
        assert "device lost" in h.message and "LSL gaze stream" in h.message
        wait_for(lambda: not peer.present(), 20, what="presence withdrawn")
        outlet = _outlet(name, labels)
        _wait_consumer(outlet)
        n_before = len(sent)
        more = _push_pupil(outlet, 30, 2.0)
        peer.wait_samples(n_before + len(more))
        peer.wait_health(lambda h: h.status == "ok" and h.counters.get("device.reconnects", 0) >= 1)
        wait_for(peer.present, 5, what="presence back")
        t, _, _ = peer.samples()
        np.testing.assert_allclose(t[n_before:], [s[0] for s in more], atol=1e-3)
    finally:
        summary = peer.stop()
    assert summary["sent.gaze"] == len(peer.gaze)


def test_lsl_gaze_neon_layout_pixels_to_normalized(router):
    name = f"neon_{uuid.uuid4().hex[:8]}"
    outlet = _outlet(name, ["x", "y", "pupil_diameter_left"])
    peer = GlassesPeer(router.endpoint, "lsl", {"name": name, "layout": "neon", "scene_size": "1600x1200"},
                       "--frames", "off")
    try:
        _wait_consumer(outlet)
        sent = []
        for i in range(60):
            px, py = 100.0 + 20 * i, 1100.0 - 15 * i
            nan = i == 7  # Neon: no gaze -> NaN -> published invalid
            local, ts = time.monotonic(), pylsl.local_clock()
            outlet.push_sample([float("nan") if nan else px, py, 3.5], ts)
            sent.append((ts, local, float(np.float32(px / 1600)), float(np.float32(py / 1200)), not nan))
            time.sleep(0.005)
        peer.wait_synced()
        peer.wait_samples(len(sent))
        check_sent(peer, sent, t_atol=1e-3)  # LSL's clock-sync correction (same host: µs)
    finally:
        peer.stop()
