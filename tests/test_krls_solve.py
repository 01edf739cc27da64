"""The one KRLS solve (ridge, Cholesky, float64 retry) of the classifier and the grid search; estimator basics
(fitted check, parameters, repr)."""

import numpy as np
import pytest
import torch

from edge.factorization import NotPositiveDefinite
from edge.kernels import CueKernel, MultiCueKernel, chi2_distance
from edge.krls import KRLSClassifier, NotFittedError, fit_dual, solve_dual
from edge.model_selection import GridSpec, grid_search, repetition_folds
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)

CUES = [CueKernel("emg", "chi2", 0.5, 1.0)]
TINY_RIDGE = 1e-9  # lost in float32 next to the kernel's unit diagonal, kept in float64


def _duplicated_problem(spread=0.2, seed=0):
    """3 classes x 3 repetitions x 4 points, every sample present twice. Duplicate rows make the kernel matrix
    exactly singular, so ``K + 1e-9 I`` is positive definite in float64 but not in float32 (1 + 1e-9 == 1 there:
    the second pivot of a duplicate pair is exactly 0). Features are float32 numbers, so both precisions see
    the same inputs."""
    rng = np.random.default_rng(seed)
    c, r, p = 3, 3, 4
    centers = rng.random((c, 5)) * 2 + 0.5
    base = np.abs(centers[np.repeat(np.arange(c), r * p)] + spread * rng.normal(size=(c * r * p, 5)))
    x = np.repeat(base.astype(np.float32), 2, axis=0)
    y = np.repeat(np.arange(c), r * p * 2)
    rep = np.tile(np.repeat(np.arange(1, r + 1), p * 2), c)
    return x, y, rep


def test_kernel_is_not_float32_positive_definite_but_float64_is():
    x, _, _ = _duplicated_problem()
    k = MultiCueKernel(CUES)({"emg": x}, {"emg": x}, torch.float32)
    targets = torch.ones(len(x), 3)
    with pytest.raises(NotPositiveDefinite, match="float32"):
        fit_dual(k.clone(), targets, TINY_RIDGE)
    alpha = fit_dual(k.to(torch.float64), targets, TINY_RIDGE)
    assert alpha.dtype == torch.float64 and bool(torch.isfinite(alpha).all())


def test_float64_retry_keeps_float64_coefficients_and_kernel():
    x, y, _ = _duplicated_problem()
    clf = KRLSClassifier(CUES, lam=TINY_RIDGE, scale_lambda_by_n=False).fit({"emg": x}, y)  # asks for float32
    ref = KRLSClassifier(CUES, lam=TINY_RIDGE, scale_lambda_by_n=False, dtype="float64").fit({"emg": x}, y)
    assert clf.dtype == "float32"  # the parameter is untouched ...
    assert clf.dtype_ == "float64" and clf.dual_coef_.dtype == np.float64  # ... the solution stays float64
    np.testing.assert_array_equal(clf.dual_coef_, ref.dual_coef_)
    # prediction evaluates the kernel in float64 too: the same scores as the float64 classifier, to the bit
    np.testing.assert_array_equal(clf.decision_function({"emg": x}), ref.decision_function({"emg": x}))
    # a float32 copy of the coefficients (what the retry used to return) is measurably different
    assert np.abs(clf.dual_coef_.astype(np.float32) - ref.dual_coef_).max() > 1e-7
    # precomputed distances in the requested float32 are accepted and evaluated in float64
    d32 = chi2_distance(x, x, torch.float32)
    np.testing.assert_allclose(clf.decision_function({"emg": x}, {"emg": d32}), ref.decision_function({"emg": x}),
                               rtol=0, atol=5e-3)  # float32 distance rounding x |alpha| ~ 300
    np.testing.assert_array_equal(clf.predict({"emg": x}), ref.predict({"emg": x}))


def test_no_retry_keeps_the_requested_float32():
    x, y, _ = _duplicated_problem()
    clf = KRLSClassifier(CUES, lam=2.0**-6).fit({"emg": x}, y)
    assert clf.dtype_ == "float32" and clf.dual_coef_.dtype == np.float32


def test_solve_dual_asks_for_float64_only_after_float32_fails_and_raises_when_both_fail():
    x, _, _ = _duplicated_problem()
    k64 = MultiCueKernel(CUES)({"emg": x}, {"emg": x}, torch.float64)
    asked = []

    def kernel(dt):
        asked.append(dt)
        return k64.to(dt, copy=True)

    targets = torch.ones(len(x), 2)
    assert solve_dual(kernel, targets, 1.0).dtype == torch.float32 and asked == [torch.float32]
    asked.clear()
    assert solve_dual(kernel, targets, TINY_RIDGE).dtype == torch.float64
    assert asked == [torch.float32, torch.float64]
    asked.clear()
    with pytest.raises(NotPositiveDefinite, match="float64"):  # 1 + 1e-20 == 1 in float64 as well
        solve_dual(kernel, targets, 1e-20)
    assert asked == [torch.float32, torch.float64]
    with pytest.raises(NotPositiveDefinite):
        KRLSClassifier(CUES, lam=1e-20, scale_lambda_by_n=False).fit({"emg": x}, np.arange(len(x)) % 3)


def test_grid_search_retry_agrees_with_the_classifier_fold_by_fold():
    """Lambda 1e-9 needs the float64 retry in every fold, 1e-2 does not; the float32 grid search scores each
    fold as the float32 classifier (through the same solve) does."""
    x, y, rep = _duplicated_problem(spread=1.0)
    grid = GridSpec(lams=(TINY_RIDGE, 1e-2), gammas=((0.5, 2.0),), weights=(1.0,), cues=(("emg", "chi2"),),
                    scale_lambda_by_n=False)
    res = grid_search({"emg": x}, y, rep, grid)
    assert res.n_factorizations == len(res.configurations) * len(grid.lams) * 3
    dtypes = set()
    for i, (_, gammas) in enumerate(res.configurations):
        for j, lam in enumerate(grid.lams):
            for f, (tr, va) in enumerate(repetition_folds(rep)):
                clf = KRLSClassifier([CueKernel("emg", "chi2", gammas[0], 1.0)], lam=lam, scale_lambda_by_n=False)
                clf.fit({"emg": x[tr]}, y[tr])
                dtypes.add((lam, clf.dtype_))
                assert res.scores[i, j, f] == pytest.approx(np.mean(clf.predict({"emg": x[va]}) == y[va]))
    assert dtypes == {(TINY_RIDGE, "float64"), (1e-2, "float32")}
    assert 0.2 < res.scores.mean() < 0.9  # a real classification problem, not all-correct


def test_predict_before_fit_raises_not_fitted():
    clf = KRLSClassifier(CUES)
    x = np.ones((3, 5))
    for call in (lambda: clf.predict({"emg": x}), lambda: clf.decision_function({"emg": x})):
        with pytest.raises(NotFittedError, match="not fitted yet; call 'fit'"):
            call()
    assert issubclass(NotFittedError, ValueError) and issubclass(NotFittedError, AttributeError)


def test_repr_shows_the_parameters_and_round_trips():
    clf = KRLSClassifier([CueKernel("emg", "chi2", 2.0**-10, 0.4), CueKernel("cnn", "rbf", 2.0**-16, 0.6)],
                         lam=2.0**-8, scale_lambda_by_n=False, dtype="float64")
    text = repr(clf)
    assert text.startswith("KRLSClassifier(cues=(CueKernel(name='emg', kind='chi2', gamma=0.0009765625")
    assert "lam=0.00390625, scale_lambda_by_n=False, dtype='float64', solver='auto')" in text
    again = eval(text, {"KRLSClassifier": KRLSClassifier, "CueKernel": CueKernel})
    assert again.get_params() == clf.get_params()
    assert repr(KRLSClassifier()) == "KRLSClassifier(cues=(), lam=0.0009765625, scale_lambda_by_n=True, " \
                                     "dtype='float32', solver='auto')"
    x, y, _ = _duplicated_problem()
    fitted = KRLSClassifier(CUES).fit({"emg": x}, y)
    assert repr(fitted) == repr(KRLSClassifier(CUES))  # learned attributes are not parameters
