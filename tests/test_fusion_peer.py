"""The fusion peer as a real process over real Zenoh (router on a loopback port, multicast scouting off).

The test process plays both devices itself: it serves the armband's and glasses' clock queryables with a
device clock 100 s ahead of the local one, publishes EMG chunks and gaze stamped on that clock, plus
malformed, NaN and late messages. The peer must map the clocks, command every 10 ms step, count every bad
message by reason (never crash) and report it all in its health stream and --json summary.
"""

from __future__ import annotations

import json
import signal
import time

import msgpack
import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from peers.runtime.clock import serve_clock
from peers.runtime.loopback import free_port
from peers.runtime.session import open_loopback_session
from peers.runtime.supervision import loopback_flags, spawn

OFFSET = 100.0




@pytest.mark.slow  # ~1 min on a loaded 2-core machine; the default run covers the peer through the e2e demo test
def test_fusion_peer_maps_clocks_commands_every_step_and_counts_bad_input(small_recording, emg_model):
    rec = small_recording
    port = free_port()
    router = spawn(["router", "-l", f"tcp/127.0.0.1:{port}", "--no-multicast-scouting"])
    fusion = None
    try:
        time.sleep(0.5)
        fusion = spawn(["fusion", *loopback_flags(port), "--model", str(emg_model), "--json", "--quiet"])
        keys = Keys()
        got: list[tuple[float, wire.GraspCommand]] = []
        health: list[wire.Health] = []
        with open_loopback_session(port) as s:
            def device_clock() -> float:
                return time.monotonic() + OFFSET

            qs = [serve_clock(s, keys.clock(d), device_clock) for d in ("armband", "glasses")]
            subs = [s.declare_subscriber(keys.grasp, lambda x: got.append((time.monotonic(),
                                                                           wire.decode_grasp(x.payload.to_bytes())))),
                    s.declare_subscriber(keys.health("fusion"),
                                         lambda x: health.append(wire.decode_health(x.payload.to_bytes())))]
            deadline = time.monotonic() + 90
            while time.monotonic() < deadline:  # the peer declares presence once its model is loaded
                if list(s.liveliness().get(keys.alive("fusion"), timeout=1.0)):
                    break
                time.sleep(0.2)
            emg_pub, gaze_pub = s.declare_publisher(keys.emg), s.declare_publisher(keys.gaze)
            # 3 s of the recording in real time, from 40 s on; 20 samples per 10 ms
            i0, g0 = int(np.searchsorted(rec.emg_t, 40.0)), int(np.searchsorted(rec.gaze_t, 40.0))
            w0 = time.monotonic()
            n_chunks = 300
            for k in range(n_chunks):
                i = i0 + 20 * k
                t_dev0 = w0 + OFFSET + (rec.emg_t[i] - rec.emg_t[i0])
                while time.monotonic() < w0 + (k + 1) * 0.01:
                    time.sleep(0.0005)
                g = g0 + k
                gaze_pub.put(wire.encode_gaze(wire.GazeSamples(k, np.array([w0 + OFFSET + rec.gaze_t[g] - 40.0]),
                                                               rec.gaze_xy[g:g + 1], rec.gaze_valid[g:g + 1])))
                chunk = np.ascontiguousarray(rec.emg[i:i + 20])
                emg_pub.put(wire.encode_emg(wire.EmgChunk(k, t_dev0, rec.emg_fs, chunk)))
                if k == 150:  # hostile/broken input mid-stream
                    emg_pub.put(b"\x93not msgpack")
                    bad = np.array(rec.emg[i:i + 20], np.float32)
                    bad[3, 2] = np.nan  # the encoder refuses NaN samples: put them into a valid payload
                    fields = msgpack.unpackb(wire.encode_emg(wire.EmgChunk(k, t_dev0 + 0.01, rec.emg_fs, chunk)))
                    emg_pub.put(msgpack.packb({**fields, "x": bad.astype("<f4").tobytes()}, use_bin_type=True))
                    emg_pub.put(wire.encode_emg(wire.EmgChunk(k, t_dev0 - 1.0, rec.emg_fs,
                                                              np.ascontiguousarray(rec.emg[i:i + 20]))))
            time.sleep(1.0)
            for x in subs + qs:
                x.undeclare()
        fusion.send_signal(signal.SIGINT)
        out, err = fusion.communicate(timeout=30)
        assert fusion.returncode == 0, err[-3000:]
        summary = json.loads(out.strip().splitlines()[-1])
    finally:
        for p in (fusion, router):
            if p is not None and p.poll() is None:
                p.send_signal(signal.SIGINT)
                p.wait(20)
    live = [(t, c) for t, c in got if c.source_t]
    # a command per 10 ms step once the first clock burst is in (the first chunks are held then dropped)
    assert len(live) >= 0.75 * n_chunks, (len(live), summary)
    seqs = [c.seq for _, c in got]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert all(c.cues == ("emg",) for _, c in live)  # EMG-only model
    # device times went through the clock map: the command's local window end is ~ now, not 100 s ahead
    lat = np.array([t - c.source_t["local"] for t, c in live])
    assert np.median(lat) < 0.05 and np.all(np.abs([c.source_t["emg"] - c.source_t["local"] - OFFSET
                                                     for _, c in live]) < 0.01)
    # bad input: counted by reason, the stream went on
    rej = summary["rejected_by"]
    assert rej.get("wire.emg", 0) == 2 and rej.get("emg.late", 0) == 1, rej  # garbage + NaN (wire), old chunk
    assert set(rej) <= {"wire.emg", "emg.late", "gaze.late"}, rej
    assert summary["tick_to_command_ms_p50"] < 20
    h = health[-1]
    assert h.device == "fusion" and h.counters.get("rejected.emg.late") == 1
    assert "clock.armband.offset_ms" in h.rates and abs(h.rates["clock.armband.offset_ms"] - OFFSET * 1e3) < 10
    assert "emg.sample_hz" in h.rates
