"""``gazegrasp glasses --driver neon`` against a fake of pupil-labs-realtime-api's device object (tests/neon_fake.py,
injected with ``--driver-opt factory=neon_fake:device``): no Neon simulator exists, so this tests the driver's
handling of the API's objects, not the network protocol. Gaze in scene pixels -> normalized, worn -> valid,
Companion Unix time kept and mapped to local time within 2 ms through the API's time-offset estimate, frames,
bad data counted, connection loss -> degraded + presence withdrawn, reconnect -> back."""

import json
import os

import numpy as np
import pytest

from peers.runtime import loopback
from peers.runtime.loopback import wait_for
from sim_sources.replay import decode_jpeg
from tests.glasses_driver_util import GlassesPeer, check_sent


def _records(path, kind):
    if not os.path.exists(path):
        return []
    with open(path) as f:
        return [r for r in (json.loads(line) for line in f if line.strip()) if r["kind"] == kind]


def test_neon_fake_device_gaze_frames_offset_and_reconnect(router, tmp_path, monkeypatch):
    out = tmp_path / "emitted.jsonl"
    cfg = {"out": str(out), "n": 900, "lose_after": 200, "down_s": 1.5, "offset_s": 3600.25, "bad": [100],
           "skip": [150]}
    monkeypatch.setitem(loopback.PEER_ENV, "GG_NEON_FAKE", json.dumps(cfg))
    monkeypatch.setitem(loopback.PEER_ENV, "PYTHONPATH",
                        os.pathsep.join([os.path.dirname(__file__), loopback.PEER_ENV.get("PYTHONPATH", "")]))
    peer = GlassesPeer(router.endpoint, "neon", {"factory": "neon_fake:device", "scene_size": "160x120",
                                                 "timeout": 3.0}, "--frames", "stream", "--ring", "8")
    try:
        peer.wait_synced(15)
        wait_for(lambda: len(_records(out, "gaze")) >= 200, 20, what="first connection's samples")
        h = peer.wait_health(lambda h: h.status == "degraded", 10)
        assert "device lost" in h.message and "Neon" in h.message
        wait_for(lambda: not peer.present(), 20, what="presence withdrawn")
        wait_for(lambda: len(_records(out, "gaze")) and _records(out, "gaze")[-1]["i"] == 899, 20,
                 what="all samples after the reconnect")
        gaze = _records(out, "gaze")
        peer.wait_samples(len(gaze))
        peer.wait_health(lambda h: h.status == "ok" and h.counters.get("device.reconnects", 0) >= 1)
        frames = _records(out, "frame")
        wait_for(lambda: len(peer.frames) >= len(frames), 10, what="frames")
        sent = [(r["t"], r["local"], r["x"] / 160, r["y"] / 120, r["worn"]) for r in gaze]
        check_sent(peer, sent, t_atol=1e-6)
        idx = [r["i"] for r in gaze]
        assert idx[:199] == [*range(150), *range(151, 200)] and idx[199] > 200  # lost while down, not invented
        h = peer.wait_health(lambda h: h.counters.get("rejected.backwards", 0) == 1)
        assert h.counters["rejected.nan"] == 1 and h.counters["rejected.shape"] == 1
        assert h.counters["gaps.gaze"] == 1  # sample 150; the outage is reported as device lost, not a gap
        assert [f.seq for f in peer.frames] == list(range(len(frames)))
        np.testing.assert_allclose([f.t for f in peer.frames], [r["t"] for r in frames], atol=1e-6)
        assert (peer.frames[0].width, peer.frames[0].height) == (160, 120)
        assert decode_jpeg(peer.frames[5].jpeg)[10, 10, 0] == pytest.approx((frames[5]["i"] * 9) % 256, abs=3)
    finally:
        peer.stop()
