"""Real peers as separate processes over loopback Zenoh: armband and glasses replay, frame queries, shutdown."""

import json
import os
import signal
import time

import numpy as np
import pytest
import zenoh

from edge import wire
from edge.keys import Keys
from peers.glasses import fetch_frame
from peers.runtime import loopback
from peers.runtime.loopback import open_test_session, spawn_peer, stop_peer, wait_for
from sim_sources.replay import decode_jpeg
from tests.replay_fixtures import array_recording, expected_emg_value

loopback.PEER_ENV["PYTHONPATH"] = os.pathsep.join(
    [os.path.dirname(__file__), loopback.PEER_ENV.get("PYTHONPATH", "")])
KEYS = Keys()


def _summary(proc, timeout=30):
    out, err = proc.communicate(timeout=timeout)
    assert proc.returncode == 0, err[-3000:]
    return json.loads(out.strip().splitlines()[-1])


def test_armband_replay_delivers_every_sample_in_order(router, tmp_path):
    chunks = []
    log = tmp_path / "releases.npy"
    with open_test_session(router.endpoint) as s:
        sub = s.declare_subscriber(KEYS.emg, lambda smp: chunks.append(wire.decode_emg(smp.payload.to_bytes())))
        try:
            proc = spawn_peer("armband", "--driver", "replay_fixtures:armband", "--speed", "5",
                              "--wait-subscribers", "10", "--json", "--release-log", str(log),
                              endpoint=router.endpoint)
            summary = _summary(proc)
            wait_for(lambda: len(chunks) >= summary["sent.emg"], 5, what="all chunks")
        finally:
            sub.undeclare()
    rec = array_recording()
    assert [c.seq for c in chunks] == list(range(len(chunks)))
    samples = np.concatenate([c.samples for c in chunks])
    assert len(samples) == len(rec.emg) == summary["sent.emg"] * 20
    np.testing.assert_array_equal(samples, expected_emg_value(np.arange(len(samples))))
    times = np.concatenate([c.times() for c in chunks])
    np.testing.assert_allclose(times, rec.emg_t, atol=1e-9)  # default replay: device time == recording time
    releases = np.load(log)  # (scheduled release, put done) per chunk, in order, on this host's monotonic clock
    assert releases.shape == (summary["sent.emg"], 2)
    assert np.all(np.diff(releases[:, 0]) > 0) and np.all(releases[:, 1] >= releases[:, 0])
    np.testing.assert_allclose(np.diff(releases[:, 0]), 0.01 / 5, atol=1e-9)  # 10 ms chunks at --speed 5


def test_replay_start_at_a_given_monotonic_time(router, tmp_path):
    """``--start-at T``: the replay's recording start is due at local monotonic time T (peers on one host start
    in step), not when the peer happens to be ready."""
    log = tmp_path / "releases.npy"
    chunks = []
    start_at = time.monotonic() + 4.0
    with open_test_session(router.endpoint) as s:
        sub = s.declare_subscriber(KEYS.emg, lambda smp: chunks.append(smp))
        try:
            proc = spawn_peer("armband", "--driver", "replay_fixtures:armband", "--speed", "5", "--start-at",
                              str(start_at), "--wait-subscribers", "10", "--json", "--release-log", str(log),
                              endpoint=router.endpoint)
            summary = _summary(proc)
        finally:
            sub.undeclare()
    assert summary["replay_start_monotonic"] == pytest.approx(start_at)
    releases = np.load(log)
    assert releases[0, 0] == pytest.approx(start_at + 0.0095 / 5, abs=1e-6)  # the first 10 ms chunk's last sample
    assert np.all(releases[:, 1] >= start_at)


def test_a_chunk_the_encoder_refuses_is_counted_and_the_peer_carries_on(router):
    chunks = []
    with open_test_session(router.endpoint) as s:
        sub = s.declare_subscriber(KEYS.emg, lambda smp: chunks.append(wire.decode_emg(smp.payload.to_bytes())))
        try:
            proc = spawn_peer("armband", "--driver", "replay_fixtures:armband_with_a_nan", "--speed", "5",
                              "--wait-subscribers", "10", "--json", endpoint=router.endpoint)
            summary = _summary(proc)
            wait_for(lambda: len(chunks) >= summary["sent.emg"], 5, what="all chunks")
        finally:
            sub.undeclare()
    n_chunks = len(array_recording().emg) // 20
    assert summary["refused.encode"] == 1 and summary["sent.emg"] == n_chunks - 1
    assert [c.seq for c in chunks] == [k for k in range(n_chunks) if k != 100]  # the 10 ms chunk at 1.0 s


def test_glasses_gaze_stream_and_frame_queries(router):
    gaze, frames = [], []
    rec = array_recording()
    with open_test_session(router.endpoint) as s:
        subs = [s.declare_subscriber(KEYS.gaze, lambda smp: gaze.append(wire.decode_gaze(smp.payload.to_bytes()))),
                s.declare_subscriber(KEYS.frame, lambda smp: frames.append(wire.decode_frame(smp.payload.to_bytes())))]
        try:
            proc = spawn_peer("glasses", "--driver", "replay_fixtures:glasses", "--speed", "3", "--frames", "stream",
                              "--ring", "10", "--wait-subscribers", "10", "--linger", "3", "--json",
                              endpoint=router.endpoint)
            wait_for(lambda: len(frames) >= 75, 15, what="all frames streamed")

            def query(t, mode="nearest"):
                replies = list(s.get(KEYS.frame_query, payload=wire.encode_frame_query(wire.FrameQuery(t, mode)),
                                     timeout=3.0))
                assert len(replies) == 1, [(r.ok is not None, r.err and r.err.payload.to_bytes()) for r in replies]
                return replies[0]

            ok = query(2.87).ok  # ring holds the last 10 frames (2.60 .. 2.96 s)
            frame = wire.decode_frame(ok.payload.to_bytes())
            assert frame.t == pytest.approx(2.88) and (frame.width, frame.height) == (64, 48)
            assert decode_jpeg(frame.jpeg)[20, 20, 0] == pytest.approx(72, abs=3)  # colour encodes index 72
            before = wire.decode_frame(query(2.87, "before").ok.payload.to_bytes())
            assert before.t == pytest.approx(2.84)
            evicted = query(1.0, "before")  # older than anything in the ring
            assert evicted.err is not None and b"no buffered frame" in evicted.err.payload.to_bytes()
            assert wire.decode_frame(query(1.0).ok.payload.to_bytes()).t == pytest.approx(2.6)
            assert fetch_frame(s, KEYS.frame_query, 2.9, "before").t == pytest.approx(2.88)
            with pytest.raises(LookupError, match="no buffered frame"):
                fetch_frame(s, KEYS.frame_query, 0.5, "before")
            garbage = list(s.get(KEYS.frame_query, payload=b"\x93garbage", timeout=3.0))
            assert garbage[0].err is not None
            summary = _summary(proc)
        finally:
            for sub in subs:
                sub.undeclare()
    assert [g.seq for g in gaze] == list(range(len(rec.gaze_t)))
    np.testing.assert_allclose(np.concatenate([g.t for g in gaze]), rec.gaze_t)
    xy = np.concatenate([g.xy for g in gaze])
    np.testing.assert_array_equal(xy, rec.gaze_xy)
    np.testing.assert_array_equal(np.concatenate([g.valid for g in gaze]), rec.gaze_valid)
    assert [f.seq for f in frames] == list(range(75))
    assert summary["rejected.frame_query"] == 1 and summary["sent.frame"] == 75


def test_glasses_batch_gaze_samples_per_message(router):
    """``--gaze-per-message N``: N samples per gaze message (the last may hold fewer), every sample once, in order."""
    gaze = []
    rec = array_recording()
    with open_test_session(router.endpoint) as s:
        sub = s.declare_subscriber(KEYS.gaze, lambda smp: gaze.append(wire.decode_gaze(smp.payload.to_bytes())))
        try:
            proc = spawn_peer("glasses", "--driver", "replay_fixtures:glasses", "--speed", "5", "--frames", "off",
                              "--gaze-per-message", "7", "--wait-subscribers", "10", "--json",
                              endpoint=router.endpoint)
            summary = _summary(proc)
            wait_for(lambda: len(gaze) >= summary["sent.gaze"], 5, what="all gaze messages")
        finally:
            sub.undeclare()
    n = len(rec.gaze_t)
    assert summary["sent.gaze"] == len(gaze) == -(-n // 7)
    assert [len(g.t) for g in gaze] == [7] * (n // 7) + ([n % 7] if n % 7 else [])
    np.testing.assert_allclose(np.concatenate([g.t for g in gaze]), rec.gaze_t)
    np.testing.assert_array_equal(np.concatenate([g.xy for g in gaze]), rec.gaze_xy)


def test_replay_drops_leave_sequence_gaps_and_users_are_isolated(router):
    chunks, other_user = [], []
    alice = Keys(user="alice")
    with open_test_session(router.endpoint) as s:
        sub = s.declare_subscriber(alice.emg, lambda smp: chunks.append(wire.decode_emg(smp.payload.to_bytes())))
        other = s.declare_subscriber("gazegrasp/default/**", lambda smp: other_user.append(smp))
        try:
            proc = spawn_peer("armband", "--driver", "replay_fixtures:armband", "--speed", "10", "--drop", "0.2",
                              "--jitter", "0.005", "--wait-subscribers", "10", "--user", "alice", "--json",
                              endpoint=router.endpoint)
            summary = _summary(proc)
            wait_for(lambda: len(chunks) >= summary["sent.emg"], 5, what="chunks")
        finally:
            sub.undeclare()
            other.undeclare()
    assert other_user == []  # another user's keys see nothing of alice's rig
    seqs = [c.seq for c in chunks]
    assert seqs == sorted(seqs) and len(set(seqs)) == len(seqs)
    assert 0.65 * 300 < len(seqs) < 0.95 * 300
    for c in chunks:  # surviving chunks keep their exact samples and times
        k = c.seq * 20 + np.arange(20)
        np.testing.assert_array_equal(c.samples, expected_emg_value(k))
        assert c.t0 == pytest.approx(c.seq * 20 / 2000.0)


def test_clean_shutdown_on_sigint_and_sigterm(router):
    procs = {signal.SIGINT: spawn_peer("armband", "--driver", "replay_fixtures:armband", "--json",
                                       endpoint=router.endpoint),
             signal.SIGTERM: spawn_peer("glasses", "--driver", "replay_fixtures:glasses", "--frames", "stream",
                                        "--json", endpoint=router.endpoint)}
    with open_test_session(router.endpoint) as s:
        alive = []
        sub = s.liveliness().declare_subscriber(KEYS.alive_all, lambda smp: alive.append(str(smp.key_expr)),
                                                history=True)
        wait_for(lambda: len(set(alive)) >= 2, 15, what="both peers present")
        sub.undeclare()
    for sig, p in procs.items():  # each exits 0 on its signal within stop_peer's timeout (else it fails)
        assert stop_peer(p, sig, timeout=5) == 0
    for p in procs.values():
        summary = json.loads(p.stdout.read().strip().splitlines()[-1])
        assert summary["stopped_by_signal"]


def test_killed_peer_rejoins_and_presence_shows_leave_and_return(router):
    events = []
    with open_test_session(router.endpoint) as s:
        sub = s.liveliness().declare_subscriber(
            KEYS.alive("armband"), lambda smp: events.append(smp.kind), history=True)
        chunks = []
        data = s.declare_subscriber(KEYS.emg, lambda smp: chunks.append(smp.payload.to_bytes()))
        try:
            args = ("--driver", "replay_fixtures:armband", "--linger", "10")
            first = spawn_peer("armband", *args, endpoint=router.endpoint)
            wait_for(lambda: zenoh.SampleKind.PUT in events and chunks, 10, what="armband present and sending")
            first.kill()
            first.wait()
            wait_for(lambda: zenoh.SampleKind.DELETE in events, 5, what="leave")
            n_before = len(chunks)
            second = spawn_peer("armband", *args, endpoint=router.endpoint)
            wait_for(lambda: events.count(zenoh.SampleKind.PUT) >= 2 and len(chunks) > n_before + 5, 10,
                     what="return")
            assert stop_peer(second) == 0
        finally:
            sub.undeclare()
            data.undeclare()
    assert events[:3] == [zenoh.SampleKind.PUT, zenoh.SampleKind.DELETE, zenoh.SampleKind.PUT]
