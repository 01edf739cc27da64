import numpy as np
import pytest

from edge.recording import Labels
from edge.relabel import RelabelParams, _block_features, relabel, relabel_intervals, stimulus_intervals

FS = 2000.0


def _session(seed: int = 0, n_moves: int = 6, fs: float = FS, cue_s: float = 5.0, n_ch: int = 12):
    """Rest noise, then per movement a cue of 5 s and the real contraction from cue + RT to cue + 5 s + lag."""
    rng = np.random.default_rng(seed)
    period = cue_s + 4.0
    n = int((1.5 + n_moves * period) * fs)
    gain = np.full(n, 1e-5)
    grasp = np.zeros(n, np.int16)
    rep = np.zeros(n, np.int16)
    truth = []
    for k in range(n_moves):
        cue = 1.5 + k * period
        onset = cue + rng.uniform(0.25, 0.7)
        offset = cue + cue_s + rng.uniform(-0.3, 0.6)
        a, b = int(onset * fs), int(offset * fs)
        gain[a:b] = 1e-5 * rng.uniform(8, 20, size=1)
        s, e = int(cue * fs), int((cue + cue_s) * fs)
        grasp[s:e] = 1 + k % 3
        rep[s:e] = 1 + k % 4
        truth.append((a, b))
    mix = rng.uniform(0.3, 1.0, (n_ch,))
    x = rng.standard_normal((n, n_ch)) * gain[:, None] * mix[None, :]
    z = np.zeros(n, np.int16)
    return x.astype(np.float32), Labels(grasp, rep, z, z.astype(np.int8), z.astype(np.int8)), truth


def test_stimulus_intervals():
    _, labels, truth = _session()
    st = stimulus_intervals(labels)
    assert len(st) == 6
    assert st[0][0] == int(1.5 * FS) and st[0][1] == int(6.5 * FS) and st[0][2:] == (1, 1)


def test_relabel_finds_true_onsets_and_offsets():
    x, labels, truth = _session()
    moves = relabel_intervals(x, FS, labels)
    err_on = [abs(m.start - a) / FS for m, (a, _) in zip(moves, truth, strict=True)]
    err_off = [abs(m.end - b) / FS for m, (_, b) in zip(moves, truth, strict=True)]
    assert max(err_on) <= 0.02 and max(err_off) <= 0.02
    out = relabel(x, FS, labels)
    assert out.regrasp is not None and out.rerepetition is not None
    a, b = truth[2]
    assert np.all(out.regrasp[a + 40:b - 40] == 3) and np.all(out.regrasp[a - 200:a - 40] == 0)
    assert np.all(out.rerepetition[a + 40:b - 40] == 3)
    np.testing.assert_array_equal(out.grasp, labels.grasp)  # stimulus kept


@pytest.mark.parametrize("feature", ["log-rms", "raw"])
def test_alternative_observations(feature):
    x, labels, truth = _session(n_moves=2, cue_s=3.0, n_ch=4)
    moves = relabel_intervals(x, FS, labels, RelabelParams(feature=feature))
    for m, (a, b) in zip(moves, truth, strict=True):
        assert abs(m.start - a) / FS <= 0.03 and abs(m.end - b) / FS <= 0.03
    with pytest.raises(ValueError, match="feature"):
        relabel_intervals(x, FS, labels, RelabelParams(feature="bogus"))


def test_coarse_to_fine_equals_exhaustive():
    x, labels, _ = _session(seed=3, n_moves=3, cue_s=2.0, n_ch=4)
    fast = relabel_intervals(x, FS, labels)
    full = relabel_intervals(x, FS, labels, RelabelParams(exhaustive=True))
    assert [(m.start, m.end) for m in fast] == [(m.start, m.end) for m in full]


def test_constraints_hold():
    x, labels, _ = _session(seed=5)
    p = RelabelParams()
    for m in relabel_intervals(x, FS, labels, p):
        length = m.stim_end - m.stim_start
        assert m.start >= m.stim_start + p.onset_min_delay_s * FS - 20
        assert m.end <= m.stim_end + p.offset_max_extra_s * FS + 20
        assert m.end - m.start >= p.min_fraction * length - 20


def test_likelihood_matches_direct_gaussian_fit():
    # the chosen pair beats every other pair under a direct ML-Gaussian computation (exhaustive search)
    x, labels, _ = _session(seed=7, n_moves=1, cue_s=2.5, n_ch=4)
    p = RelabelParams(exhaustive=True)
    (m,) = relabel_intervals(x, FS, labels, p)
    f, starts = _block_features(x, FS, p.grid_s)
    a = int(np.searchsorted(starts, m.stim_start)) - 100
    z = int(np.searchsorted(starts, m.stim_end)) + 200
    seg = f[a:z]
    ridge = p.ridge * np.mean(np.var(seg, axis=0))

    def ll(piece):
        cov = np.cov(piece.T, bias=True) + ridge * np.eye(piece.shape[1])
        return -0.5 * len(piece) * np.linalg.slogdet(cov)[1]

    def total(i0, i1):
        j0, j1 = i0 - a, i1 - a
        return ll(seg[j0:j1]) + ll(np.concatenate([seg[:j0], seg[j1:]]))

    i0 = int(np.searchsorted(starts, m.start))
    i1 = int(np.searchsorted(starts, m.end))
    assert m.log_likelihood == pytest.approx(total(i0, i1), rel=1e-9)
    for d0, d1 in ((-3, 0), (3, 0), (0, -3), (0, 3), (-10, 10)):
        assert total(i0 + d0, i1 + d1) < m.log_likelihood


def test_1926_hz_and_bad_input():
    x, labels, truth = _session(n_moves=2, fs=1926.0)
    moves = relabel_intervals(x, 1926.0, labels)
    assert abs(moves[0].start - truth[0][0]) / 1926.0 <= 0.02
    with pytest.raises(ValueError):
        relabel(x[:-5], 1926.0, labels)
    bad = x.copy()
    bad[10, 0] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        relabel(bad, 1926.0, labels)
