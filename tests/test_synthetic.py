import numpy as np

from edge.recording import VideoSource
from sim_sources import generate_subject

TASKS = (0, 48)


def test_same_seed_identical_different_seed_different():
    a = generate_subject("S001", seed=5, tasks=TASKS, repetitions=2)
    b = generate_subject("S001", seed=5, tasks=TASKS, repetitions=2)
    c = generate_subject("S001", seed=6, tasks=TASKS, repetitions=2)
    np.testing.assert_array_equal(a.emg, b.emg)
    np.testing.assert_array_equal(a.gaze_xy, b.gaze_xy)
    np.testing.assert_array_equal(a.labels.grasp, b.labels.grasp)
    np.testing.assert_array_equal(a.video.frame(100, (160, 90)), b.video.frame(100, (160, 90)))
    assert a.movements == b.movements
    assert not np.array_equal(a.emg[:1000], c.emg[:1000])
    assert a.movements != c.movements


def test_shapes_units_and_contract(small_recording):
    rec = small_recording
    assert rec.emg.dtype == np.float32 and rec.emg.shape[1] == 12
    assert rec.emg_t.dtype == np.float64 and np.all(np.diff(rec.emg_t) > 0)
    assert abs(1.0 / np.median(np.diff(rec.emg_t)) - 2000.0) < 1e-6
    assert abs(rec.gaze_fs - 100.0) < 1.0 and np.all(np.diff(rec.gaze_t) >= 0)
    assert isinstance(rec.video, VideoSource) and rec.video.fps == 25.0 and rec.video.size == (1920, 1080)
    assert rec.video.frame_times[-1] <= rec.emg_t[-1] + 0.04
    assert rec.frame_at(3.0).shape == (1080, 1920, 3)
    assert len(rec.movements) == 16 and rec.truth is not None
    rms = np.sqrt(np.mean(rec.emg.astype(np.float64) ** 2, axis=0))
    assert np.all(rms > 2e-6) and np.all(rms < 1e-3)  # real sEMG magnitudes, volts

