"""The protocol's shared chi2 matrices (fit and test-set prediction) give the unshared computation's results.

EMG and EMG+CNN are fitted on one chi2 matrix (EMG+CNN's rows are a subset) and predicted from one chi2 block
per test block; here every shared result is compared with the independent path on a small synthetic subject
(visual cue: the constructed one-hot stand-in of tests/test_evaluation.py, only to exercise the multi-cue path).
"""

import numpy as np
import pytest
import torch

from edge.datasets import recording_samples
from edge.evaluation import TrainParams, _scaled_cues, fit_classifiers, predict_all
from edge.kernels import chi2_distance, index_runs, principal_submatrix
from edge.krls import KRLSClassifier
from edge.model_selection import GridSpec
from sim_sources.synthetic import generate_subject
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)

PARAMS = TrainParams(grid=GridSpec(lams=(2.0**-10, 2.0**-6), gammas=((2.0**-12, 2.0**-10), (2.0**-17,)),
                                   weights=(0.0, 0.5, 1.0)))


@pytest.fixture(scope="module")
def fitted():
    rec = generate_subject("S019", seed=5, tasks=[0, 10, 22], repetitions=3)
    fx = rec.truth.fixations
    times = fx[:, 0] + 0.25
    keep = np.r_[True, np.diff(times) > 0]
    feats = np.eye(20, dtype=np.float32)[fx[keep, 2].astype(int)] * 3.0
    samples = recording_samples(rec, relabel=False, fixation_times=times[keep], fixation_features=feats)
    train_all = samples.repetitions([1, 2])
    train, hyper = train_all.every(10), train_all.every(40)
    fit = fit_classifiers(train, hyper, PARAMS)
    return samples, train, fit


def test_chi2_submatrix_equals_its_own_computation(fitted):
    _, train, _ = fitted
    x = train.emg * np.float32(1e4)
    rows = np.flatnonzero(train.has_visual)
    full = chi2_distance(x, x)
    idx = torch.as_tensor(rows)
    assert torch.equal(full[idx][:, idx], chi2_distance(x[rows], x[rows]))


@pytest.mark.parametrize("rows", [
    np.arange(7, 200),  # one range: the protocol's case (all rows but those before the first fixation)
    np.r_[0:5, 9:60, 61:62, 100:200],  # a few runs, one of a single row
    np.arange(0, 200, 3),  # many short runs: the index_select fallback
    np.arange(200),
    np.zeros(0, np.int64),
])
def test_principal_submatrix_is_the_gathered_submatrix(rows):
    d = torch.rand(200, 200, generator=torch.Generator().manual_seed(1))
    idx = torch.as_tensor(rows, dtype=torch.int64)
    before = d.clone()
    sub = principal_submatrix(d, rows)
    assert sub.is_contiguous() and torch.equal(sub, d[idx][:, idx])
    sub.fill_(-1.0)  # a copy: the source is untouched
    assert torch.equal(d, before)


@pytest.mark.parametrize("rows", [np.array([3, 2]), np.array([1, 1]), np.zeros((2, 2), np.int64)])
def test_principal_submatrix_rejects_unsorted_or_repeated_rows(rows):
    with pytest.raises(ValueError, match="sorted 1-D"):
        principal_submatrix(torch.zeros(5, 5), rows)
    with pytest.raises(ValueError, match="sorted 1-D"):
        index_runs(rows)


def test_index_runs_are_the_maximal_ranges_of_consecutive_indices():
    assert index_runs(np.arange(3, 7)) == [(3, 7)]
    assert index_runs(np.r_[0:5, 9:60, 61:62]) == [(0, 5), (9, 60), (61, 62)]
    assert index_runs(np.array([4])) == [(4, 5)]
    assert index_runs(np.zeros(0, np.int64)) == []


def test_shared_fits_equal_independent_fits(fitted):
    _, train, fit = fitted
    assert fit.emg_cnn is not None and fit.choices["EMG+CNN"].weights[0] > 0, "the test needs a multi-cue choice"
    grid = PARAMS.grid
    kw = {"scale_lambda_by_n": grid.scale_lambda_by_n, "dtype": grid.dtype}
    emg = KRLSClassifier(fit.choices["EMG"].cue_kernels(grid), fit.choices["EMG"].lam, **kw)
    emg.fit(_scaled_cues(train, fit.scales, False), train.grasp)
    assert np.array_equal(emg.dual_coef_, fit.emg.dual_coef_)
    train_v = train.take(np.flatnonzero(train.has_visual))
    mc = KRLSClassifier(fit.choices["EMG+CNN"].cue_kernels(grid), fit.choices["EMG+CNN"].lam, **kw)
    mc.fit(_scaled_cues(train_v, fit.scales, True), train_v.grasp)
    assert np.array_equal(mc.dual_coef_, fit.emg_cnn.dual_coef_)


def test_shared_prediction_equals_independent_prediction(fitted, monkeypatch):
    samples, _, fit = fitted
    import edge.krls

    monkeypatch.setattr(edge.krls, "_PREDICT_BLOCK", 1000)  # several blocks, visual rows split across them
    test = samples.repetitions([1])  # starts before the first fixation: rows without a visual feature
    assert len(test) > 2000 and 0 < test.has_visual.sum() < len(test)
    shared = predict_all(fit, test)
    assert np.array_equal(shared["EMG"], fit.emg.predict(_scaled_cues(test, fit.scales, False)))
    vis = np.flatnonzero(test.has_visual)
    xv = _scaled_cues(test.take(vis), fit.scales, True)
    assert np.array_equal(shared["EMG+CNN"][vis], fit.emg_cnn.predict(xv))
    assert np.array_equal(shared["CNN"][vis], fit.cnn.predict(xv))
    novis = np.flatnonzero(~test.has_visual)
    assert np.array_equal(shared["EMG+CNN"][novis], shared["EMG"][novis])


def test_shared_fit_and_prediction_with_visual_gaps_inside_the_training_rows(fitted, monkeypatch):
    """Training rows without a visual feature in the middle too (lost gaze), so EMG+CNN's rows are no range of
    EMG's: the fit's sub-matrix and the prediction's columns are gathered, and still equal the unshared paths."""
    from dataclasses import replace

    import edge.krls

    samples, _, _ = fitted
    gap = np.flatnonzero(samples.repetition == 2)[400:900]
    samples = replace(samples, visual_index=samples.visual_index.copy())
    samples.visual_index[gap] = -1
    train_all = samples.repetitions([1, 2])
    train, hyper = train_all.every(10), train_all.every(40)
    fit = fit_classifiers(train, hyper, PARAMS)
    assert fit.choices["EMG+CNN"].weights[0] > 0, "the test needs a multi-cue choice"
    vr = fit.visual_rows
    assert vr[-1] - vr[0] + 1 > len(vr) and vr[0] > 0, "visual rows must have a gap inside"
    grid = PARAMS.grid
    train_v = train.take(vr)
    mc = KRLSClassifier(fit.choices["EMG+CNN"].cue_kernels(grid), fit.choices["EMG+CNN"].lam,
                        scale_lambda_by_n=grid.scale_lambda_by_n, dtype=grid.dtype)
    mc.fit(_scaled_cues(train_v, fit.scales, True), train_v.grasp)
    assert np.array_equal(mc.dual_coef_, fit.emg_cnn.dual_coef_)
    monkeypatch.setattr(edge.krls, "_PREDICT_BLOCK", 1000)
    test = samples.repetitions([1])
    shared = predict_all(fit, test)
    vis = np.flatnonzero(test.has_visual)
    assert np.array_equal(shared["EMG+CNN"][vis], fit.emg_cnn.predict(_scaled_cues(test.take(vis), fit.scales, True)))
