import numpy as np
import pytest

from edge.fixations import FixationParams
from edge.frontend import FrontEnd, FrontEndOutput, FrontEndParams, process_recording, segments
from edge.mdwt import MdwtParams, mdwt
from edge.onsets import OnsetParams
from edge.powerline import causal_powerline
from edge.recording import Recording
from edge.ticks import SignalError


def _recording(seconds: float = 30.0, fs: float = 2000.0, gaps: tuple[float, ...] = (), seed: int = 0) -> Recording:
    """EMG with grasp bursts every 6 s (50 Hz hum on top) and gaze that fixates a target before each burst."""
    rng = np.random.default_rng(seed)
    n = int(seconds * fs)
    emg_t = np.arange(n) / fs
    for g in gaps:  # a pause in the stream: later samples shifted by 0.5 s
        emg_t[emg_t >= g] += 0.5
    gain = np.full(n, 1e-5)
    gaze_t = np.arange(int((emg_t[-1] + 0.01) * 100)) / 100 + 0.0031
    gxy = np.zeros((len(gaze_t), 2))
    i = 0
    while i < len(gaze_t):  # scanning: short fixations at random points joined by 30 ms saccades
        n_fix = int(rng.integers(15, 35))
        gxy[i:i + n_fix] = rng.uniform(0.1, 0.9, 2) + rng.normal(0, 0.002, (len(gxy[i:i + n_fix]), 2))
        i += n_fix
        gxy[i:i + 3] = rng.uniform(0.1, 0.9, 2)
        i += 3
    for k, onset in enumerate(np.arange(2.0, seconds - 2, 6.0)):
        gain[(emg_t >= onset) & (emg_t < onset + 3.0)] = 2e-4
        fix = (gaze_t >= onset - 0.8) & (gaze_t < onset + 1.0)
        gxy[fix] = [0.2 + 0.1 * k, 0.5] + rng.normal(0, 0.002, (fix.sum(), 2))
    emg = rng.standard_normal((n, 8)) * gain[:, None] + 3e-4 * np.sin(2 * np.pi * 50 * emg_t)[:, None]
    valid = np.ones(len(gaze_t), bool)
    valid[rng.integers(0, len(gaze_t), 30)] = False
    return Recording("T001", emg.astype(np.float32), emg_t, fs, gaze_t, gxy.astype(np.float32), valid)


def _run_online(rec: Recording, config=None, seed: int = 1, max_chunk: int = 60) -> FrontEndOutput:
    fe = FrontEnd(rec.emg_fs, rec.n_channels, config)
    rng = np.random.default_rng(seed)
    parts, i, g = [], 0, 0
    pieces = segments(rec.emg_t, rec.emg_fs, config)
    cuts = {a for a, _ in pieces}
    while i < len(rec.emg):
        n = int(rng.integers(1, max_chunk))
        nxt = min([c for c in cuts if c > i] + [i + n, len(rec.emg)])
        t_last = rec.emg_t[nxt - 1]
        hi = int(np.searchsorted(rec.gaze_t, t_last, side="right"))
        if hi > g:
            fe.push_gaze(rec.gaze_t[g:hi], rec.gaze_xy[g:hi], rec.gaze_valid[g:hi])
            g = hi
        parts.append(fe.push_emg(rec.emg_t[i], rec.emg[i:nxt]))
        i = nxt
    return FrontEndOutput.concatenate(parts, fe.n_features)


def _assert_same(on: FrontEndOutput, off: FrontEndOutput) -> None:
    np.testing.assert_allclose(on.tick_t, off.tick_t, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(on.segment_start, off.segment_start)
    for f in ("avg_rms", "bollinger", "active", "onset_id"):
        np.testing.assert_array_equal(getattr(on.onsets, f), getattr(off.onsets, f), err_msg=f)
    for f in ("volatility", "threshold", "x", "y", "confidence"):
        np.testing.assert_array_equal(getattr(on.gaze, f), getattr(off.gaze, f), err_msg=f)
    np.testing.assert_array_equal(on.feature_end, off.feature_end)
    np.testing.assert_allclose(on.feature_t, off.feature_t, rtol=0, atol=1e-9)
    np.testing.assert_allclose(on.features, off.features, rtol=1e-9, atol=0)
    for a_list, b_list in ((on.fixations, off.fixations), (on.fixation_ends, off.fixation_ends)):
        assert len(a_list) == len(b_list)
        for a, b in zip(a_list, b_list, strict=True):
            # tick times differ by float rounding only (chunk t_first + i/fs vs emg_t); all else is identical
            da, db = a.to_dict(), b.to_dict()
            for key in ("t", "start", "duration"):
                assert da.pop(key) == pytest.approx(db.pop(key), abs=1e-9)
            assert da == db
    assert on.resets == off.resets


def test_online_equals_offline():
    rec = _recording()
    off = process_recording(rec)
    on = _run_online(rec)
    _assert_same(on, off)
    assert len(off.tick_t) == 3000 and off.features.shape == (3000 - 19, 32)
    # a fixation on every grasp's target, detected at its onset or at a (spurious) onset during the fixation
    onsets = np.arange(2.0, 28, 6.0)
    for k, t0 in enumerate(onsets):
        hits = [f for f in off.fixations if t0 - 0.8 <= f.t <= t0 + 0.5]
        on_target = [f for f in hits if np.hypot(f.x - (0.2 + 0.1 * k), f.y - 0.5) < 0.05]
        assert on_target, (t0, hits)
        # the gaze was already stable before the reach: reported at the onset (the rest rule fires within
        # min_on_s + the envelope's rise of the burst; the Bollinger rules' spurious rest onsets even before it)
        assert on_target[0].start < t0 + 0.1


def test_online_equals_offline_with_gaps_and_1926hz():
    rec = _recording(seconds=20.0, fs=1926.0, gaps=(7.3, 13.1))
    off = process_recording(rec)
    assert off.resets == 2 and off.segment_start.sum() == 3
    _assert_same(_run_online(rec, seed=4, max_chunk=40), off)


def test_features_are_mdwt_of_filtered_emg():
    rec = _recording(seconds=6.0)
    off = process_recording(rec)
    y = causal_powerline(rec.emg, rec.emg_fs)
    for j in (0, 57, len(off.feature_end) - 1):
        e = off.feature_end[j]
        np.testing.assert_allclose(off.features[j], mdwt(y[e - 400:e]), rtol=1e-9)
        assert off.feature_t[j] == rec.emg_t[e - 1]


def test_config_must_share_tick():
    with pytest.raises(ValueError, match="tick"):
        FrontEndParams(onsets=OnsetParams(step_s=0.02))
    cfg = FrontEndParams(onsets=OnsetParams(step_s=0.02), fixations=FixationParams(step_s=0.02),
                         mdwt=MdwtParams(step_s=0.02))
    out = process_recording(_recording(seconds=4.0), cfg)
    assert np.allclose(np.diff(out.tick_t), 0.02)


def test_bad_input_is_rejected_without_state_change():
    rec = _recording(seconds=3.0)
    fe = FrontEnd(rec.emg_fs, 8)
    fe.push_emg(0.0, rec.emg[:100])
    with pytest.raises(SignalError, match="backwards"):
        fe.push_emg(0.01, rec.emg[100:200])
    with pytest.raises(SignalError):
        fe.push_emg(100 / 2000, rec.emg[100:200, :7])
    bad = rec.emg[100:200].copy()
    bad[5, 2] = np.nan
    with pytest.raises(SignalError, match="NaN"):
        fe.push_emg(100 / 2000, bad)
    # after the rejections the stream continues exactly as if they never happened
    out = fe.push_emg(100 / 2000, rec.emg[100:2000])
    ref = FrontEnd(rec.emg_fs, 8)
    ref.push_emg(0.0, rec.emg[:100])
    out2 = ref.push_emg(100 / 2000, rec.emg[100:2000])
    np.testing.assert_array_equal(out.onsets.avg_rms, out2.onsets.avg_rms)
    np.testing.assert_array_equal(out.features, out2.features)
    with pytest.raises(SignalError, match="backwards"):
        segments(np.array([0.0, 0.001, 0.0005]), 2000.0)


def test_online_equals_offline_on_synthetic_subject(small_recording):
    rec = small_recording
    n = int(40 * rec.emg_fs)
    g = int(np.searchsorted(rec.gaze_t, rec.emg_t[n - 1], side="right"))
    part = Recording(rec.subject, np.asarray(rec.emg[:n]), rec.emg_t[:n], rec.emg_fs, rec.gaze_t[:g], rec.gaze_xy[:g],
                     rec.gaze_valid[:g])
    off = process_recording(part)
    _assert_same(_run_online(part, seed=7, max_chunk=45), off)
    assert len(off.fixations) >= 5
