"""The rest-referenced onset rules (edge.onset_rules): online = offline twin, thresholds, hysteresis, tracking,
reference learning and bad input."""

from dataclasses import replace

import numpy as np
import pytest

from edge.onset_eval import onset_times
from edge.onset_rules import ReferenceError, RestReference, fit_reference
from edge.onsets import OnsetDetector, OnsetParams, onsets_offline
from edge.ticks import SignalError
from tests.test_onsets import online_in_chunks

FS = 1000.0
REST_V = 1e-5


def _emg(seconds=10.0, fs=FS, bursts=((4.0, 5.5), (7.0, 8.0)), level=8.0, c=4, seed=0, dc=0.0):
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fs)) / fs
    gain = np.full(len(t), REST_V)
    for a, b in bursts:
        gain[(t >= a) & (t < b)] = REST_V * level
    return rng.standard_normal((len(t), c)) * gain[:, None] + dc


@pytest.mark.parametrize("rule", ["rest", "hodges", "tkeo"])
@pytest.mark.parametrize("fs", [FS, 200.0, 1926.0])
def test_online_equals_offline_bit_exact_any_chunking(rule, fs):
    x = _emg(fs=fs, dc=3e-4)
    p = OnsetParams(rule=rule)
    rng = np.random.default_rng(2)
    ends, on, _ = online_in_chunks(x, fs, rng.integers(1, 70, size=100000), p)
    e_off, off = onsets_offline(x, fs, p)
    np.testing.assert_array_equal(ends, e_off)
    for f in ("avg_rms", "bollinger", "active", "onset_id", "threshold"):
        np.testing.assert_array_equal(getattr(on, f), getattr(off, f), err_msg=f)
    assert off.onset_id[-1] >= 2  # both bursts found


def test_rest_rule_finds_bursts_quickly_and_nothing_at_rest():
    x = _emg()
    p = OnsetParams(rule="rest")  # rest learned from the first init_s
    e, tr = onsets_offline(x, FS, p)
    on = onset_times(e, tr.active, FS)
    assert len(on) == 2, on
    assert 4.0 < on[0] < 4.0 + 0.1 and 7.0 < on[1] < 7.0 + 0.1  # 100 ms RMS at 8x rest: crosses 2x within 20 ms
    t = e / FS
    assert not tr.active[(t > 2.0) & (t < 3.9)].any()
    # the trigger of the visual cue is the rise: active for trigger_s from the onset, one onset per burst
    rise = (t >= on[0]) & (t < on[0] + p.trigger_s - 0.005)
    assert tr.active[rise].all() and not tr.active[(t > on[0] + p.trigger_s + 0.005) & (t < 6.9)].any()
    assert set(np.unique(tr.onset_id[(t > on[0]) & (t < 6.9)])) == {1}
    # hysteresis (trigger_s = 0: active as long as the contraction): the whole burst, released min_off_s after
    p = replace(p, trigger_s=0.0)
    e, tr = onsets_offline(x, FS, p)
    burst = (t > on[0] + 0.05) & (t < 5.5)
    assert tr.active[burst].all()
    assert not tr.active[(t > 5.5 + 0.1 + p.min_off_s + 0.02) & (t < 6.9)].any()


def test_a_raised_rest_level_never_locks_the_detector():
    # the rest level rises to 1.8x after the first burst (arm raised, sweat): above the release threshold
    # (1.5x), below the onset threshold (2x); the later bursts must still be found, once each
    t = np.arange(int(40 * FS)) / FS
    gain = np.where(t < 5.5, REST_V, 1.8 * REST_V)
    for a, b in ((4.0, 5.5), (20.0, 22.0), (30.0, 32.0)):
        gain[(t >= a) & (t < b)] = REST_V * 16
    x = np.random.default_rng(3).standard_normal((len(t), 4)) * gain[:, None]
    p = OnsetParams(rule="rest")
    e, tr = onsets_offline(x, FS, p)
    on = onset_times(e, tr.active, FS)
    assert len(on) == 3 and abs(on[1] - 20.0) < 0.1 and abs(on[2] - 30.0) < 0.1, on
    # without the release after max_low_s and the floor, the first onset holds on for ever
    e, locked = onsets_offline(x, FS, replace(p, max_low_s=0.0, floor_s=0.0))
    assert len(onset_times(e, locked.active, FS)) == 1
    # the online detector in chunks gives the same ticks
    ends, online, _ = online_in_chunks(x, FS, np.full(2000, 37), p)
    np.testing.assert_array_equal(online.active, tr.active)
    np.testing.assert_array_equal(online.threshold, tr.threshold)


def test_reference_from_calibration_rest_is_used_from_the_first_tick():
    x = _emg(bursts=((0.5, 1.0),))
    rest = _emg(seconds=3.0, bursts=(), seed=5)
    p = OnsetParams(rule="rest")
    ref = fit_reference([rest], FS, p)
    assert ref.rule == "rest" and ref.level == pytest.approx(REST_V, rel=0.05) and ref.dead_channels == ()
    e, tr = onsets_offline(x, FS, p, reference=ref)
    on = onset_times(e, tr.active, FS)
    assert len(on) >= 1 and 0.5 < on[0] < 0.6
    _, without = onsets_offline(x, FS, p)  # learning the first 2 s would take the burst as rest
    assert onset_times(e, without.active, FS).size == 0 or onset_times(e, without.active, FS)[0] > 2.0
    # the reference survives a dict round trip (model files carry it in info)
    assert RestReference.from_dict(ref.to_dict()) == ref


def test_min_on_suppresses_short_spikes():
    x = _emg(bursts=((3.0, 3.015), (6.0, 7.0)), level=20.0)
    p = OnsetParams(rule="rest", min_on_s=0.05, env_s=0.02)
    on = onset_times(*onsets_offline(x, FS, p)[0:1], onsets_offline(x, FS, p)[1].active, FS)
    assert len(on) == 1 and on[0] > 6.0


def test_tracking_follows_a_slow_rest_drift_but_not_a_contraction():
    fs = 200.0
    rng = np.random.default_rng(3)
    t = np.arange(int(300 * fs)) / fs
    gain = REST_V * (1.0 + 0.8 * t / t[-1])  # rest level rises 80 % over 5 minutes
    x = rng.standard_normal((len(t), 4)) * gain[:, None]
    p = OnsetParams(rule="rest", on_ratio=1.5, off_ratio=1.3)
    ref = fit_reference([x[:int(5 * fs)]], fs, p)
    _, fixed = onsets_offline(x, fs, OnsetParams(rule="rest", on_ratio=1.5, off_ratio=1.3, track_s=0.0), reference=ref)
    _, tracked = onsets_offline(x, fs, p, reference=ref)
    assert fixed.active.sum() > 100 and tracked.active.sum() == 0


def test_hodges_is_the_published_rule_without_hysteresis():
    x = _emg()
    p = OnsetParams(rule="hodges")
    rest = _emg(seconds=3.0, bursts=(), seed=9)
    ref = fit_reference([rest], FS, p)
    e, tr = onsets_offline(x, FS, p, reference=ref)
    ok = np.isfinite(tr.threshold)
    np.testing.assert_allclose(tr.threshold[ok], ref.level + 3.0 * ref.sd)
    np.testing.assert_array_equal(tr.active[ok], tr.avg_rms[ok] > tr.threshold[ok])
    on = onset_times(e, tr.active, FS)
    assert np.any((on > 4.0) & (on < 4.03)) and np.any((on > 7.0) & (on < 7.03))


def test_dead_channels_and_zero_rest_level():
    p = OnsetParams(rule="rest")
    with pytest.raises(ReferenceError, match="zero"):
        fit_reference([np.zeros((3000, 4))], FS, p)
    with pytest.raises(ReferenceError, match="no rest"):
        fit_reference([], FS, p)
    with pytest.raises(ReferenceError, match="no rest"):
        fit_reference([np.ones((20, 4))], FS, p)  # shorter than the envelope window
    rest = _emg(seconds=3.0, bursts=())
    rest[:, 2] = 0.0
    assert fit_reference([rest], FS, p).dead_channels == (2,)
    with pytest.raises(ReferenceError):
        RestReference("rest", 0.0, 0.0, 10)
    # a silent stream learned online: inert, no onset storm when signal appears
    x = np.concatenate([np.zeros((3000, 4)), _emg(seconds=3.0, bursts=())])
    _, tr, det = online_in_chunks(x, FS, [25] * 400, p)
    assert det.rule.decider.dead and not tr.active.any()


def test_bad_input_and_short_files():
    p = OnsetParams(rule="rest")
    det = OnsetDetector(FS, 4, p)
    bad = np.zeros((20, 4))
    bad[3, 1] = np.nan
    with pytest.raises(SignalError):
        det.push(bad)
    with pytest.raises(SignalError):
        onsets_offline(bad, FS, p)
    e, tr = onsets_offline(np.ones((50, 4)) * 1e-5, FS, p)  # shorter than the window: ticks without values
    assert not tr.active.any() and np.isnan(tr.avg_rms).all()
    with pytest.raises(ValueError, match="unknown onset rule"):
        OnsetParams(rule="nope")
    with pytest.raises(ValueError, match="off_ratio"):
        OnsetParams(rule="rest", on_ratio=1.2, off_ratio=1.5)
    with pytest.raises(ReferenceError, match="learned for rule"):
        OnsetDetector(FS, 4, OnsetParams(rule="tkeo"), RestReference("rest", 1e-5, 1e-6, 10))


def test_reset_keeps_the_learned_rest_level():
    x = _emg()
    p = OnsetParams(rule="rest")
    det = OnsetDetector(FS, 4, p)
    det.push(x[:3000])
    level = det.rule.decider.mu
    det.reset()
    offs, tr = det.push(x[3000:])
    assert det.rule.decider.mu == pytest.approx(level, rel=0.05)
    on = onset_times(offs, tr.active, FS) + 3.0
    assert len(on) == 2 and 4.0 < on[0] < 4.1  # no 2 s re-learning after the gap


def _labelled_recording(gaps=()):
    from edge.recording import Labels
    from tests.test_frontend import _recording

    rec = _recording(seconds=20.0, gaps=gaps)
    n = len(rec.emg_t)
    rep = np.zeros(n, np.int16)
    t = rec.emg_t
    for k, onset in enumerate(np.arange(2.0, 18, 6.0)):
        rep[(t >= onset) & (t < onset + 3.0)] = k + 1
    z = np.zeros(n, np.int16)
    labels = Labels(np.where(rep > 0, 1, 0).astype(np.int16), rep, z, z.astype(np.int8), z.astype(np.int8))
    from dataclasses import replace as dc_replace

    return dc_replace(rec, labels=labels)


def test_train_stores_the_rest_reference_and_fusion_starts_from_it():
    from types import SimpleNamespace

    from edge.frontend import FrontEndParams
    from peers.fusion import _onset_settings
    from peers.runtime.training import onset_calibration

    rec = _labelled_recording()
    rest_cfg = FrontEndParams(onsets=OnsetParams(rule="rest"))
    info = onset_calibration(rec, rest_cfg)
    assert info["onset_params"]["rule"] == "rest"
    ref = RestReference.from_dict(info["onset_reference"])
    assert ref.level == pytest.approx(REST_V * np.sqrt(8 / 8), rel=0.1)  # 1e-5 V per channel at rest
    cfg, got = _onset_settings(SimpleNamespace(info=info))
    assert cfg.onsets == rest_cfg.onsets and got == ref
    other = dict(info, onset_params={**info["onset_params"], "rule": "gated"})
    cfg, got = _onset_settings(SimpleNamespace(info=other))
    assert cfg.onsets.rule == "gated" and got is None  # a reference of another rule is not used
    cfg, got = _onset_settings(SimpleNamespace(info={}))
    assert cfg == FrontEndParams() and got is None
    with pytest.raises(ValueError, match="onset parameters"):
        _onset_settings(SimpleNamespace(info={"onset_params": {"rule": "nope"}}))


def test_front_end_with_reference_online_equals_offline_across_gaps():
    from edge.frontend import FrontEnd, FrontEndParams, process_recording
    from tests.test_frontend import _assert_same, _run_online

    rec = _labelled_recording(gaps=(7.3,))
    from peers.runtime.training import onset_calibration

    cfg = FrontEndParams(onsets=OnsetParams(rule="rest"))
    ref = RestReference.from_dict(onset_calibration(rec, cfg)["onset_reference"])
    off = process_recording(rec, cfg, onset_reference=ref)
    import tests.test_frontend as tf

    orig = tf.FrontEnd
    tf.FrontEnd = lambda fs, c, _cfg=None: FrontEnd(fs, c, cfg, onset_reference=ref)
    try:
        on = _run_online(rec, cfg)
    finally:
        tf.FrontEnd = orig
    _assert_same(on, off)
    np.testing.assert_array_equal(on.onsets.threshold, off.onsets.threshold)
    # the 3 bursts (+ at most one from the notch ringing on a 30x-rest hum after the restart, past settle_s)
    assert 3 <= off.onsets.onset_id[-1] <= 4 and off.resets == 1
