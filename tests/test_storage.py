import json

import numpy as np
import pytest

from edge.recording import RecordingError
from sim_sources import list_subjects, load_recording, save_recording
from sim_sources.storage import JpegLogVideo, RecordingWarning


def test_roundtrip_is_exact_and_memory_mapped(small_recording, small_recording_dir):
    rec = load_recording(small_recording_dir)
    assert isinstance(rec.emg, np.memmap) and not rec.emg.flags.writeable
    assert rec.subject == "S001" and rec.emg_fs == small_recording.emg_fs
    np.testing.assert_array_equal(rec.emg, small_recording.emg)
    np.testing.assert_array_equal(rec.emg_t, small_recording.emg_t)
    np.testing.assert_array_equal(rec.gaze_t, small_recording.gaze_t)
    np.testing.assert_array_equal(rec.gaze_valid, small_recording.gaze_valid)
    np.testing.assert_array_equal(rec.gaze_xy, small_recording.gaze_xy)  # NaN where invalid, both
    for name in ("grasp", "repetition", "object", "position", "dynamic"):
        np.testing.assert_array_equal(getattr(rec.labels, name), getattr(small_recording.labels, name))
    assert rec.movements == small_recording.movements
    np.testing.assert_array_equal(rec.truth.fixations, small_recording.truth.fixations)
    # the scene re-renders identically from scene.json, masks included
    for i in (0, 777):
        np.testing.assert_array_equal(rec.video.frame(i, (320, 180)), small_recording.video.frame(i, (320, 180)))
        np.testing.assert_array_equal(rec.truth.masks(i, 1, (320, 180)), small_recording.truth.masks(i, 1, (320, 180)))
    meta = json.loads((small_recording_dir / "meta.json").read_text())
    assert meta["format"] == "gazegrasp-recording" and meta["version"] == 1
    assert meta["emg_channels"] == 12 and meta["video"]["kind"] == "synthetic"


def test_refuses_to_overwrite_its_own_source(small_recording_dir):
    rec = load_recording(small_recording_dir)
    with pytest.raises(RecordingError, match="refusing"):
        save_recording(rec, small_recording_dir)
    assert load_recording(small_recording_dir).emg.shape == rec.emg.shape


def test_multi_subject_directory(small_recording, tmp_path):
    from dataclasses import replace

    save_recording(small_recording, tmp_path / "S001")
    save_recording(replace(small_recording, subject="S002"), tmp_path / "S002")
    assert list_subjects(tmp_path) == ["S001", "S002"]
    assert load_recording(tmp_path, "S002").subject == "S002"
    assert load_recording(tmp_path).subject == "S001"
    with pytest.raises(RecordingError, match="S007"):
        load_recording(tmp_path, "S007")


def _tiny(tmp_path, n=100, c=3, extra=b""):
    d = tmp_path / "rec"
    d.mkdir()
    emg = np.arange(n * c, dtype="<f4").reshape(n, c)
    (d / "emg.f32").write_bytes(emg.tobytes() + extra)
    (d / "emg_t.f64").write_bytes((np.arange(n) / 1000.0).astype("<f8").tobytes())
    (d / "meta.json").write_text(json.dumps({"format": "gazegrasp-recording", "version": 1, "subject": "X",
                                             "emg_fs": 1000.0, "emg_channels": c, "video": None}))
    return d, emg


def test_partial_rows_are_dropped_consistently(tmp_path):
    d, emg = _tiny(tmp_path, extra=b"\x00\x01\x02\x03\x04\x05")  # a crash mid-row
    with open(d / "emg_t.f64", "ab") as f:
        f.write(b"\x00\x00\x00")  # and a partial time stamp
    rec = load_recording(d)
    assert rec.emg.shape == (100, 3) and len(rec.emg_t) == 100
    np.testing.assert_array_equal(rec.emg, emg)
    assert "repairs" not in rec.meta
    # emg_t shorter than emg (crash between the two writes): both truncated to the minimum, loudly
    (d / "emg_t.f64").write_bytes((np.arange(60) / 1000.0).astype("<f8").tobytes())
    with pytest.warns(RecordingWarning, match="emg.f32 holds 100 samples"):
        rec = load_recording(d)
    assert rec.emg.shape == (60, 3) and len(rec.emg_t) == 60
    assert rec.meta["repairs"] and "truncated both to 60" in rec.meta["repairs"][0]
    assert rec.gaze_t.shape == (0,) and rec.video is None and rec.labels is None


def test_emg_files_that_disagree_by_more_than_a_crash_tail_are_refused(tmp_path):
    d, _ = _tiny(tmp_path, n=3000)  # 3 s at 1 kHz
    (d / "emg_t.f64").write_bytes((np.arange(1000) / 1000.0).astype("<f8").tobytes())  # 1 s of times
    with pytest.raises(RecordingError, match=r"emg.f32 holds 3000 samples \(3.0 s\), emg_t.f64 1000"):
        load_recording(d)


def test_gaze_partial_row_and_invalid_nan(tmp_path):
    d, _ = _tiny(tmp_path)
    rows = np.array([[0.0, 0.5, 0.5, 1.0], [0.01, 0.2, 0.3, 0.0]], "<f8")
    (d / "gaze.f64").write_bytes(rows.tobytes() + b"\x00" * 20)
    rec = load_recording(d)
    assert rec.gaze_t.tolist() == [0.0, 0.01]
    assert rec.gaze_valid.tolist() == [True, False]
    assert np.isnan(rec.gaze_xy[1]).all() and rec.gaze_xy[0].tolist() == [0.5, 0.5]


@pytest.mark.parametrize("change, match", [
    ({"format": "other"}, "format"),
    ({"version": 2}, "version"),
    ({"emg_fs": "fast"}, "emg_fs"),
    ({"emg_fs": -1}, "emg_fs"),
    ({"emg_channels": 0}, "emg_channels"),
    ({"video": {"kind": "hologram"}}, "video.kind"),
    ({"video": {"kind": "synthetic"}}, "scene.json"),
])
def test_bad_meta_raises_naming_field(tmp_path, change, match):
    d, _ = _tiny(tmp_path)
    meta = json.loads((d / "meta.json").read_text())
    meta.update(change)
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match=match):
        load_recording(d)


def test_missing_and_broken_files(tmp_path):
    d, _ = _tiny(tmp_path)
    meta = json.loads((d / "meta.json").read_text())
    del meta["subject"]
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="subject"):
        load_recording(d)
    (d / "meta.json").write_text("{not json")
    with pytest.raises(RecordingError, match="meta.json"):
        load_recording(d)
    with pytest.raises(RecordingError, match="no such file"):
        load_recording(tmp_path / "nope")
    (tmp_path / "empty").mkdir()
    with pytest.raises(RecordingError, match="not a recording"):
        load_recording(tmp_path / "empty")


def test_bad_labels_and_movements(tmp_path):
    d, _ = _tiny(tmp_path)
    z = np.zeros(100, np.int16)
    np.savez(d / "labels.npz", grasp=z, repetition=z, object=z, position=z)
    with pytest.raises(RecordingError, match="dynamic"):
        load_recording(d)
    np.savez(d / "labels.npz", grasp=z[:50], repetition=z, object=z, position=z, dynamic=z)
    with pytest.raises(RecordingError, match="grasp"):
        load_recording(d)
    np.savez(d / "labels.npz", grasp=np.r_[z, z], repetition=np.r_[z, z], object=np.r_[z, z], position=np.r_[z, z],
             dynamic=np.r_[z, z])  # longer than a crash-truncated EMG: truncated with it
    assert len(load_recording(d).labels) == 100
    (d / "movements.json").write_text(json.dumps([{"index": 0, "grasp": 1}]))
    with pytest.raises(RecordingError, match="movement 0"):
        load_recording(d)


def test_jpeg_log_video_drops_partial_tail(tmp_path, small_recording):
    import cv2

    d, _ = _tiny(tmp_path)
    rows, blob = [], b""
    for i in range(3):
        ok, buf = cv2.imencode(".jpg", small_recording.video.frame(i * 25, (160, 90)))
        rows.append((i * 0.04, len(blob), len(buf)))
        blob += buf.tobytes()
    (d / "frames.bin").write_bytes(blob[:-10])  # the last frame was cut by a crash
    (d / "frames.idx").write_bytes(np.asarray(rows, "<f8").tobytes() + b"\x00" * 7)
    meta = json.loads((d / "meta.json").read_text())
    meta["video"] = {"kind": "jpeg-log", "fps": 25.0}
    (d / "meta.json").write_text(json.dumps(meta))
    rec = load_recording(d)
    assert isinstance(rec.video, JpegLogVideo) and len(rec.video.frame_times) == 2
    assert rec.video.size == (160, 90) and rec.frame_at(0.05).shape == (90, 160, 3)
    assert rec.video.frame(1, (80, 45)).shape == (45, 80, 3)


def test_video_file_kind(tmp_path):
    import cv2

    d, _ = _tiny(tmp_path)
    w = cv2.VideoWriter(str(d / "scene.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    for i in range(4):
        w.write(np.full((48, 64, 3), 50 * i, np.uint8))
    w.release()
    meta = json.loads((d / "meta.json").read_text())
    meta["video"] = {"kind": "file", "path": "scene.avi", "t0": 1.0}
    (d / "meta.json").write_text(json.dumps(meta))
    rec = load_recording(d)
    assert rec.video.size == (64, 48) and rec.video.frame_times[0] == 1.0
    assert abs(int(rec.frame_at(1.09).mean()) - 100) < 6  # frame 2
    assert abs(int(rec.frame_at(1.0).mean()) - 0) < 6  # seek back
    meta["video"] = {"kind": "file"}
    (d / "meta.json").write_text(json.dumps(meta))
    with pytest.raises(RecordingError, match="video.path"):
        load_recording(d)
