import math

import numpy as np
import pytest
import pywt

from edge.mdwt import MdwtError, MdwtParams, MdwtStream, mdwt, mdwt_batch, tick_end_indices


def _ninapro_mdwt(window: np.ndarray) -> np.ndarray:
    """Straight transcription of NinaPro getmDWTfeat.m for one window (loops, no vectorization)."""
    n = window.shape[0]
    feats = []
    for ch in range(window.shape[1]):
        coeffs = pywt.wavedec(window[:, ch].astype(np.float64), "db7", level=3)
        for s_real, d in zip([0, 3, 2, 1], coeffs, strict=True):
            max_sum = len(d) if s_real == 0 else min(math.ceil(n / (2**s_real - 1)), len(d))
            feats.append(np.sum(np.abs(d[:max_sum])))
    return np.array(feats)


@pytest.fixture(scope="module")
def signal() -> np.ndarray:
    rng = np.random.default_rng(3)
    x = rng.standard_normal((6000, 12)) * 1e-4
    x[2000:3500] *= 30.0  # a burst: windows with very different scales side by side
    return x.astype(np.float32)


def test_mdwt_matches_ninapro_transcription(signal):
    for end in (400, 2417, 3600, 6000):
        w = signal[end - 400:end]
        np.testing.assert_allclose(mdwt(w), _ninapro_mdwt(w), rtol=1e-12, atol=0)


def test_truncation_reading_for_400_samples():
    # Only cD3 is truncated at N=400: 61 coefficients, ceil(400/7) = 58 used.
    w = np.zeros((400, 1))
    coeffs = pywt.wavedec(np.ones(400), "db7", level=3)
    assert [len(c) for c in coeffs] == [61, 61, 109, 206]
    w[:, 0] = np.random.default_rng(0).standard_normal(400)
    f = mdwt(w)
    c = pywt.wavedec(w[:, 0], "db7", level=3)
    assert f[1] == pytest.approx(np.abs(c[1][:58]).sum(), rel=1e-12)
    assert f[1] != pytest.approx(np.abs(c[1]).sum(), rel=1e-9)
    assert f[0] == pytest.approx(np.abs(c[0]).sum(), rel=1e-12)


def test_channel_major_ordering_and_non_negative():
    w = np.zeros((400, 3))
    w[:, 1] = np.sin(np.arange(400) * 0.3)
    f = mdwt(w)
    assert f.shape == (12,)
    assert np.all(f >= 0)
    assert np.all(f[0:4] == 0) and np.all(f[8:12] == 0) and np.all(f[4:8] > 0)


@pytest.mark.parametrize("fs", [2000.0, 1926.0, 1000.0])
def test_batch_equals_per_window(signal, fs):
    p = MdwtParams()
    n = p.window_len(fs)
    ends = tick_end_indices(len(signal), fs, p)
    batch = mdwt_batch(signal, ends, n, p, chunk=97)
    direct = np.stack([mdwt(signal[e - n:e], p) for e in ends])
    np.testing.assert_allclose(batch, direct, rtol=1e-9, atol=0)


def test_batch_arbitrary_end_indices(signal):
    rng = np.random.default_rng(1)
    ends = np.sort(rng.integers(400, len(signal) + 1, size=200))
    ends[0], ends[-1] = 400, len(signal)
    batch = mdwt_batch(signal, ends, 400)
    direct = np.stack([_ninapro_mdwt(signal[e - 400:e]) for e in ends])
    np.testing.assert_allclose(batch, direct, rtol=1e-9, atol=0)


def test_tick_end_indices_spacing():
    ends = tick_end_indices(2000 * 10, 2000.0)
    assert ends[0] == 400 and np.all(np.diff(ends) == 20) and ends[-1] == 20000
    ends = tick_end_indices(1926 * 10, 1926.0)
    # one vector per 10 ms on average: 19 or 20 samples apart, on the shared tick grid floor(k*19.26 + 0.5)
    assert set(np.diff(ends)) <= {19, 20}
    assert ends[0] == 385 and ends[-1] == 19260 and len(ends) == 1000 - 19
    assert len(tick_end_indices(100, 2000.0)) == 0


def test_stream_equals_batch_random_chunks(signal):
    rng = np.random.default_rng(2)
    for fs in (2000.0, 1926.0):
        stream = MdwtStream(fs, 12)
        vecs, ends, i = [], [], 0
        while i < len(signal):
            n = int(rng.integers(1, 60))
            v, off = stream.push(signal[i:i + n])
            vecs.append(v)
            ends.extend(i + off)
            i += n
        v = np.concatenate(vecs)
        expect_ends = tick_end_indices(len(signal), fs)
        np.testing.assert_array_equal(ends, expect_ends)
        np.testing.assert_allclose(v, mdwt_batch(signal, expect_ends, stream.window_len), rtol=1e-9, atol=0)


def test_stream_vectors_equal_one_transform_per_window(signal):
    """Chunks of fewer than BATCH_MIN_WINDOWS windows (1 sample, one tick, 7 ticks) give mdwt() of each window bit
    for bit; longer chunks (30 ticks, longer than the window) are computed from their wavelet pyramid and agree
    to float64 rounding. Both paths run, and alternate, on one stream."""
    from edge.mdwt import BATCH_MIN_WINDOWS

    rng = np.random.default_rng(5)
    stream = MdwtStream(2000.0, 12)
    n_win = stream.window_len
    i, batched, exact = 0, 0, 0
    for n in [1, 19, 20, 600, 7, 140, 1000, 60, *rng.integers(1, 700, 20)]:
        v, off = stream.push(signal[i:i + n])
        for vec, o in zip(v, off, strict=True):
            want = mdwt(signal[i + o - n_win:i + o])
            if len(v) < BATCH_MIN_WINDOWS:
                np.testing.assert_array_equal(vec, want)
            else:
                np.testing.assert_allclose(vec, want, rtol=1e-12, atol=0)
        batched += len(v) >= BATCH_MIN_WINDOWS
        exact += 0 < len(v) < BATCH_MIN_WINDOWS
        i += int(n)
        if i + 1000 > len(signal):
            break
    assert batched >= 3 and exact >= 3


def test_stream_reset_restarts_window(signal):
    s = MdwtStream(2000.0, 12)
    s.push(signal[:1000])
    s.reset()
    v, off = s.push(signal[1000:1399])
    assert len(v) == 0
    v, off = s.push(signal[1399:1421])
    np.testing.assert_array_equal(off, [1, 21])
    np.testing.assert_allclose(v[0], mdwt(signal[1000:1400]), rtol=1e-12)
    np.testing.assert_allclose(v[1], mdwt(signal[1020:1420]), rtol=1e-12)


def test_bad_input():
    with pytest.raises(MdwtError):
        mdwt(np.full((400, 2), np.nan))
    with pytest.raises(MdwtError):
        mdwt(np.zeros(400))
    x = np.zeros((1000, 2))
    x[500, 1] = np.inf
    with pytest.raises(MdwtError, match="NaN or inf"):
        mdwt_batch(x, np.array([600]), 400)
    with pytest.raises(MdwtError, match="end indices"):
        mdwt_batch(x, np.array([300]), 400)
    with pytest.raises(MdwtError):
        MdwtStream(2000.0, 2).push(np.zeros((10, 3)))


@pytest.mark.filterwarnings("ignore::UserWarning")
@pytest.mark.parametrize("n", [60, 120, 151])
def test_batch_short_windows_fall_back_or_match(signal, n):
    # windows too short for interior coefficients at level 3 take the direct path; results always match
    ends = np.arange(n, 3000, 23)
    np.testing.assert_allclose(mdwt_batch(signal, ends, n), np.stack([_ninapro_mdwt(signal[e - n:e]) for e in ends]),
                               rtol=1e-9, atol=0)
