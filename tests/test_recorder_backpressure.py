"""Recorder under load: a writer slower than the EMG stream holds up the link (back-pressure) instead of
dropping from an overflowing queue, and a sequence gap (messages lost upstream) is counted and written to the
recording. Real Zenoh sessions through a router on loopback; the recorder runs in this process."""

from __future__ import annotations

import time

import msgpack
import numpy as np
import zenoh

from edge import wire
from edge.keys import Keys
from peers.recorder import Recorder, RecordingWriter, read_event_log
from peers.runtime.loopback import Router, open_test_session, wait_for
from peers.runtime.stats import StreamStats
from sim_sources import load_recording

KEYS = Keys(user="bp")


class SlowWriter(RecordingWriter):
    """A disk that takes 2 ms per EMG chunk (the stream below comes much faster)."""

    def append_emg(self, t, samples, fs):
        time.sleep(0.002)
        return super().append_emg(t, samples, fs)


def test_slow_writer_gets_back_pressure_not_overflow_and_gaps_are_recorded(tmp_path):
    lost = {150, 151, 152}  # never published: a hole the recorder must report
    with Router() as router, open_test_session(router.endpoint) as rec_s, open_test_session(router.endpoint) as pub_s:
        stats = StreamStats()
        recorder = Recorder(rec_s, KEYS, SlowWriter(tmp_path / "rec", "T"), stats, queue_size=8,
                            max_block_s=30.0).start()
        pub = pub_s.declare_publisher(KEYS.emg, congestion_control=zenoh.CongestionControl.BLOCK)
        wait_for(lambda: pub.matching_status.matching, timeout=10, what="recorder subscribed")
        x = np.arange(20 * 12, dtype=np.float32).reshape(20, 12)
        for seq in range(300):
            if seq not in lost:
                pub.put(wire.encode_emg(wire.EmgChunk(seq, seq * 0.01, 2000.0, x)))
        wait_for(lambda: stats.health_fields()[0].get("received.emg", 0) == 297, timeout=20, what="all received")
        recorder.stop()
        pub.undeclare()
    counters = stats.health_fields()[0]
    rec = load_recording(tmp_path / "rec")
    assert len(rec.emg) == 297 * 20
    assert counters.get("overflow", 0) == 0 and counters["backpressure"] > 0
    assert counters["gaps.emg"] == 1 and counters["missing.emg"] == 3
    gaps = [msgpack.unpackb(p) for _, key, p in read_event_log(tmp_path / "rec" / "events.log")
            if key.endswith("/recorder/gap")]
    assert gaps == [{"stream": "emg", "after_seq": 149, "seq": 153, "missing": 3,
                     "t_last": 149 * 0.01 + 19 / 2000.0, "t_next": 153 * 0.01}]
