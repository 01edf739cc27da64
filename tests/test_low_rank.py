"""Exact low-rank KRLS for cues with repeated rows (edge.low_rank): distinct rows, the U x U solve against the
dense Cholesky, and prediction through the distinct vectors against the explicit kernel product."""

import numpy as np
import pytest
import torch

from edge.kernels import CueKernel, MultiCueKernel
from edge.krls import KRLSClassifier, fit_dual, one_vs_all_targets
from edge.low_rank import project_dual, row_groups, solve_low_rank
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)

CNN = [CueKernel("cnn", "rbf", 0.05, 1.0)]
MIXED = [CueKernel("emg", "chi2", 0.5, 0.6), CueKernel("cnn", "rbf", 0.05, 0.4)]


def _held(seed=0, n=400, u=30, d=16):
    """EMG-like distinct rows and a CNN-like cue held in runs (u distinct vectors, some revisited)."""
    rng = np.random.default_rng(seed)
    feats = rng.normal(size=(u, d))
    runs = np.repeat(rng.integers(0, u, n // 10), 10)  # runs of 10 equal rows, vectors recur across runs
    y = rng.integers(0, 4, n)
    return {"emg": rng.random((n, 8)), "cnn": feats[runs]}, y, feats


def test_row_groups_are_exact_including_sign_of_zero():
    x, _, _ = _held()
    first, inverse = row_groups(x["cnn"])
    np.testing.assert_array_equal(x["cnn"][first[inverse]], x["cnn"])
    assert len(first) == len(np.unique(x["cnn"], axis=0))
    assert all(f == np.flatnonzero(inverse == g)[0] for g, f in enumerate(first))  # each group's first row
    a = np.zeros((4, 3))
    a[1, 0] = -0.0  # equal value, other bits: kept apart (the byte-wise check and fallback decide)
    a[3] = 5.0
    f, i = row_groups(a)
    assert len(f) == 3 and i[0] == i[2] != i[1]
    f, i = row_groups(np.zeros((0, 3)))
    assert len(f) == len(i) == 0
    f, i = row_groups(np.arange(12.0).reshape(6, 2))  # all distinct
    assert len(f) == 6 and np.array_equal(np.sort(f[i]), np.arange(6))


@pytest.mark.parametrize("ridge", [2.0**-6, 2.0**-10 * 400, 3.0])
def test_low_rank_solve_equals_dense_cholesky(ridge):
    x, y, _ = _held(1)
    classes = np.unique(y)
    targets = torch.as_tensor(one_vs_all_targets(y, classes))
    kernel = MultiCueKernel(CNN)
    first, inverse = row_groups(x["cnn"])
    rows = {"cnn": x["cnn"][first]}
    alpha = solve_low_rank(kernel(rows, rows, torch.float64), inverse, targets, ridge)
    dense = fit_dual(kernel(x, x, torch.float64), targets, ridge)
    np.testing.assert_allclose(alpha.numpy(), dense.numpy(), rtol=1e-8, atol=1e-10 * float(dense.abs().max()))
    with pytest.raises(ValueError, match="at least one row"):
        solve_low_rank(kernel(rows, rows, torch.float64), np.zeros(len(y), np.int64), targets, ridge)


@pytest.mark.parametrize("cues", [CNN, [CueKernel("cnn", "rbf", 0.05, 0.7)]])
@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_classifier_low_rank_solver_equals_cholesky_and_the_explicit_kernel(cues, dtype):
    x, y, feats = _held(2)
    lam = 2.0**-8
    chol = KRLSClassifier(cues, lam, dtype=dtype, solver="cholesky").fit(x, y)
    auto = KRLSClassifier(cues, lam, dtype=dtype).fit(x, y)  # 30 distinct rows of 400: the low-rank solve
    assert auto.dual_coef_.dtype == np.dtype(dtype) and auto.dtype_ == dtype
    tol = 1e-9 if dtype == "float64" else 2e-5
    np.testing.assert_allclose(auto.dual_coef_, chol.dual_coef_, rtol=0, atol=tol * np.abs(chol.dual_coef_).max())
    rng = np.random.default_rng(5)
    seen, unseen = feats[rng.integers(0, 30, 60)], rng.normal(size=(30, 16))
    xt = {"emg": rng.random((90, 8)), "cnn": np.concatenate([seen, unseen])}
    explicit = MultiCueKernel(cues)(xt, auto.X_fit_, torch.float64).numpy() @ auto.dual_coef_.astype(np.float64)
    np.testing.assert_allclose(auto.decision_function(xt), explicit, rtol=0, atol=tol * np.abs(explicit).max() * 10)
    np.testing.assert_array_equal(auto.predict(xt), chol.predict(xt))


def test_mixed_cue_prediction_splits_into_dense_and_low_rank_parts():
    x, y, feats = _held(3)
    clf = KRLSClassifier(MIXED, 2.0**-8, dtype="float64").fit(x, y)  # EMG rows distinct: dense Cholesky
    assert list(clf._cue_groups()) == ["cnn"]
    np.testing.assert_array_equal(clf.dual_coef_, KRLSClassifier(MIXED, 2.0**-8, dtype="float64",
                                                                 solver="cholesky").fit(x, y).dual_coef_)
    explicit = MultiCueKernel(MIXED)(x, clf.X_fit_, torch.float64).numpy() @ clf.dual_coef_
    np.testing.assert_allclose(clf.decision_function(x), explicit, rtol=0, atol=1e-10 * np.abs(explicit).max())
    forced = KRLSClassifier(MIXED, 2.0**-8, dtype="float64", solver="low_rank").fit(x, y)  # U = n: still exact
    np.testing.assert_allclose(forced.dual_coef_, clf.dual_coef_, rtol=0, atol=1e-8 * np.abs(clf.dual_coef_).max())
    with pytest.raises(ValueError, match="solver"):
        KRLSClassifier(MIXED, solver="qr").fit(x, y)


def test_project_dual_sums_per_vector():
    alpha = torch.arange(12.0).reshape(6, 2)
    np.testing.assert_array_equal(project_dual(np.array([0, 1, 0, 2, 2, 2]), 3, alpha).numpy(),
                                  [[4, 6], [2, 3], [24, 27]])
