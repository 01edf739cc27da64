"""``gazegrasp lsl-bridge`` (real process) republishes EMG, gaze, fixations, grasp commands and postures as LSL
outlets; a plain pylsl inlet resolves them by source_id, checks the metadata (type, channel labels, units,
nominal rate), the values, and that every timestamp is the sender's time mapped to this machine's LSL clock
through the bridge's clock sync (the test session serves the armband's, glasses' and fusion's clocks with
known offsets) within 2 ms, also after the armband comes back with another clock."""

import json
import time

import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from peers.lsl_bridge import _streams
from peers.runtime.clock import serve_clock
from peers.runtime.loopback import Router, open_test_session, spawn_peer, stop_peer, wait_for

pylsl = pytest.importorskip("pylsl")
KEYS = Keys(user="bridgetest")
OFFSETS = {"armband": 100.0, "glasses": -20.0, "fusion": 3.5}


def _labels(info):
    out, ch = [], info.desc().child("channels").child("channel")
    while not ch.empty():
        out.append((ch.child_value("label"), ch.child_value("unit")))
        ch = ch.next_sibling()
    return out


def _pull_all(inlet, n, timeout=10.0):
    data, stamps = [], []
    deadline = time.monotonic() + timeout
    while len(stamps) < n and time.monotonic() < deadline:
        d, t = inlet.pull_chunk(timeout=0.1, min_samples=1)
        data += d
        stamps += t
    return data, np.asarray(stamps)


def test_lsl_bridge_streams_metadata_values_and_clock_mapping():
    offsets = dict(OFFSETS)
    with Router() as router, open_test_session(router.endpoint) as s:
        clocks = [serve_clock(s, KEYS.clock(dev), lambda dev=dev: time.monotonic() + offsets[dev])
                  for dev in offsets]
        proc = spawn_peer("lsl-bridge", "--user", "bridgetest", "--emg-channels", "4", "--emg-rate", "1000",
                          "--json", endpoint=router.endpoint)
        inlets = {}
        try:
            for stream in ("emg", "gaze", "fixation", "grasp", "posture"):
                found = pylsl.resolve_bypred(f"source_id='gazegrasp/bridgetest/{stream}'", 1, 15)
                assert found, f"no LSL outlet for {stream}"
                inlets[stream] = pylsl.StreamInlet(found[0])
                inlets[stream].open_stream(timeout=5)
            info = inlets["emg"].info(5)
            assert (info.type(), info.channel_count(), info.nominal_srate()) == ("EMG", 4, 1000.0)
            assert _labels(info) == [(f"emg{i}", "volts") for i in range(1, 5)]
            ginfo = inlets["gaze"].info(5)
            assert ginfo.type() == "Gaze" and [lab for lab, _ in _labels(ginfo)] == ["x", "y", "valid"]
            assert inlets["grasp"].info(5).type() == "Markers"
            pubs = {k: s.declare_publisher(getattr(KEYS, k)) for k in ("emg", "gaze", "fixation", "grasp", "posture")}
            wait_for(lambda: all(p.matching_status.matching for p in pubs.values()), 15, what="bridge subscribed")

            emg_sent, gaze_sent = [], []
            for k in range(30):
                local0 = time.monotonic()
                samples = (np.arange(40, dtype=np.float32).reshape(10, 4) + 40 * k) * 1e-6
                chunk = wire.EmgChunk(k, local0 + offsets["armband"], 1000.0, samples)
                pubs["emg"].put(wire.encode_emg(chunk))
                emg_sent.append((samples, local0 + np.arange(10) / 1000.0))
                if k % 3 == 0:
                    t = np.asarray([local0, local0 + 0.005])
                    xy = np.asarray([[0.1 * (k % 10), 0.5], [0.2, 0.3]], np.float32)
                    valid = np.asarray([True, k % 2 == 0])
                    pubs["gaze"].put(wire.encode_gaze(wire.GazeSamples(k, t + offsets["glasses"], xy, valid)))
                    gaze_sent.append((np.column_stack([xy, valid]), t))
                time.sleep(0.01)
            fus = [(time.monotonic() - 0.3, i) for i in range(3)]
            for t, i in fus:
                pubs["fixation"].put(wire.encode_fixation(wire.FixationEvent(i, t + offsets["fusion"], 0.25, 0.4,
                                                                             0.6, 0.01)))
                pubs["grasp"].put(wire.encode_grasp(wire.GraspCommand(i, t + offsets["fusion"], 3 + i, f"g{i}",
                                                                      np.zeros(4, np.float32))))
                pubs["posture"].put(wire.encode_posture(wire.PostureEvent(t, 3 + i, f"g{i}", "command", i)))

            data, stamps = _pull_all(inlets["emg"], 300)
            np.testing.assert_allclose(np.asarray(data), np.concatenate([e[0] for e in emg_sent]), rtol=1e-6)
            err = np.abs(stamps - np.concatenate([e[1] for e in emg_sent]))
            assert err.max() < 0.002, err.max()
            data, stamps = _pull_all(inlets["gaze"], 2 * len(gaze_sent))
            np.testing.assert_allclose(np.asarray(data), np.concatenate([g[0] for g in gaze_sent]), atol=1e-6)
            assert np.abs(stamps - np.concatenate([g[1] for g in gaze_sent])).max() < 0.002
            data, stamps = _pull_all(inlets["fixation"], 3)
            np.testing.assert_allclose(np.asarray(data), [[0.4, 0.6, 0.25, 0.01, i] for i in range(3)], atol=1e-9)
            assert np.abs(stamps - [t for t, _ in fus]).max() < 0.002
            data, stamps = _pull_all(inlets["grasp"], 3)
            assert data == [[str(3 + i), f"g{i}"] for i in range(3)]
            assert np.abs(stamps - [t for t, _ in fus]).max() < 0.002
            data, stamps = _pull_all(inlets["posture"], 3)
            assert data == [[str(3 + i), f"g{i}", "command"] for i in range(3)]
            np.testing.assert_allclose(stamps, [t for t, _ in fus], atol=1e-9)  # no actuator clock: as sent

            # the armband restarts with another clock: its presence comes back, the bridge re-syncs before mapping
            health = []
            hsub = s.declare_subscriber(KEYS.health("lsl-bridge"),
                                        lambda m: health.append(wire.decode_health(m.payload.to_bytes())))
            offsets["armband"] = 250.0
            token = s.liveliness().declare_token(KEYS.alive("armband"))
            wait_for(lambda: health and health[-1].counters.get("resync.clock", 0) >= 1, 10, what="resync")
            local0 = time.monotonic()
            samples = np.full((10, 4), 7e-6, np.float32)
            pubs["emg"].put(wire.encode_emg(wire.EmgChunk(30, local0 + 250.0, 1000.0, samples)))
            data, stamps = _pull_all(inlets["emg"], 10)
            assert np.abs(stamps - (local0 + np.arange(10) / 1000.0)).max() < 0.002
            token.undeclare()

            pubs["emg"].put(wire.encode_emg(wire.EmgChunk(99, 1.0, 1000.0, np.zeros((5, 3), np.float32))))
            pubs["gaze"].put(b"\x93 not a message")
            wait_for(lambda: health and health[-1].counters.get("rejected.emg", 0) >= 1
                     and health[-1].counters.get("rejected.gaze", 0) >= 1, 10, what="both rejections counted")
            hsub.undeclare()
        finally:
            for inlet in inlets.values():
                inlet.close_stream()
            inlets.clear()
            stop_peer(proc)
            out, err = proc.communicate(timeout=10)
            for c in clocks:
                c.undeclare()
        assert proc.returncode == 0, err[-2000:]
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["sent.emg"] == 31 and summary["rejected.emg"] == 1 and summary["rejected.gaze"] == 1


def test_lsl_bridge_usage_errors():
    from peers.runtime.errors import UsageError

    with pytest.raises(UsageError, match="unknown frames"):
        _streams("emg,frames")
