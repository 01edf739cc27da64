"""Recorder: record real replays over Zenoh, load them back with sim_sources.load_recording, crash safety."""

import json
import os
import signal

import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from peers.recorder import RecordingWriter, read_event_log
from peers.runtime import loopback
from peers.runtime.loopback import (
    HealthWatch,
    matched_publisher,
    open_test_session,
    spawn_peer,
    stop_peer,
    wait_for,
    wait_present,
)
from sim_sources import load_recording
from tests.replay_fixtures import array_recording

loopback.PEER_ENV["PYTHONPATH"] = os.pathsep.join(
    [os.path.dirname(__file__), loopback.PEER_ENV.get("PYTHONPATH", "")])
KEYS = Keys()


def _wait_recorder(router):
    # the token is declared once the recorder is subscribed; the devices' --wait-subscribers waits for the route
    with open_test_session(router.endpoint) as s:
        wait_present(s, "recorder", 15, KEYS)


def _wait_written(router, sent: dict[str, int]):
    """Until the recorder's health counts every message the devices sent (``sent.S`` -> ``received.S``)."""
    with open_test_session(router.endpoint) as s, HealthWatch(s, KEYS) as health:
        health.wait_counts("recorder", {f"received.{k.split('.')[1]}": n for k, n in sent.items()
                                        if k.startswith("sent.")})


def test_record_replay_round_trip(router, tmp_path):
    out = tmp_path / "rec"
    recorder = spawn_peer("record", "--out", str(out), "--subject", "T001", "--json", "--clock-interval", "0.3",
                          endpoint=router.endpoint)
    _wait_recorder(router)
    peers = [spawn_peer("armband", "--driver", "replay_fixtures:armband", "--speed", "4", "--wait-subscribers", "10",
                        "--linger", "1", "--json", endpoint=router.endpoint),
             spawn_peer("glasses", "--driver", "replay_fixtures:glasses", "--speed", "4", "--frames", "stream",
                        "--wait-subscribers", "10", "--json", endpoint=router.endpoint)]
    sent = {}
    for p in peers:
        out_p, _ = p.communicate(timeout=30)
        assert p.returncode == 0
        sent.update(json.loads(out_p.strip().splitlines()[-1]))
    _wait_written(router, sent)
    with open_test_session(router.endpoint) as s:  # an event of another stream goes to events.log
        matched_publisher(s, KEYS.posture).put(wire.encode_posture(wire.PostureEvent(1.0, 0, "rest", "start")))
        wait_for(lambda: (out / "events.log").exists() and any(
            k == KEYS.posture for _, k, _p in read_event_log(out / "events.log")), 15, what="the posture written")
    assert stop_peer(recorder) == 0
    summary = json.loads(recorder.stdout.read().strip().splitlines()[-1])
    rec, got = array_recording(), load_recording(out)
    assert got.subject == "T001" and got.emg_fs == rec.emg_fs and summary["emg_samples"] == len(rec.emg)
    np.testing.assert_array_equal(got.emg, rec.emg)
    np.testing.assert_allclose(got.emg_t, rec.emg_t, atol=1e-9)
    np.testing.assert_allclose(got.gaze_t, rec.gaze_t)
    np.testing.assert_array_equal(got.gaze_valid, rec.gaze_valid)
    np.testing.assert_array_equal(got.gaze_xy[rec.gaze_valid], rec.gaze_xy[rec.gaze_valid])
    assert np.isnan(got.gaze_xy[~rec.gaze_valid]).all()
    assert len(got.video.frame_times) == 75 and got.video.size == (64, 48) and got.video.fps == pytest.approx(25.0)
    np.testing.assert_allclose(got.video.frame_times, rec.video.frame_times)
    assert abs(int(got.video.frame(30)[10, 10, 0]) - 30) <= 3
    events = list(read_event_log(out / "events.log"))
    assert any(k == KEYS.posture and wire.decode_posture(p).reason == "start" for _, k, p in events)
    assert (out / "clock_armband.f64").stat().st_size > 0


def test_record_synthetic_subject_round_trip(router, tmp_path, small_recording_dir):
    out = tmp_path / "synth"
    recorder = spawn_peer("record", "--out", str(out), endpoint=router.endpoint)
    _wait_recorder(router)
    common = ("--data", str(small_recording_dir), "--start", "20", "--duration", "3", "--speed", "3",
              "--wait-subscribers", "10")
    peers = [spawn_peer("armband", *common, "--json", endpoint=router.endpoint),
             spawn_peer("glasses", *common, "--frames", "stream", "--frame-size", "320x180", "--json",
                        endpoint=router.endpoint)]
    summaries = []
    for p in peers:
        out_p, err = p.communicate(timeout=60)
        assert p.returncode == 0, err[-2000:]
        summaries.append(json.loads(out_p.strip().splitlines()[-1]))
    sent_frames = summaries[1]["sent.frame"]
    _wait_written(router, {**summaries[0], **summaries[1]})
    assert stop_peer(recorder) == 0
    src, got = load_recording(small_recording_dir), load_recording(out)
    sl = src.emg_slice(20.0, 23.0)
    np.testing.assert_array_equal(got.emg, src.emg[sl])
    np.testing.assert_allclose(got.emg_t, src.emg_t[sl], rtol=0, atol=1e-9)  # wire: t0 + k / fs
    gs = src.gaze_slice(20.0, 23.0)
    np.testing.assert_array_equal(got.gaze_t, src.gaze_t[gs])
    np.testing.assert_array_equal(got.gaze_valid, src.gaze_valid[gs])
    # frames the glasses had to skip under CPU load (counted by them) are the only ones missing
    assert got.video.size == (320, 180) and len(got.video.frame_times) == sent_frames >= 50
    assert np.isin(got.video.frame_times, src.video.frame_times).all()
    assert got.frame_at(21.0).shape == (180, 320, 3)


def test_killed_recorder_loses_at_most_the_last_second(router, tmp_path):
    out = tmp_path / "killed"
    recorder = spawn_peer("record", "--out", str(out), "--fsync-interval", "1.0", endpoint=router.endpoint)
    _wait_recorder(router)
    seen = []
    with open_test_session(router.endpoint) as s:
        sub = s.declare_subscriber(KEYS.emg, lambda smp: seen.append(wire.decode_emg(smp.payload.to_bytes())))
        arm = spawn_peer("armband", "--driver", "replay_fixtures:armband", "--speed", "1", "--wait-subscribers", "10",
                         endpoint=router.endpoint)
        wait_for(lambda: len(seen) >= 150, 15, what="1.5 s of EMG")
        recorder.send_signal(signal.SIGKILL)
        recorder.wait()
        n_seen = sum(c.n_samples for c in seen)
        stop_peer(arm)
        sub.undeclare()
    got = load_recording(out)
    assert n_seen - len(got.emg) <= 2000  # at most 1 s at 2 kHz
    np.testing.assert_array_equal(got.emg, array_recording().emg[:len(got.emg)])


def test_writer_rejects_stale_and_changed_format_and_existing_dir(tmp_path):
    w = RecordingWriter(tmp_path / "w", "S9")
    x = np.ones((4, 2), np.float32)
    assert w.append_emg(np.arange(4) / 100.0, x, 100.0) is None
    assert "stale" in w.append_emg(np.arange(4) / 100.0, x, 100.0)
    assert "partly" in w.append_emg(np.arange(2, 6) / 100.0, x, 100.0)
    assert "format" in w.append_emg(np.arange(10, 14) / 100.0, np.ones((4, 3), np.float32), 100.0)
    os.write(w._fd("emg.f32"), b"\x00\x01")  # a torn tail row from a crash
    w.close()
    rec = load_recording(tmp_path / "w")
    assert len(rec.emg) == 6 and rec.emg_fs == 100.0
    with pytest.raises(FileExistsError):
        RecordingWriter(tmp_path / "w", "S9")


def test_record_local_clock_maps_device_times(router, tmp_path):
    """--clock local: EMG written on the recorder's clock despite a device clock 100 s ahead."""
    out = tmp_path / "local"
    recorder = spawn_peer("record", "--out", str(out), "--clock", "local", "--clock-interval", "0.3",
                          endpoint=router.endpoint)
    _wait_recorder(router)
    arm = spawn_peer("armband", "--driver", "replay_fixtures:armband", "--clock-offset", "100", "--drift-ppm", "50",
                     "--duration", "2", "--wait-subscribers", "10", "--linger", "0.5", "--json",
                     endpoint=router.endpoint)
    out_arm, err = arm.communicate(timeout=30)
    assert arm.returncode == 0, err[-2000:]
    summary = json.loads(out_arm.strip().splitlines()[-1])
    _wait_written(router, summary)
    assert stop_peer(recorder) == 0
    got = load_recording(out)
    assert len(got.emg) == 4000  # every sample of the 2 s, none dropped by clock corrections
    np.testing.assert_array_equal(got.emg, array_recording().emg[:4000])
    w0, r0 = summary["replay_start_monotonic"], summary["replay_start_recording"]
    truth = w0 + (np.arange(4000) / 2000.0 - r0)  # local time at which each sample's recording time came
    bursts = np.fromfile(out / "clock_armband.f64", "<f8").reshape(-1, 3)  # (local time, offset, rtt) per burst
    # a probe's offset error is at most half its round trip, and a loaded host can stretch that past 1 ms; row 0
    # is the quick first probe, which the recorder does not write with (it waits for a whole burst)
    assert len(bursts) >= 3
    bound = max(1e-3, bursts[1:, 2].max() / 2 + 2e-4)
    assert np.abs(got.emg_t - truth).max() < bound, (np.abs(got.emg_t - truth).max(), bursts[:, 2])
    assert (np.diff(got.emg_t) > 0).all()
