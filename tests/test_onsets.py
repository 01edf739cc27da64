import numpy as np
import pytest

from edge.onsets import OnsetDetector, OnsetParams, OnsetTrack, onsets_offline
from edge.ticks import SignalError, tick_ends

FS = 2000.0
GATED = OnsetParams(rule="gated")  # the Bollinger rule with the relative-width gate (the previous default)
PAPER = OnsetParams(rule="paper")


def _emg(seconds: float = 8.0, fs: float = FS, bursts=((2.0, 4.5), (6.0, 7.0)), seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * fs)) / fs
    gain = np.ones_like(t) * 1e-5
    for a, b in bursts:
        gain[(t >= a) & (t < b)] = 2e-4
    return rng.standard_normal((len(t), 12)) * gain[:, None]


def online_in_chunks(x: np.ndarray, fs: float, chunks, params=None, reference=None):
    """The online detector fed ``x`` in chunks of the given sizes: (tick ends, OnsetTrack, the detector)."""
    det = OnsetDetector(fs, x.shape[1], params, reference)
    ends, parts, i = [], [], 0
    for n in chunks:
        if i >= len(x):
            break
        offs, track = det.push(x[i:i + n])
        ends.extend(i + offs)
        parts.append(track)
        i += n
    return np.asarray(ends), OnsetTrack.concatenate(parts), det


@pytest.mark.parametrize("fs", [FS, 1926.0])
def test_online_equals_offline_bit_exact(fs):
    x = _emg(fs=fs)
    rng = np.random.default_rng(1)
    ends, on, _ = online_in_chunks(x, fs, rng.integers(1, 80, size=100000), GATED)
    e_off, off = onsets_offline(x, fs, GATED)
    np.testing.assert_array_equal(ends, e_off)
    for f in ("avg_rms", "bollinger", "active", "onset_id"):
        np.testing.assert_array_equal(getattr(on, f), getattr(off, f), err_msg=f)


def test_matches_direct_windowed_numpy():
    x = _emg()
    p = GATED
    e, tr = onsets_offline(x, FS, p)
    n, m = p.rms_len(FS), p.boll_len()
    assert (n, m) == (600, 30)
    direct = np.array([np.sqrt(np.mean(x[k - n:k] ** 2, axis=0)).mean() if k >= n else np.nan for k in e])
    np.testing.assert_allclose(tr.avg_rms, direct, rtol=1e-9)
    assert np.isnan(tr.avg_rms[e < n]).all()
    for i in range(m - 1 + 29, len(e), 37):
        w = direct[i - m + 1:i + 1]
        assert tr.bollinger[i] == pytest.approx((w[-1] - w.mean()) / w.std(), rel=1e-7, abs=1e-9)
    assert np.isnan(tr.bollinger[:m - 1 + 29]).all()  # RMS warm-up (29 ticks) then a full Bollinger window


def test_bursts_produce_onsets_near_their_start():
    x = _emg()
    e, tr = onsets_offline(x, FS, GATED)
    t = (e - 1) / FS
    starts = t[np.flatnonzero(np.diff(tr.active.astype(int)) == 1) + 1]
    for burst in (2.0, 6.0):
        assert np.any((starts >= burst) & (starts < burst + 0.06)), starts
    # ids count rising edges
    assert tr.onset_id[-1] == len(starts) + int(tr.active[0])
    # while the burst is steady (after the 300 ms windows caught up) the envelope is flat: no onset
    steady = (t > 2.8) & (t < 4.4)
    assert tr.active[steady].mean() < 0.1


def test_constant_signal_std_zero_gives_no_onset():
    x = np.zeros((4000, 3))
    e, tr = onsets_offline(x, FS, GATED)
    assert not tr.active.any()
    assert np.all(tr.bollinger[~np.isnan(tr.bollinger)] == 0.0)
    _, on, _ = online_in_chunks(x, FS, [33] * 200, GATED)
    assert not on.active.any()


def test_reset_restarts_windows_keeps_ids():
    x = _emg()
    det = OnsetDetector(FS, 12, GATED)
    _, a = det.push(x[:10000])
    det.reset()
    offs, b = det.push(x[10000:])
    e2, ref = onsets_offline(x[10000:], FS, GATED, last_id=int(a.onset_id[-1]))
    np.testing.assert_array_equal(offs, e2)
    np.testing.assert_array_equal(b.onset_id, ref.onset_id)
    np.testing.assert_array_equal(b.bollinger, ref.bollinger)


def test_bad_input():
    det = OnsetDetector(FS, 12)
    with pytest.raises(SignalError):
        det.push(np.zeros((20, 11)))
    bad = np.zeros((20, 12))
    bad[3, 3] = np.inf
    with pytest.raises(SignalError):
        det.push(bad)
    assert det._ticks.count == 0  # rejected chunks leave the state untouched
    with pytest.raises(SignalError):
        onsets_offline(np.full((100, 2), np.nan), FS)
    assert len(tick_ends(0, FS, 0.01)) == 0


def test_relative_std_gate_removes_rest_onsets_keeps_bursts():
    x = _emg()
    e, plain = onsets_offline(x, FS, PAPER)
    p = OnsetParams(rule="gated", min_relative_std=0.2)
    e2, gated = onsets_offline(x, FS, p)
    t = (e - 1) / FS
    rest = (t > 0.8) & (t < 1.9)
    assert plain.active[rest].any() and not gated.active[rest].any()
    starts = t[np.flatnonzero(np.diff(gated.active.astype(int)) == 1) + 1]
    for burst in (2.0, 6.0):
        assert np.any((starts >= burst) & (starts < burst + 0.06))
    assert not (gated.active & ~plain.active).any()  # the gate only removes
    ends, on, _ = online_in_chunks(x, FS, [37] * 1000, p)
    np.testing.assert_array_equal(on.active, gated.active)


def test_gated_rule_is_the_paper_rule_plus_the_relative_width_gate():
    """Gate 0.05 (chosen by the ablation in the README); "paper" ignores it, and gate 0 is the paper's rule."""
    assert GATED.min_relative_std == 0.05 and OnsetParams().rule == "rest"  # the default since docs/onsets.md
    x = _emg()
    _, paper = onsets_offline(x, FS, PAPER)
    _, paper0 = onsets_offline(x, FS, OnsetParams(rule="gated", min_relative_std=0.0))
    _, gated = onsets_offline(x, FS, GATED)
    np.testing.assert_array_equal(paper.active, paper0.active)
    assert not (gated.active & ~paper.active).any() and paper.active.sum() > gated.active.sum()
