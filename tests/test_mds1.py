"""MDS1 reader on files written with scipy.io.savemat in the dataset's layout."""

import numpy as np
import pytest
import scipy.io

from edge.recording import RecordingError
from sim_sources import list_subjects, load_recording
from sim_sources.mds1 import export_mds1, load_mds1


@pytest.fixture(scope="module")
def short(small_recording):
    """The first 30 s of the small synthetic recording (keeps the .mat files small)."""
    from dataclasses import replace

    from edge.recording import Labels

    n = int(30 * small_recording.emg_fs)
    g = small_recording.gaze_slice(0, 30)
    lab = small_recording.labels
    return replace(small_recording, emg=np.asarray(small_recording.emg[:n]), emg_t=small_recording.emg_t[:n],
                   gaze_t=small_recording.gaze_t[g], gaze_xy=small_recording.gaze_xy[g],
                   gaze_valid=small_recording.gaze_valid[g],
                   labels=Labels(*(getattr(lab, f)[:n] for f in ("grasp", "repetition", "object", "position",
                                                                  "dynamic"))), truth=None, video=None)


def test_full_layout_roundtrip(short, tmp_path):
    path = export_mds1(short, tmp_path / "S010_ex1.mat")
    fields = set(k for k in scipy.io.whosmat(str(path)) for k in [k[0]])
    assert {"emg", "ts", "acc", "gazepoint", "gazepoint_invalid", "tobiigyr_invalid", "regrasp",
            "reobjectrepetition", "redynamic"} <= fields
    rec = load_recording(path)
    assert rec.subject == "S010" and rec.n_channels == 12 and rec.emg.dtype == np.float32
    assert rec.emg.flags.c_contiguous
    np.testing.assert_array_equal(rec.emg, short.emg)
    assert abs(rec.emg_fs - 2000.0) < 1e-6
    np.testing.assert_array_equal(rec.labels.grasp, short.labels.grasp)
    np.testing.assert_array_equal(rec.labels.regrasp, short.labels.grasp)
    assert rec.meta["electrodes"] == list(range(1, 13)) and rec.meta["gaze_units"] == "normalized"
    # movements from the stimulus runs
    want = [(m.grasp, m.repetition) for m in short.movements if m.stimulus_end < 30]
    assert [(m.grasp, m.repetition) for m in rec.movements][:len(want)] == want
    m0 = rec.movements[0]
    assert abs(m0.stimulus_start - short.movements[0].stimulus_start) < 1e-3 and np.isnan(m0.emg_onset)
    # gaze decimated back to ~100 Hz, invalid samples NaN
    assert 95 < rec.gaze_fs < 106
    assert not rec.gaze_valid.all() and np.isnan(rec.gaze_xy[~rec.gaze_valid]).all()
    assert np.isfinite(rec.gaze_xy[rec.gaze_valid]).all()
    assert list_subjects(tmp_path) == ["S010"] and load_recording(tmp_path, "S010").subject == "S010"


@pytest.mark.parametrize("subject, columns, electrodes", [
    ("S024", [*range(0, 7), *range(8, 12)], [*range(1, 8), *range(9, 13)]),
    ("S115", [*range(0, 7), *range(8, 12)], [*range(1, 8), *range(9, 13)]),
    ("S108", list(range(8)), list(range(1, 9))),
])
def test_subjects_with_fewer_electrodes(short, tmp_path, subject, columns, electrodes):
    rec = load_mds1(export_mds1(short, tmp_path / f"{subject}_ex1.mat", columns=columns))
    assert rec.n_channels == len(columns) and rec.meta["electrodes"] == electrodes
    np.testing.assert_array_equal(rec.emg, short.emg[:, columns])


def test_ts_gaps_and_1926_hz(small_recording, tmp_path):
    from sim_sources import generate_subject

    r = generate_subject("S030", seed=2, emg_fs=1926.0, tasks=(3,), repetitions=1)
    rec = load_mds1(export_mds1(r, tmp_path / "S030_ex1.mat", ts_gaps=[(3.0, 12.5)], gaze_pixels=True))
    assert abs(rec.emg_fs - 1926.0) < 1e-6
    assert rec.meta["ts_gaps"] == 1 and rec.duration_s > r.duration_s + 12
    assert rec.meta["gaze_units"] == "pixels"
    ok = rec.gaze_valid
    assert np.nanmax(rec.gaze_xy[ok]) <= 1.0 and np.nanmin(rec.gaze_xy[ok]) >= 0.0
    i = np.searchsorted(rec.emg_t, 3.0)  # the gap is kept in the time axis
    assert rec.emg_t[i] - rec.emg_t[i - 1] > 12.0


def test_invalid_gaze_flag_and_nan(short, tmp_path):
    path = export_mds1(short, tmp_path / "S011_ex1.mat")
    mat = scipy.io.loadmat(str(path))
    mat["gazepoint_invalid"][:] = 0
    mat["gazepoint_invalid"][1000:3000] = 1
    mat["gazepoint"][5000:5100] = np.nan
    scipy.io.savemat(str(path), {k: v for k, v in mat.items() if not k.startswith("__")})
    rec = load_mds1(path)
    t_bad = rec.gaze_t[~rec.gaze_valid]
    assert t_bad.min() >= short.emg_t[1000] - 1e-9 and len(t_bad) >= 100
    assert np.isnan(rec.gaze_xy[~rec.gaze_valid]).all()


def _rewrite(path, **changes):
    mat = {k: v for k, v in scipy.io.loadmat(str(path)).items() if not k.startswith("__")}
    for k, v in changes.items():
        if v is None:
            del mat[k]
        else:
            mat[k] = v
    scipy.io.savemat(str(path), mat)


@pytest.mark.parametrize("field, value, match", [
    ("emg", None, "'emg'"),
    ("gazepoint_invalid", None, "'gazepoint_invalid'"),
    ("grasp", np.zeros((10, 1)), "'grasp' has shape"),
    ("gazepoint", np.zeros((5, 3)), "'gazepoint' has shape"),
    ("emg", np.zeros((100, 13), np.float32), "'emg' has shape"),
    ("emg", np.zeros((100, 12), np.int16), "'emg' must be floating"),
])
def test_bad_fields_raise_naming_file_and_field(short, tmp_path, field, value, match):
    path = export_mds1(short, tmp_path / "S012_ex1.mat")
    _rewrite(path, **{field: value})
    with pytest.raises(RecordingError, match=match) as info:
        load_mds1(path)
    assert "S012_ex1.mat" in str(info.value)


def test_backwards_ts_and_unreadable_files(short, tmp_path):
    path = export_mds1(short, tmp_path / "S013_ex1.mat")
    ts = scipy.io.loadmat(str(path))["ts"]
    ts[500] = 0.0
    _rewrite(path, ts=ts)
    with pytest.raises(RecordingError, match="'ts' is not non-decreasing"):
        load_mds1(path)
    bad = tmp_path / "S014_ex1.mat"
    bad.write_bytes(b"MATLAB 5.0 MAT-file" + b"\x00" * 40)
    with pytest.raises(RecordingError, match="S014_ex1.mat"):
        load_recording(bad)
    with pytest.raises(RecordingError, match="MDS1 file name"):
        load_mds1(tmp_path / "whatever.mat")


def test_video_beside_the_file(short, tmp_path):
    import cv2

    path = export_mds1(short, tmp_path / "S015_ex1.mat")
    w = cv2.VideoWriter(str(tmp_path / "S015_ex1.avi"), cv2.VideoWriter_fourcc(*"MJPG"), 25, (64, 48))
    for i in range(6):
        w.write(np.full((48, 64, 3), 40 * i, np.uint8))
    w.release()
    rec = load_mds1(path)
    assert rec.video is not None and rec.video.size == (64, 48) and len(rec.video.frame_times) == 6
    f = rec.frame_at(rec.emg_t[0] + 0.13)  # frame 3
    assert f.shape == (48, 64, 3) and abs(int(f.mean()) - 120) < 6
