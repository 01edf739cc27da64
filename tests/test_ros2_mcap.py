"""``gazegrasp export``: a session in the format ``gazegrasp record`` writes (its RecordingWriter) as MCAP, read back
with the mcap reader and mcap-ros2-support's decoder: counts and values equal the session's."""

from __future__ import annotations

import json
import math

import cv2
import msgpack
import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from peers.cli import main
from peers.recorder import RecordingWriter

mcap_reader = pytest.importorskip("mcap.reader")
mcap_decoder = pytest.importorskip("mcap_ros2.decoder")

FS, C = 1000.0, 4


def _jpeg(i: int) -> bytes:
    img = np.full((24, 32, 3), (i * 37) % 255, np.uint8)
    ok, buf = cv2.imencode(".jpg", img)
    assert ok
    return buf.tobytes()


def _session(tmp_path, clock: str = "local"):
    """A recorded session: EMG in 10-sample chunks with a 50 ms hole, gaze with invalid samples, 6 JPEG frames,
    grasp commands and postures among other events (and one malformed command)."""
    d = tmp_path / f"session_{clock}"
    w = RecordingWriter(d, "S042", meta_extra={"recorder": "gazegrasp record", "clock": clock})
    rng = np.random.default_rng(4)
    emg_t = np.concatenate([10.0 + np.arange(300) / FS, 10.35 + np.arange(200) / FS])
    emg = rng.normal(0, 1e-4, (len(emg_t), C)).astype(np.float32)
    for a in range(0, len(emg_t), 10):
        assert w.append_emg(emg_t[a:a + 10], emg[a:a + 10], FS) is None
    gaze_t = 10.0 + np.arange(40) / 100.0
    xy = rng.uniform(0, 1, (40, 2)).astype(np.float32)
    valid = np.ones(40, bool)
    valid[[3, 17, 18]] = False
    assert w.append_gaze(gaze_t, xy, valid) is None
    frames = [(10.0 + i * 0.04, _jpeg(i)) for i in range(6)]
    for t, jpeg in frames:
        assert w.append_frame(t, jpeg, 32, 24) is None
    grasps = ["tripod", "power_sphere", "lateral"]
    base = "gazegrasp/default"
    for i, name in enumerate(grasps):
        cmd = wire.GraspCommand(i, 10.1 + i * 0.1, i + 1, name, np.zeros(3, np.float32))
        w.append_event(10.1 + i * 0.1, f"{base}/fusion/grasp", wire.encode_grasp(cmd))
        w.append_event(10.12 + i * 0.1, f"{base}/actuator/posture",
                       wire.encode_posture(wire.PostureEvent(10.12 + i * 0.1, i + 1, name, "command", i)))
    joints = ("index", "middle", "ring", "pinky", "thumb_flexor", "thumb_rotator")
    for i in range(5):  # the actuator's hand feedback
        fb = wire.HandFeedback(i, 10.2 + i * 0.02, "ability-hand", joints, np.full(6, 10.0 * i, np.float32),
                               np.full(6, 0.1 * i, np.float32), np.full(6, np.nan, np.float32),
                               np.zeros(30, np.float32), np.full(6, np.nan, np.float32))
        w.append_event(10.2 + i * 0.02, f"{base}/actuator/hand", wire.encode_hand_feedback(fb))
    w.append_event(10.45, f"{base}/fusion/grasp", b"\x81\xa1v\x07")  # malformed: counted, not exported
    w.append_event(10.46, f"{base}/recorder/gap", msgpack.packb({"stream": "emg"}))  # not a topic of the log
    if clock == "device":
        w.append_clock("armband", (0.0, 5.0, 0.001))  # EMG time = local + 5 s
        w.append_clock("armband", (100.0, 5.0, 0.001))
    w.close()
    return d, emg_t, emg, gaze_t, xy, valid, frames, grasps


def _read(path):
    with open(path, "rb") as f:
        reader = mcap_reader.make_reader(f, decoder_factories=[mcap_decoder.DecoderFactory()])
        header = reader.get_header()
        meta = {m.name: dict(m.metadata) for m in reader.iter_metadata()}
        msgs = [(ch.topic, sch.name, msg.log_time, dec) for sch, ch, msg, dec in reader.iter_decoded_messages()]
    return header, meta, msgs


def test_export_round_trip(tmp_path, capsys):
    d, emg_t, emg, gaze_t, xy, valid, frames, grasps = _session(tmp_path)
    out = tmp_path / "s.mcap"
    assert main(["export", "--mcap", str(d), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["rejected_events"] == 1 and summary["events_time_axis"] == "emg"
    header, meta, msgs = _read(out)
    assert header.profile == "ros2"
    assert meta["gazegrasp"]["subject"] == "S042" and meta["gazegrasp"]["emg_channels"] == str(C)
    by = {}
    for topic, schema, t, dec in msgs:
        by.setdefault(topic, []).append((schema, t, dec))
    assert set(by) == {"/gazegrasp/emg", "/gazegrasp/gaze", "/gazegrasp/scene/image/compressed", "/gazegrasp/grasp",
                       "/gazegrasp/posture", "/gazegrasp/hand/feedback"}
    times = [t for _, _, t, _ in msgs]
    assert times == sorted(times)  # one time-ordered log
    # EMG: every sample, in order, in chunks that never span the hole
    rows, starts = [], []
    for schema, t, dec in by["/gazegrasp/emg"]:
        assert schema == "std_msgs/msg/Float32MultiArray"
        dims = dec.layout.dim
        assert [x.label for x in dims] == ["samples", "channels"] and dims[1].size == C
        block = np.asarray(dec.data, np.float32).reshape(dims[0].size, C)
        rows.append(block)
        starts.append((t, dims[0].size))
    assert np.array_equal(np.concatenate(rows), emg)
    i = 0
    for t, n in starts:  # sample i of a chunk was captured at its log time + i / fs
        assert t == round(emg_t[i] * 1e9)
        assert np.allclose(emg_t[i:i + n], emg_t[i] + np.arange(n) / FS)
        i += n
    # gaze: every sample; invalid ones NaN
    gz = by["/gazegrasp/gaze"]
    assert len(gz) == len(gaze_t)
    for k, (schema, t, dec) in enumerate(gz):
        assert schema == "geometry_msgs/msg/PointStamped" and dec.header.frame_id == "scene_camera"
        assert t == round(gaze_t[k] * 1e9) == dec.header.stamp.sec * 10**9 + dec.header.stamp.nanosec
        if valid[k]:
            assert (dec.point.x, dec.point.y) == (float(xy[k, 0]), float(xy[k, 1]))
        else:
            assert math.isnan(dec.point.x) and math.isnan(dec.point.y)
    # frames: the recorded JPEG bytes
    im = by["/gazegrasp/scene/image/compressed"]
    assert [bytes(dec.data) for _, _, dec in im] == [j for _, j in frames]
    assert [t for _, t, _ in im] == [round(t * 1e9) for t, _ in frames] and im[0][2].format == "jpeg"
    # events
    assert [dec.data for _, _, dec in by["/gazegrasp/grasp"]] == grasps
    assert [dec.data for _, _, dec in by["/gazegrasp/posture"]] == grasps
    assert by["/gazegrasp/grasp"][0][1] == round(10.1 * 1e9)
    hand = by["/gazegrasp/hand/feedback"]
    assert [t for _, t, _ in hand] == [round((10.2 + i * 0.02) * 1e9) for i in range(5)]
    for i, (schema, _, dec) in enumerate(hand):
        assert schema == "sensor_msgs/msg/JointState" and list(dec.name)[0] == "index"
        assert np.allclose(np.degrees(dec.position), 10.0 * i) and np.allclose(dec.effort, 0.1 * i)
        assert len(dec.velocity) == 0


def test_events_are_mapped_to_the_emg_clock(tmp_path, capsys):
    d, *_ = _session(tmp_path, clock="device")
    out = tmp_path / "d.mcap"
    assert main(["export", "--data", str(d), "--out", str(out), "--namespace", "/rig2"]) == 0
    _, meta, msgs = _read(out)
    grasp_t = [t for topic, _, t, _ in msgs if topic == "/rig2/grasp"]
    assert grasp_t[0] == round((10.1 + 5.0) * 1e9)  # receive time + the armband's offset
    assert meta["gazegrasp"]["events_time_axis"].startswith("receive time mapped")
    assert main(["export", "--data", str(d), "--out", str(tmp_path / "n.mcap"), "--no-frames"]) == 0
    _, _, msgs = _read(tmp_path / "n.mcap")
    assert not any(t.endswith("/compressed") for t, *_ in msgs) and any(t.endswith("/emg") for t, *_ in msgs)


def test_bad_export_arguments(tmp_path, capsys):
    d, *_ = _session(tmp_path)
    out = tmp_path / "x.mcap"
    out.write_bytes(b"")
    assert main(["export", "--data", str(d), "--out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err
    assert main(["export", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "y.mcap")]) == 2
    assert "no such file" in capsys.readouterr().err
    not_rec = tmp_path / "empty"
    not_rec.mkdir()
    assert main(["export", "--data", str(not_rec), "--out", str(tmp_path / "z.mcap")]) == 1
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not a recording" in err[0]
    assert not (tmp_path / "z.mcap").exists() and not (tmp_path / "z.mcap.part").exists()
    assert main(["export", "--data", str(d), "--out", str(tmp_path / "w.mcap"), "--namespace", "rig"]) == 2


def test_a_session_recorded_by_gazegrasp_record_exports_whole(router, tmp_path, capsys):
    """The real recorder peer records what a test session publishes; the export holds every sample of it."""
    from peers.runtime.loopback import open_test_session, spawn_peer, stop_peer, wait_for, wait_present
    from sim_sources import load_recording

    keys = Keys(user="mcapuser")
    out_dir = tmp_path / "recorded"
    recorder = spawn_peer("record", "--out", str(out_dir), "--user", keys.user, "--json", endpoint=router.endpoint)
    rng = np.random.default_rng(9)
    chunks = [rng.normal(0, 1e-4, (20, C)).astype(np.float32) for _ in range(15)]
    with open_test_session(router.endpoint) as s:
        wait_present(s, "recorder", 30, keys)
        health: list[wire.Health] = []
        sub = s.declare_subscriber(keys.health("recorder"), lambda smp: health.append(
            wire.decode_health(smp.payload.to_bytes())))
        emg_pub = s.declare_publisher(keys.emg)
        wait_for(lambda: emg_pub.matching_status.matching, timeout=20, what="the recorder subscribed")
        for i, x in enumerate(chunks):
            emg_pub.put(wire.encode_emg(wire.EmgChunk(i, 5.0 + i * 20 / FS, FS, x)))
        s.put(keys.gaze, wire.encode_gaze(wire.GazeSamples(0, 5.0 + np.arange(10) / 100.0,
                                                            rng.uniform(0, 1, (10, 2)).astype(np.float32),
                                                            np.ones(10, bool))))
        for i in range(3):
            s.put(keys.frame, wire.encode_frame(wire.SceneFrame(i, 5.0 + i * 0.04, 32, 24, _jpeg(i))))
            s.put(keys.grasp, wire.encode_grasp(wire.GraspCommand(i, 5.0 + i, 2, f"g{i}", np.zeros(2, np.float32))))
        wait_for(lambda: health and health[-1].counters.get("received.emg", 0) == len(chunks)
                 and health[-1].counters.get("received.frame", 0) == 3, timeout=20, what="recorder counts")
        sub.undeclare()
    assert stop_peer(recorder) == 0
    rec = load_recording(out_dir)
    out = tmp_path / "recorded.mcap"
    assert main(["export", "--data", str(out_dir), "--out", str(out), "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["emg_samples"] == len(rec.emg) == 20 * len(chunks)
    _, meta, msgs = _read(out)
    emg = np.concatenate([np.asarray(d.data, np.float32).reshape(-1, C)
                          for t, _, _, d in msgs if t == "/gazegrasp/emg"])
    assert np.array_equal(emg, np.concatenate(chunks))
    assert sum(t == "/gazegrasp/gaze" for t, *_ in msgs) == len(rec.gaze_t) == 10
    assert [bytes(d.data) for t, _, _, d in msgs if t == "/gazegrasp/scene/image/compressed"] == [_jpeg(i)
                                                                                                  for i in range(3)]
    assert [d.data for t, _, _, d in msgs if t == "/gazegrasp/grasp"] == ["g0", "g1", "g2"]
