"""The bounded per-tick EMG term (edge.reduced_set): its basis rule, its fit to the full model, the model file
and the online predictor with it."""

import numpy as np
import pytest

from edge.kernels import CueKernel
from edge.krls import KRLSClassifier
from edge.model_io import GraspModel, ModelError, load_model_bytes, model_bytes
from edge.online_predictor import OnlinePredictor
from edge.reduced_set import TickBudgetParams, basis_rows, reduce_emg_term, tick_terms
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)


def _emg(rng, y, n_dims=12):
    centres = rng.uniform(0.2, 1.0, size=(int(y.max()) + 1, n_dims))
    return np.abs(centres[y] * rng.lognormal(0.0, 0.25, size=(len(y), n_dims))).astype(np.float32)


def _fitted(n=900, seed=0):
    rng = np.random.default_rng(seed)
    y = np.repeat(np.arange(5), n // 5)
    x = _emg(rng, y)
    clf = KRLSClassifier([CueKernel("emg", "chi2", 2.0, 1.0)], lam=2.0**-10)
    clf.fit({"emg": x}, y)
    test_y = np.repeat(np.arange(5), 60)
    return clf, (_emg_like(np.random.default_rng(seed + 100), x, y, test_y), test_y)


def _emg_like(rng, x, y, test_y):
    """Held-out rows near the training rows of their class (a new repetition of the same movements)."""
    out = []
    for c in test_y:
        row = x[rng.choice(np.flatnonzero(y == c))]
        out.append(row * rng.lognormal(0.0, 0.1, size=row.shape))
    return np.asarray(out, np.float32)


def test_basis_rows_share_the_budget_by_class_evenly_spaced():
    y = np.r_[np.zeros(700, int), np.ones(200, int), np.full(100, 2)]
    rows = basis_rows(y, 100)
    assert len(rows) <= 100 and np.all(np.diff(rows) > 0)
    counts = np.bincount(y[rows], minlength=3)
    assert counts.tolist() == [70, 20, 10]
    zero = rows[y[rows] == 0]
    assert zero[0] == 0 and zero[-1] == 699 and np.ptp(np.diff(zero)) <= 1  # first to last, evenly
    assert basis_rows(np.r_[np.zeros(50, int), 1, 2, 3], 3).size == 3  # more classes than rounding allows
    assert np.array_equal(basis_rows(y, 5000), np.arange(len(y)))


def test_the_reduced_term_predicts_what_the_full_model_predicts():
    clf, (x_test, y_test) = _fitted()
    term = reduce_emg_term(clf, TickBudgetParams(120))
    assert term is not None and len(term.basis) <= 120 and term.source_rows == 900
    assert 0 <= term.fit_rel_rmse < 0.1
    full = clf.decision_function({"emg": x_test})
    reduced = np.exp(-term.gamma * _chi2(x_test, term.basis)) @ term.coef.astype(np.float64)
    agree = np.mean(np.argmax(full, 1) == np.argmax(reduced, 1))
    assert agree >= 0.97, agree
    assert np.mean(clf.classes_[np.argmax(reduced, 1)] == y_test) >= np.mean(
        clf.classes_[np.argmax(full, 1)] == y_test) - 0.03


def _chi2(x, z):
    x, z = x.astype(np.float64)[:, None, :], z.astype(np.float64)[None]
    s = x + z
    return np.where(s > 0, (x - z) ** 2 / np.where(s > 0, s, 1), 0).sum(-1)


def test_no_reduction_when_not_needed():
    clf, _ = _fitted(n=100)
    assert reduce_emg_term(clf, TickBudgetParams(200)) is None
    assert reduce_emg_term(clf, TickBudgetParams(None)) is None
    rbf = KRLSClassifier([CueKernel("cnn", "rbf", 0.1, 1.0)]).fit({"cnn": np.eye(10)}, np.arange(10) % 2)
    assert reduce_emg_term(rbf, TickBudgetParams(2)) is None
    with pytest.raises(ValueError, match="rows must be >= 1"):
        TickBudgetParams(0)


def _model(clf):
    return GraspModel(clf, clf, clf.classes_, [f"g{c}" for c in clf.classes_], {"emg": 12}, {"emg": 1.0}, {},
                      None, {"subject": "S1"})


def test_model_file_keeps_the_tick_terms_and_the_predictor_runs_on_them():
    clf, (x_test, _) = _fitted()
    full = _model(clf)
    reduced = _model(clf)
    reduced.tick_terms = tick_terms({"main": clf, "fallback": clf}, TickBudgetParams(150))
    loaded = load_model_bytes(model_bytes(reduced))
    assert loaded.info["model_id"] != load_model_bytes(model_bytes(full)).info["model_id"]
    for name in ("main", "fallback"):
        np.testing.assert_array_equal(loaded.tick_terms[name].coef, reduced.tick_terms[name].coef)
    p_full, p_red = OnlinePredictor(full), OnlinePredictor(loaded)
    assert p_full.tick_rows == {"main": 900, "fallback": 900}
    assert p_red.tick_rows == {"main": len(reduced.tick_terms["main"].basis)} | {
        "fallback": len(reduced.tick_terms["fallback"].basis)}
    ids_full, _ = p_full.predict_many(x_test)
    ids_red, scores = p_red.predict_many(x_test)
    assert np.mean(ids_full == ids_red) >= 0.97
    one = np.array([p_red.predict(x)[1] for x in x_test])
    np.testing.assert_array_equal(one, scores)  # the batched path equals tick by tick


def test_a_broken_tick_term_is_refused_by_name():
    clf, _ = _fitted(n=300)
    model = _model(clf)
    model.tick_terms = tick_terms({"fallback": clf}, TickBudgetParams(50))
    term = model.tick_terms["fallback"]
    model.tick_terms = {"fallback": type(term)(term.basis[:, :5], term.coef, term.gamma, term.weight,
                                               term.source_rows, term.fit_rel_rmse)}
    with pytest.raises(ModelError, match="fallback/tick has basis"):
        model_bytes(model)
    with pytest.raises(ValueError, match="finite"):
        type(term)(term.basis, term.coef * np.nan, term.gamma, term.weight, term.source_rows, 0.0)


def test_a_recalibrated_model_gets_tick_terms_of_its_own_solution():
    from edge.datasets import SampleSet
    from edge.recalibration import ModelRecalibrator

    clf, (x_new, y_new) = _fitted(n=600)
    model = _model(clf)
    model.tick_terms = tick_terms({"main": clf, "fallback": clf}, TickBudgetParams(100))
    model.info["tick_budget"] = {"rows": 100}
    n = len(y_new)
    new = SampleSet(np.arange(n) * 0.1, np.arange(n), x_new, y_new, np.ones(n, np.int64), np.zeros(n, np.int64),
                    -np.ones(n, np.int64), np.zeros((0, 4), np.float32))
    updated, report = ModelRecalibrator(model).update(new)
    assert updated.main.dual_coef_.shape[0] == 600 + n
    assert set(updated.tick_terms) == {"main", "fallback"} and updated.info["tick_budget"]["rows"] == 100
    assert updated.tick_terms["fallback"].source_rows == 600 + n and "tick_terms_s" in report
    # the terms approximate the updated solution, not the parent's
    full = updated.fallback.decision_function({"emg": x_new})
    term = updated.tick_terms["fallback"]
    approx = np.exp(-term.gamma * _chi2(x_new, term.basis)) @ term.coef.astype(np.float64)
    assert np.mean(np.argmax(full, 1) == np.argmax(approx, 1)) >= 0.97
