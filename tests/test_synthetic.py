import numpy as np
import pytest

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
    d = generate_subject("S002", seed=5, tasks=TASKS, repetitions=2)  # another subject, same seed
    assert not np.array_equal(a.emg[:1000], d.emg[:1000]) and a.movements != d.movements


def test_shapes_units_and_contract(small_recording):
    rec = small_recording
    assert rec.emg.dtype == np.float32 and rec.emg.shape[1] == 12
    assert rec.emg_t.dtype == np.float64 and np.all(np.diff(rec.emg_t) > 0)
    assert abs(1.0 / np.median(np.diff(rec.emg_t)) - 2000.0) < 1e-6
    assert abs(rec.gaze_fs - 100.0) < 1.0 and np.all(np.diff(rec.gaze_t) >= 0)
    assert isinstance(rec.video, VideoSource) and rec.video.fps == 25.0 and rec.video.size == (1920, 1080)
    assert 0.0 <= rec.video.frame_times[0] < 0.04 and rec.video.frame_times[-1] <= rec.emg_t[-1] + 0.04
    assert np.allclose(np.diff(rec.video.frame_times), 0.04)
    assert rec.frame_at(3.0).shape == (1080, 1920, 3)
    assert len(rec.movements) == 16 and rec.truth is not None
    rms = np.sqrt(np.mean(rec.emg.astype(np.float64) ** 2, axis=0))
    assert np.all(rms > 2e-6) and np.all(rms < 1e-3)  # real sEMG magnitudes, volts



def test_full_protocol_plan_follows_the_paper():
    from edge.taxonomy import protocol_tasks
    from sim_sources.synthetic import plan_session

    plan = plan_session("S009", seed=3)
    tasks = protocol_tasks()
    mv = plan.movements
    assert len(mv) == 300
    got = {(m.grasp, m.object, m.dynamic, m.position): set() for m in mv}
    for m in mv:
        got[(m.grasp, m.object, m.dynamic, m.position)].add(m.repetition)
    assert set(got) == {(t.grasp, t.object, t.dynamic, t.position) for t in tasks}
    assert all(reps == {1, 2, 3, 4} for reps in got.values())
    assert 38 * 60 < plan.duration_s < 48 * 60
    dur = np.array([m.stimulus_end - m.stimulus_start for m in mv])
    assert dur.min() >= 4.0 and dur.max() <= 5.0
    rest = np.array([b.stimulus_start - a.stimulus_end for a, b in zip(mv[:-1], mv[1:], strict=True)])
    assert rest.min() >= 3.0 and np.median(rest) < 4.0
    # labels per sample follow the stimulus; repetition 0 exactly at rest
    lab = plan.labels
    assert np.array_equal(lab.grasp == 0, lab.repetition == 0) and np.array_equal(lab.grasp == 0, lab.object == 0)
    for m in mv[::37]:
        s = slice(*np.searchsorted(plan.emg_t, [m.stimulus_start, m.stimulus_end]))
        assert (lab.grasp[s] == m.grasp).all() and (lab.repetition[s] == m.repetition).all()
        assert (lab.position[s] == m.position).all() and (lab.dynamic[s] == m.dynamic).all()
    # reaction delay cue -> true EMG onset, spread, never instantaneous
    react = np.array([m.emg_onset - m.stimulus_start for m in mv])
    assert react.min() >= 0.15 - 1e-9 and react.max() <= 0.7 + 1e-9
    assert 0.22 < react.mean() < 0.38 and react.std() > 0.03
    assert all(m.emg_offset > m.stimulus_end + 0.1 for m in mv)
    # eye leads hand by >= 0.5 s, with spread; the target is fixated at the EMG onset
    lead = np.array([m.emg_onset - m.fixation_start for m in mv])
    assert lead.min() >= 0.5 and lead.std() > 0.05 and np.mean(lead) > 0.6
    assert all(m.fixation_start < m.emg_onset < m.fixation_end for m in mv)
    fx = plan.fixations
    for m in mv:
        k = np.flatnonzero(np.isclose(fx[:, 0], m.fixation_start))
        assert len(k) == 1 and fx[k[0], 2] == m.object
        # >= 5 objects on the table, the target among them, for the whole movement
        for t in (m.fixation_start, m.stimulus_end):
            objs = plan.scene.objects_at(t)
            assert len(objs) >= 5 and len(set(objs)) == len(objs) and m.object in objs
    # fixations are ordered and separated by saccades
    assert np.all(fx[:, 1] > fx[:, 0]) and np.all(fx[1:, 0] > fx[:-1, 1])


def test_gaze_lands_on_the_fixated_objects(small_recording):
    from edge.recording import frame_index_at

    rec = small_recording
    size = (480, 270)
    hits = total = 0
    for s, e, obj in rec.truth.fixations:
        if obj == 0:
            continue
        sel = np.flatnonzero((rec.gaze_t >= s) & (rec.gaze_t < e) & rec.gaze_valid)[::10]
        for i in sel:
            lab = rec.video.label_map(frame_index_at(rec.video.frame_times, rec.gaze_t[i]), size)
            x, y = rec.gaze_xy[i]
            total += 1
            hits += lab[min(int(y * size[1]), size[1] - 1), min(int(x * size[0]), size[0] - 1)] == obj
    assert total > 200 and hits / total > 0.85  # misses: 0.5 deg tracker error on thin objects


def test_gaze_fixations_saccades_noise_and_blinks(small_recording):
    from sim_sources.synthetic import PX_PER_DEG

    rec = small_recording
    deg = np.array([PX_PER_DEG / 1920, PX_PER_DEG / 1080])
    assert 0.02 < 1 - rec.gaze_valid.mean() < 0.15
    assert np.isnan(rec.gaze_xy[~rec.gaze_valid]).all() and np.isfinite(rec.gaze_xy[rec.gaze_valid]).all()
    spread = []
    for s, e, _ in rec.truth.fixations:
        sel = (rec.gaze_t >= s + 0.02) & (rec.gaze_t < e) & rec.gaze_valid
        if sel.sum() >= 20:
            spread.append(np.sqrt(np.mean(np.sum(((rec.gaze_xy[sel] - rec.gaze_xy[sel].mean(0)) / deg) ** 2, 1))))
    assert 0.15 < np.median(spread) < 0.8  # precision 0.3 deg RMS plus slow head motion, degrees
    v = np.hypot(*(np.diff(rec.gaze_xy, axis=0) / deg).T) / np.diff(rec.gaze_t)
    assert np.nanmax(v) > 150.0  # saccades (deg/s)
    assert np.nanmedian(v) < 60.0  # mostly fixations


def _rms(rec, t0, t1):
    s = rec.emg_slice(t0, t1)
    return np.sqrt(np.mean(np.asarray(rec.emg[s], np.float64) ** 2))


def test_emg_rest_before_true_onset_active_after(small_recording):
    rec = small_recording
    rest = np.median([_rms(rec, m.stimulus_start - 1.5, m.stimulus_start - 0.5) for m in rec.movements])
    for m in rec.movements:
        cue_to_onset = _rms(rec, m.stimulus_start, m.emg_onset - 0.03)  # labelled as grasp, EMG still at rest
        assert cue_to_onset < 2.0 * rest
        assert _rms(rec, m.emg_onset + 0.6, m.stimulus_end - 0.2) > 5.0 * rest
        assert _rms(rec, m.emg_offset + 1.0, m.emg_offset + 2.0) < 2.0 * rest
    assert 1e-6 < rest < 15e-6


def test_emg_spectrum_band_limited_with_powerline(small_recording):
    from scipy.signal import welch

    rec = small_recording
    m = rec.movements[2]
    seg = np.asarray(rec.emg[rec.emg_slice(m.emg_onset + 0.8, m.stimulus_end)], np.float64)
    f, p = welch(seg, rec.emg_fs, nperseg=1024, axis=0)
    p = p.sum(1)
    assert p[(f >= 20) & (f <= 450)].sum() / p.sum() > 0.95
    no_line = (np.abs(f - 50) > 4) & (np.abs(f - 150) > 4)
    assert 50 < f[no_line][np.argmax(p[no_line])] < 150  # sEMG spectrum peaks below 150 Hz
    rest = np.asarray(rec.emg[rec.emg_slice(0.0, 1.8)], np.float64)
    f, p = welch(rest, rec.emg_fs, nperseg=2048, axis=0)
    p = p.sum(1)
    i50 = np.argmin(np.abs(f - 50))
    assert p[i50] > 20 * np.median(p[(f > 60) & (f < 400)])


@pytest.fixture(scope="module")
def physio_recording():
    # tripod/bottle, prismatic pinch/clothespin, medium wrap/bottle seated; medium wrap/bottle standing;
    # power sphere/ball standing static and functional
    return generate_subject("S005", seed=11, tasks=(9, 18, 0, 30, 42, 67), repetitions=3)


def _hold_pattern(rec, m):
    s = rec.emg_slice(m.emg_onset + 0.9, m.stimulus_end - 0.1)
    return np.log(np.sqrt(np.mean(np.asarray(rec.emg[s], np.float64) ** 2, axis=0)))


def test_confusable_grasps_position_effect_and_crosstalk(physio_recording):
    rec = physio_recording
    pats: dict = {}
    for m in rec.movements:
        pats.setdefault((m.grasp, m.object, m.position, m.dynamic), []).append(_hold_pattern(rec, m))
    mean = {k: np.mean(v, 0) - np.mean(v) for k, v in pats.items()}  # shape of the pattern, not its level
    tripod, pinch, wrap = mean[(4, 1, 0, 0)], mean[(7, 14, 0, 0)], mean[(1, 1, 0, 0)]
    d = lambda a, b: float(np.linalg.norm(a - b))  # noqa: E731
    assert d(tripod, pinch) < d(tripod, wrap) and d(tripod, pinch) < d(pinch, wrap)
    # limb position: the same grasp on the same object looks different seated vs standing
    within = np.mean([d(p, np.mean(pats[(1, 1, 0, 0)], 0)) for p in pats[(1, 1, 0, 0)]])
    assert d(np.mean(pats[(1, 1, 0, 0)], 0), np.mean(pats[(1, 1, 1, 0)], 0)) > within
    # functional task: forearm crosstalk modulates the EMG during the hold (move the ball right and back)

    def modulation(m):
        s = rec.emg_slice(m.emg_onset + 1.0, m.stimulus_end - 0.2)
        x = np.asarray(rec.emg[s], np.float64) ** 2
        n = len(x) // 200
        env = np.sqrt(x[:n * 200].reshape(n, 200, -1).mean(1))  # 100 ms RMS windows
        return float(np.mean(env.std(0) / env.mean(0)))

    static = [modulation(m) for m in rec.movements if (m.grasp, m.object, m.dynamic) == (5, 11, 0)]
    functional = [modulation(m) for m in rec.movements if (m.grasp, m.object, m.dynamic) == (5, 11, 1)]
    assert np.mean(functional) > np.mean(static)


def test_true_labels_follow_emg_activity(small_recording):
    from sim_sources import true_labels

    lab = true_labels(small_recording)
    m = small_recording.movements[3]
    t = small_recording.emg_t
    assert lab.regrasp[np.searchsorted(t, m.stimulus_start + 0.05)] == 0  # before the reaction delay
    assert lab.regrasp[np.searchsorted(t, m.emg_onset + 0.01)] == m.grasp
    assert lab.regrasp[np.searchsorted(t, m.stimulus_end + 0.05)] == m.grasp  # release lags the cue
    assert np.array_equal(lab.grasp, small_recording.labels.grasp)


@pytest.mark.slow
def test_full_subject_at_1926_hz_every_movement_active(tmp_path):
    from sim_sources import load_recording, save_recording

    rec = generate_subject("S020", seed=7, emg_fs=1926.0)
    assert len(rec.movements) == 300 and rec.emg.shape[1] == 12
    assert abs(1.0 / np.median(np.diff(rec.emg_t)) - 1926.0) < 1e-6
    for m in rec.movements:
        assert _rms(rec, m.emg_onset + 0.6, m.stimulus_end - 0.2) > 3.0 * _rms(rec, m.stimulus_start - 1.5,
                                                                               m.stimulus_start - 0.5)
    back = load_recording(save_recording(rec, tmp_path / "S020"))
    assert isinstance(back.emg, np.memmap) and back.emg.shape == rec.emg.shape
