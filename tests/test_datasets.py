"""Samples from recordings: repetition assignment of rest, held visual features, sub-sampling by time."""

import numpy as np
import pytest

from edge.datasets import DatasetParams, IndexedRows, SamplingParams, assign_repetitions, build_samples
from edge.recording import Labels, Recording, RecordingError
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)


def test_rest_goes_to_the_next_movement():
    rep = np.array([0, 0, 1, 1, 0, 0, 2, 2, 0, 3, 3, 0, 0])
    assigned, seg = assign_repetitions(rep)
    assert assigned.tolist() == [1, 1, 1, 1, 2, 2, 2, 2, 3, 3, 3, 3, 3]
    assert seg.tolist() == [0, 0, 0, 0, 1, 1, 1, 1, 2, 2, 2, 2, 2]
    # two movements back to back, and a new task starting again at repetition 1
    assigned, seg = assign_repetitions(np.array([1, 1, 2, 2, 0, 1, 1]))
    assert assigned.tolist() == [1, 1, 2, 2, 1, 1, 1] and seg.tolist() == [0, 0, 1, 1, 2, 2, 2]
    with pytest.raises(RecordingError, match="no movement"):
        assign_repetitions(np.zeros(5, int))


def _recording(fs=2000.0, seconds=3.0):
    n = int(fs * seconds)
    t = np.arange(n) / fs
    rng = np.random.default_rng(0)
    emg = (rng.normal(size=(n, 2)) * 1e-5).astype(np.float32)
    rep = np.zeros(n, np.int16)
    grasp = np.zeros(n, np.int16)
    grasp[(t >= 1.0) & (t < 2.0)] = 4
    rep[(t >= 1.0) & (t < 2.0)] = 2
    z = np.zeros(n, np.int16)
    labels = Labels(grasp, rep, z, z.astype(np.int8), z.astype(np.int8))
    return Recording("S1", emg, t, fs, np.zeros(0), np.zeros((0, 2), np.float32), np.zeros(0, bool), labels)


def test_build_samples_times_labels_and_held_features():
    rec = _recording()
    fix_t = np.array([0.5, 1.4996, 2.4995])
    feats = np.arange(3 * 4, dtype=np.float32).reshape(3, 4)
    s = build_samples(rec, fixation_times=fix_t, fixation_features=feats,
                      params=DatasetParams())
    # one sample per 10 ms tick once a 200 ms window exists: ticks 20..300
    assert len(s) == 281 and s.tick[0] == 20 and s.tick[-1] == 300
    np.testing.assert_allclose(np.diff(s.t), 0.01, atol=1e-9)
    assert s.t[0] == pytest.approx(0.1995)  # last sample of the window [0, 400)
    assert np.all(s.emg >= 0) and s.emg.shape == (281, 8)
    # labels at the window's last sample; rest before/after the movement belongs to repetition 2
    assert set(s.grasp[(s.t > 1.0) & (s.t < 1.99)]) == {4} and set(s.grasp[s.t > 2.0]) == {0}
    assert set(s.repetition) == {2} and set(s.segment) == {0}
    # held feature: latest fixation at or before t, none before the first
    assert np.all(s.visual_index[s.t < 0.5] == -1)
    at = int(np.flatnonzero(np.isclose(s.t, 1.4995))[0])
    assert s.visual_index[at] == 0 and s.visual_index[at + 1] == 1  # 1.4995 < 1.4996 <= 1.5095
    assert np.all(s.visual_index[s.t >= 2.4995 - 1e-9] == 2)  # a fixation at exactly t is held at t
    assert s.visual_index[s.t < 2.4995 - 1e-9][-1] == 1
    cues = s.take(np.flatnonzero(s.has_visual)).cues()
    np.testing.assert_array_equal(np.asarray(cues["cnn"]), feats[s.visual_index[s.has_visual]])
    assert "cnn" not in s.cues()  # some samples have no feature
    # sub-sampling by time: every 100 ms and 400 ms
    sp = SamplingParams()
    tr = s.every(sp.stride(sp.train_step_s))
    np.testing.assert_allclose(np.diff(tr.t), 0.1, atol=1e-9)
    assert len(s.every(sp.stride(sp.hyper_step_s))) == len(np.arange(20, 301)[np.arange(20, 301) % 40 == 0])


def test_sampling_at_1926_hz_is_by_time():
    rec = _recording(fs=1926.0, seconds=4.0)
    s = build_samples(rec, params=DatasetParams())
    assert np.all(s.visual_index == -1)
    np.testing.assert_allclose(np.mean(np.diff(s.t)), 0.01, rtol=2e-3)
    tr = s.every(10)
    np.testing.assert_allclose(np.mean(np.diff(tr.t)), 0.1, rtol=2e-3)
    assert np.max(np.abs(np.diff(tr.t) - 0.1)) < 1.0 / 1926 + 1e-9


def test_bad_inputs():
    with pytest.raises(ValueError, match="multiple"):
        SamplingParams().stride(0.015)
    with pytest.raises(ValueError, match="index"):
        IndexedRows(np.zeros((2, 3)), np.array([0, 2]))
    rec = _recording()
    with pytest.raises(ValueError, match="match"):
        build_samples(rec, fixation_times=np.array([1.0]), fixation_features=np.zeros((2, 3)))
    with pytest.raises(ValueError, match="NaN"):
        build_samples(rec, fixation_times=np.array([1.0]), fixation_features=np.full((1, 3), np.nan))
