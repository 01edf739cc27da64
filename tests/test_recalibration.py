"""Few-shot recalibration (edge.recalibration): the incremental KRLS update equals a from-scratch fit on the union
with the same ridge, the budget rule, bad input; the GraspModel update (ids, lineage, generations in the file)."""

from __future__ import annotations

import numpy as np
import pytest

from edge.datasets import SampleSet
from edge.kernels import CueKernel
from edge.krls import KRLSClassifier
from edge.recalibration import (
    IncrementalKRLS,
    ModelRecalibrator,
    RecalibrationError,
    RecalibrationParams,
    check_session,
    eviction_rows,
    first_repetitions,
)

CUES = [CueKernel("emg", "chi2", 0.5, 1.0)]
MULTI = [CueKernel("emg", "chi2", 0.5, 0.7), CueKernel("cnn", "rbf", 0.05, 0.3)]


def _rows(rng, n, shift=0.0, classes=(0, 1, 2, 3), d=8):
    y = rng.choice(np.asarray(classes), n)
    x = np.abs(rng.normal(size=(n, d)) + y[:, None] * 0.5 + shift).astype(np.float32)
    return {"emg": x}, y


def _union(*parts):
    return {k: np.concatenate([p[0][k] for p in parts]) for k in parts[0][0]}, np.concatenate([p[1] for p in parts])


@pytest.mark.parametrize("cues", [CUES, MULTI])
def test_block_update_equals_a_fit_on_the_union(cues):
    rng = np.random.default_rng(0)
    parts = [_rows(rng, 200), _rows(rng, 40, 0.3), _rows(rng, 25, 0.6, classes=(1, 2))]
    if len(cues) == 2:  # a held visual cue: a few distinct vectors repeated
        table = rng.normal(size=(6, 5))
        for x, _ in parts:
            x["cnn"] = table[rng.integers(0, 6, len(x["emg"]))]
    inc = IncrementalKRLS(cues, 2.0**-6, True, "float64").fit(*parts[0])
    r = inc.ridge_
    assert r == pytest.approx(2.0**-6 * 200)
    for p in parts[1:]:
        inc.partial_fit(*p)
        assert not inc.last_update_["refactorized"]
    X, y = _union(*parts)
    ref = KRLSClassifier(cues, r, scale_lambda_by_n=False, dtype="float64", solver="cholesky").fit(X, y)
    np.testing.assert_allclose(inc.dual_coef_, ref.dual_coef_, rtol=0, atol=1e-9)
    assert inc.last_update_["missing_classes"] == [0, 3] and inc.last_update_["generation"] == 2
    np.testing.assert_array_equal(inc.generation_, np.repeat([0, 1, 2], [200, 40, 25]))
    # the exported classifier describes its own solution: same params refit = same coefficients
    clf = inc.to_classifier()
    assert clf.ridge(len(y)) == pytest.approx(r) and clf.lam == pytest.approx(r / len(y))
    again = KRLSClassifier(clf.cues, clf.lam, clf.scale_lambda_by_n, "float64", solver="cholesky").fit(X, y)
    np.testing.assert_allclose(again.dual_coef_, inc.dual_coef_, atol=1e-9)
    np.testing.assert_array_equal(inc.predict(X), ref.predict(X))


def test_float32_update_matches_float64():
    rng = np.random.default_rng(1)
    a, b = _rows(rng, 300), _rows(rng, 60, 0.4)
    f32 = IncrementalKRLS(CUES, 2.0**-8).fit(*a).partial_fit(*b)
    f64 = IncrementalKRLS(CUES, 2.0**-8, dtype="float64").fit(*a).partial_fit(*b)
    assert f32.dtype_ == "float32" and f32.dual_coef_.dtype == np.float32
    np.testing.assert_allclose(f32.dual_coef_, f64.dual_coef_, rtol=0, atol=2e-3 * np.abs(f64.dual_coef_).max())
    X, _ = _union(a, b)
    assert np.mean(f32.predict(X) == f64.predict(X)) > 0.99


def test_state_from_a_classifier_recovers_labels_and_refuses_a_broken_one():
    rng = np.random.default_rng(2)
    X, y = _rows(rng, 150, classes=(0, 2, 5))
    clf = KRLSClassifier(CUES, 2.0**-7).fit(X, y)
    inc = IncrementalKRLS.from_classifier(clf)
    np.testing.assert_array_equal(inc.y_fit_, y)
    np.testing.assert_allclose(inc.dual_coef_, clf.dual_coef_, atol=1e-3 * np.abs(clf.dual_coef_).max())
    clf.dual_coef_ = clf.dual_coef_ * 3.0  # no longer the solution of its own system
    with pytest.raises(RecalibrationError, match="cannot recover the training labels"):
        IncrementalKRLS.from_classifier(clf)


def test_eviction_rule_oldest_generation_first_evenly_spaced():
    gen = np.repeat([0, 1, 2], [10, 4, 3])
    np.testing.assert_array_equal(eviction_rows(gen, 5), [1, 3, 5, 7, 9])  # every other of generation 0
    np.testing.assert_array_equal(eviction_rows(gen, 12), [*range(10), 11, 13])  # then generation 1, evenly
    assert len(eviction_rows(gen, 0)) == 0
    with pytest.raises(RecalibrationError):
        eviction_rows(gen, 18)


def test_budget_drops_old_rows_by_the_rule_and_equals_a_fit_on_the_kept_rows():
    rng = np.random.default_rng(3)
    # class-sorted old rows (as a protocol records them): even thinning keeps every class's share
    old = _rows(rng, 200)
    order = np.argsort(old[1], kind="stable")
    old = ({"emg": old[0]["emg"][order]}, old[1][order])
    new = _rows(rng, 50, 0.5)
    inc = IncrementalKRLS(CUES, 2.0**-6, dtype="float64", budget=220).fit(*old)
    inc.partial_fit(*new)
    rep = inc.last_update_
    assert rep["dropped"] == 30 and rep["dropped_by_generation"] == {0: 30} and rep["refactorized"]
    assert rep["n_rows"] == 220 == len(inc.y_fit_)
    drop = eviction_rows(np.zeros(200, np.int64), 30)
    keep = np.setdiff1d(np.arange(200), drop)
    for c in range(4):  # each class loses about its share
        assert abs(np.sum(old[1][drop] == c) - 30 * np.mean(old[1] == c)) <= 1.5
    X = {"emg": np.concatenate([old[0]["emg"][keep], new[0]["emg"]])}
    ref = KRLSClassifier(CUES, inc.ridge_, False, "float64", "cholesky").fit(X, np.concatenate([old[1][keep], new[1]]))
    np.testing.assert_allclose(inc.dual_coef_, ref.dual_coef_, atol=1e-9)
    with pytest.raises(RecalibrationError, match="exceed the budget"):
        inc.partial_fit(*_rows(rng, 221))


def test_bad_input_unknown_class_feature_size_reps():
    rng = np.random.default_rng(4)
    inc = IncrementalKRLS(CUES, 2.0**-6).fit(*_rows(rng, 80, classes=(0, 1)))
    with pytest.raises(RecalibrationError, match=r"classes \[7\] are not among the model's classes"):
        inc.partial_fit({"emg": np.ones((3, 8), np.float32)}, np.array([0, 7, 1]))
    with pytest.raises(RecalibrationError, match="new rows have 6 features"):
        inc.partial_fit({"emg": np.ones((3, 6), np.float32)}, np.array([0, 1, 1]))
    with pytest.raises(RecalibrationError, match="cue 'emg' missing"):
        inc.partial_fit({"cnn": np.ones((3, 8), np.float32)}, np.array([0, 1, 1]))
    with pytest.raises(RecalibrationError, match="reps must be >= 1"):
        RecalibrationParams(reps=0)


def _samples(rng, reps=(1, 2, 3), per=30, visual_dim=16, shift=0.0):
    """A SampleSet of 3 classes (0, 2, 4) x ``reps``, 8-d EMG in volts-like scale, a held visual feature."""
    grasp, rep = [], []
    for r in reps:
        for c in (0, 2, 4):
            grasp += [c] * per
            rep += [r] * per
    grasp, rep = np.array(grasp), np.array(rep)
    n = len(grasp)
    emg = (np.abs(rng.normal(size=(n, 8)) + grasp[:, None] + shift) * 1e-3).astype(np.float32)
    table = rng.normal(size=(5, visual_dim)).astype(np.float32)
    vidx = rng.integers(-1, 5, n)  # some rows before a fixation (-1)
    t = np.arange(n) * 0.01
    return SampleSet(t=t, tick=np.arange(n), emg=emg, grasp=grasp, repetition=rep, segment=rep, visual_index=vidx,
                     visual_table=table)


def test_model_recalibration_ids_lineage_and_generations_round_trip(tmp_path):
    from peers.runtime.model_files import load_model, save_model
    from tests.test_model_io import _model

    model, _, _ = _model()
    parent = save_model(model, tmp_path / "a.npz")
    first, rest = first_repetitions(_samples(np.random.default_rng(5), shift=0.5), 1)
    assert set(first.repetition) == {1} and set(rest.repetition) == {2, 3}
    with pytest.raises(RecalibrationError, match="fewer than the 4"):
        first_repetitions(first, 4)
    loaded = load_model(parent)
    new, report = ModelRecalibrator(loaded, budget=100).update(first)
    main, fb = report["classifiers"]["main"], report["classifiers"]["fallback"]
    n_vis = int(first.has_visual.sum())
    assert fb["added"] == 90 and main["added"] == n_vis  # the visual main learns only rows with a feature
    assert fb["dropped"] == 60 + 90 - 100 and main["dropped"] == max(0, 60 + n_vis - 100)
    path = save_model(new, tmp_path / "b.npz")
    b = load_model(path)
    assert b.info["parent_model_id"] == loaded.info["model_id"] != b.info["model_id"]
    assert b.info["lineage"] == [loaded.info["model_id"]] and b.info["n_train"] == 100
    assert b.info["recalibration"]["generations"]["fallback"] == [10, 90]
    # a second update reads the generations from the file: the original rows go first, then generation 1's
    second, _ = first_repetitions(_samples(np.random.default_rng(6), shift=0.8), 1)
    c, rep2 = ModelRecalibrator(b, budget=100).update(second)
    assert rep2["classifiers"]["fallback"]["dropped_by_generation"] == {0: 10, 1: 80}
    save_model(c, tmp_path / "c.npz")
    assert c.info["lineage"] == [loaded.info["model_id"], b.info["model_id"]]
    assert [h["parent_model_id"] for h in c.info["recalibration"]["history"]] == c.info["lineage"]
    # the scores of the recalibrated model come from its stored rows (same through the file)
    raw = {"emg": rest.emg[:20]}
    np.testing.assert_allclose(load_model(tmp_path / "c.npz").fallback.decision_function(c.scale(raw)),
                               c.fallback.decision_function(c.scale(raw)), rtol=1e-4, atol=1e-4)


def test_session_checks():
    from tests.test_model_io import _model

    model, _, _ = _model()
    model.feature_settings = {"n_channels": 2, "emg_fs": 2000.0}
    assert check_session(model, 2, 2000.0) is None
    assert "3 EMG channels" in check_session(model, 3, 2000.0)
    assert "1926 Hz" in check_session(model, 2, 1926.0)
    bad = _samples(np.random.default_rng(7))
    bad.emg = bad.emg[:, :6]
    with pytest.raises(RecalibrationError, match="have 6 values, the model's 8"):
        ModelRecalibrator(model).update(bad)
