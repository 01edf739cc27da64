"""Kernels, KRLS and the grid search on small hand-made problems."""

import numpy as np
import pytest
import torch

from edge.kernels import (
    CueKernel,
    KernelInputError,
    MultiCueKernel,
    chi2_distance,
    exp_chi2_kernel,
    rbf_kernel,
    sq_euclidean_distance,
)
from edge.krls import KRLSClassifier, one_vs_all_targets
from edge.model_selection import GridSpec, grid_search, repetition_folds
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)


def _chi2_direct(x, y):
    out = np.zeros((len(x), len(y)))
    for i in range(len(x)):
        for j in range(len(y)):
            num = (x[i] - y[j]) ** 2
            den = x[i] + y[j]
            out[i, j] = np.sum(np.where(den > 0, num / np.where(den > 0, den, 1), 0.0))
    return out


def test_chi2_distance_matches_direct_formula_including_zeros():
    rng = np.random.default_rng(0)
    x = rng.random((7, 5))
    y = rng.random((600, 5))  # more rows than one block
    x[0, :2] = 0.0
    y[3, 1:3] = 0.0
    y[4] = x[1]
    d = chi2_distance(x, y, dtype=torch.float64).numpy()
    np.testing.assert_allclose(d, _chi2_direct(x, y), rtol=1e-9, atol=1e-12)
    assert d[1, 4] == pytest.approx(0.0, abs=1e-12)
    d32 = chi2_distance(y[:600], x, dtype=torch.float32).numpy()
    np.testing.assert_allclose(d32, _chi2_direct(y, x), rtol=1e-4, atol=1e-5)
    k = exp_chi2_kernel(x, x, gamma=0.5, dtype=torch.float64).numpy()
    np.testing.assert_allclose(np.diag(k), 1.0)
    np.testing.assert_allclose(k, np.exp(-0.5 * _chi2_direct(x, x)), rtol=1e-9)


def test_exp_chi2_kernel_rejects_negative_nan_inputs_and_bad_gamma():
    """(The distance's own checks, on both its paths: tests/test_chi2_jit.py.)"""
    x = np.ones((3, 4))
    bad = x.copy()
    bad[1, 2] = -1e-6
    with pytest.raises(KernelInputError, match="non-negative"):
        exp_chi2_kernel(x, bad, 1.0)
    bad[1, 2] = np.nan
    with pytest.raises(KernelInputError, match="NaN"):
        exp_chi2_kernel(bad, x, 1.0)
    with pytest.raises(KernelInputError, match="gamma"):
        exp_chi2_kernel(x, x, 0.0)


def test_rbf_and_multicue_kernel():
    rng = np.random.default_rng(1)
    feats = rng.normal(size=(4, 6))
    x = feats[rng.integers(0, 4, 50)]  # repeated rows, as held CNN features are
    y = feats[rng.integers(0, 4, 30)] + 0.0
    d = sq_euclidean_distance(x, y, dtype=torch.float64).numpy()
    np.testing.assert_allclose(d, ((x[:, None] - y[None]) ** 2).sum(-1), atol=1e-10)
    k = rbf_kernel(x, y, 0.3, dtype=torch.float64).numpy()
    np.testing.assert_allclose(k, np.exp(-0.3 * d), rtol=1e-12)
    e = rng.random((50, 3))
    ey = rng.random((30, 3))
    mc = MultiCueKernel([CueKernel("emg", "chi2", 0.7, 0.6), CueKernel("cnn", "rbf", 0.3, 0.4)])
    km = mc({"emg": e, "cnn": x}, {"emg": ey, "cnn": y}, dtype=torch.float64).numpy()
    np.testing.assert_allclose(km, 0.6 * np.exp(-0.7 * _chi2_direct(e, ey)) + 0.4 * k, rtol=1e-10)
    # a zero-weight cue is skipped and may be absent
    only = MultiCueKernel([CueKernel("emg", "chi2", 0.7, 1.0), CueKernel("cnn", "rbf", 0.3, 0.0)])
    np.testing.assert_allclose(only({"emg": e}, {"emg": ey}, torch.float64).numpy(),
                               np.exp(-0.7 * _chi2_direct(e, ey)), rtol=1e-10)
    with pytest.raises(KernelInputError, match="missing"):
        mc({"emg": e}, {"emg": ey})
    with pytest.raises(KernelInputError, match="distinct"):
        MultiCueKernel([CueKernel("a", "rbf", 1, 1), CueKernel("a", "rbf", 1, 1)])
    with pytest.raises(KernelInputError, match="unknown kernel"):
        CueKernel("a", "linear", 1, 1)


def _blobs(n_per, n_classes, dim, seed, spread=0.15):
    rng = np.random.default_rng(seed)
    centers = rng.random((n_classes, dim)) * 2 + 0.5
    y = np.repeat(np.arange(n_classes), n_per)
    x = np.abs(centers[y] + spread * rng.normal(size=(len(y), dim)))
    return x, y


@pytest.mark.parametrize("scale", [True, False])
def test_krls_dual_coefficients_match_direct_dense_solve(scale):
    x, y = _blobs(20, 3, 4, seed=2)
    y = y * 2 + 1  # class ids need not be 0..c-1
    cues = [CueKernel("emg", "chi2", 0.8, 1.0)]
    clf = KRLSClassifier(cues, lam=2.0**-6, scale_lambda_by_n=scale, dtype="float64").fit({"emg": x}, y)
    assert list(clf.classes_) == [1, 3, 5]
    k = np.exp(-0.8 * _chi2_direct(x, x))
    ridge = 2.0**-6 * (len(x) if scale else 1)
    targets = one_vs_all_targets(y, clf.classes_)
    assert set(np.unique(targets)) == {-1.0, 1.0}
    direct = np.linalg.solve(k + ridge * np.eye(len(x)), targets)
    np.testing.assert_allclose(clf.dual_coef_, direct, rtol=1e-8, atol=1e-10)
    xt, yt = _blobs(10, 3, 4, seed=2)
    scores = clf.decision_function({"emg": xt})
    np.testing.assert_allclose(scores, np.exp(-0.8 * _chi2_direct(xt, x)) @ direct, rtol=1e-8, atol=1e-10)
    assert np.mean(clf.predict({"emg": xt}) == yt * 2 + 1) > 0.9
    if scale:  # float32 (default) is accurate at the ridge sizes of Rifkin's lam * n
        clf32 = KRLSClassifier(cues, lam=2.0**-6, scale_lambda_by_n=scale).fit({"emg": x}, y)
        np.testing.assert_allclose(clf32.dual_coef_, direct, rtol=2e-3, atol=2e-3)


def test_krls_rejects_bad_input():
    x, y = _blobs(5, 2, 3, seed=3)
    cues = [CueKernel("emg", "chi2", 1.0, 1.0)]
    with pytest.raises(ValueError, match="lam"):
        KRLSClassifier(cues, lam=0.0).fit({"emg": x}, y)
    with pytest.raises(ValueError, match="shape"):
        KRLSClassifier(cues).fit({"emg": x}, y[:-1])
    with pytest.raises(KernelInputError, match="non-negative"):
        KRLSClassifier(cues).fit({"emg": -x}, y)


def test_repetition_folds():
    rep = np.array([1, 1, 2, 3, 3, 2, 1])
    folds = repetition_folds(rep)
    assert len(folds) == 3
    for (tr, va), r in zip(folds, [1, 2, 3], strict=True):
        assert set(rep[va]) == {r} and r not in set(rep[tr])
        assert sorted(np.concatenate([tr, va]).tolist()) == list(range(len(rep)))
    with pytest.raises(ValueError, match="2 repetitions"):
        repetition_folds(np.ones(4))


def _two_cue_problem(seed=0):
    """Classes 0-3; cue 'emg' separates {0,1} from {2,3} only, cue 'cnn' separates {0,2} from {1,3} only:
    each single cue can reach at most ~50 %, their combination ~100 %."""
    rng = np.random.default_rng(seed)
    n_rep, per = 3, 12
    y = np.tile(np.repeat(np.arange(4), per), n_rep)
    rep = np.repeat(np.arange(1, n_rep + 1), 4 * per)
    a = np.where(y < 2, 1.0, 3.0)[:, None] + 0.2 * rng.random((len(y), 5))
    b = np.where(y % 2 == 0, 0.0, 8.0)[:, None] + rng.normal(size=(len(y), 6))
    return {"emg": a, "cnn": b}, y, rep


def test_grid_search_matches_brute_force_and_finds_combination():
    X, y, rep = _two_cue_problem()
    grid = GridSpec(lams=(2.0**-10, 2.0**-4, 2.0**2), gammas=((0.5, 4.0), (0.01, 0.1)), weights=(0.0, 0.5, 1.0),
                    dtype="float64")
    res = grid_search(X, y, rep, grid)
    assert res.n_factorizations == len(res.configurations) * 3 * 3
    # brute force: fit/predict a fresh classifier per configuration, lambda and fold
    for i, (w, gammas) in enumerate(res.configurations):
        cues = [CueKernel(n, k, g, wc) for (n, k), g, wc in zip(grid.cues, gammas, (w, 1 - w), strict=True)
                if g is not None]
        for j, lam in enumerate(grid.lams):
            for f, (tr, va) in enumerate(repetition_folds(rep)):
                clf = KRLSClassifier(cues, lam=lam, dtype="float64").fit({k: v[tr] for k, v in X.items()}, y[tr])
                acc = np.mean(clf.predict({k: v[va] for k, v in X.items()}) == y[va])
                assert res.scores[i, j, f] == pytest.approx(acc)
    assert res.best.weights == (0.5, 0.5) and res.best.score > 0.95
    assert res.best_single["emg"].weights == (1.0, 0.0) and res.best_single["emg"].gammas[1] is None
    assert res.best_single["cnn"].weights == (0.0, 1.0) and res.best_single["cnn"].score < 0.75
    assert res.best.score > res.best_single["emg"].score


def test_grid_search_flags_edges_and_collapses_axes():
    X, y, rep = _two_cue_problem(1)
    grid = GridSpec(lams=(2.0**-12, 2.0**-8), gammas=((0.5, 1.0, 2.0), (0.01, 0.02)), weights=(0.0, 0.3, 1.0))
    assert len(grid.configurations()) == 3 * 2 + 3 + 2
    res = grid_search(X, y, rep, grid)
    assert any(e.startswith("lambda=") for e in res.best.edges)  # two lambdas: always an edge
    choice = res.best_single["emg"]
    assert not any(e.startswith("gamma_cnn") for e in choice.edges)  # unused gamma is never flagged
    assert ("gamma_emg=min" in choice.edges) == (choice.gammas[0] == 0.5)
    assert GridSpec.from_json(grid.to_json()) == grid
    with pytest.raises(ValueError):
        GridSpec(weights=(1.5,))


def test_eigh_solver_gives_the_same_scores_as_cholesky():
    X, y, rep = _two_cue_problem(2)
    kw = dict(lams=(2.0**-10, 2.0**-6, 2.0**-2), gammas=((0.5, 2.0), (0.01, 0.1)), weights=(0.0, 0.4, 1.0),
              dtype="float64")
    a = grid_search(X, y, rep, GridSpec(**kw))
    b = grid_search(X, y, rep, GridSpec(solver="eigh", **kw))
    np.testing.assert_allclose(a.scores, b.scores)
    assert b.n_factorizations == len(b.configurations) * 3  # one per configuration and fold, for all lambdas
    assert a.best == b.best
    with pytest.raises(ValueError, match="solver"):
        GridSpec(solver="lu")
