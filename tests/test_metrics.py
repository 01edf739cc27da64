"""Every metric on hand-made sequences."""

import numpy as np
import pytest

from edge.metrics import (
    accuracy,
    collapse,
    confusion_matrix,
    contiguous_segments,
    levenshtein,
    majority_vote,
    movement_error_rate,
    normalized_error,
    prediction_delay,
    row_normalize,
)


def test_accuracy_and_confusion():
    true = np.array([0, 0, 1, 1, 2, 2])
    pred = np.array([0, 1, 1, 1, 0, 2])
    assert accuracy(true, pred) == pytest.approx(4 / 6)
    cm = confusion_matrix(true, pred, np.array([0, 1, 2]))
    assert cm.tolist() == [[1, 1, 0], [0, 2, 0], [1, 0, 1]]
    cm_rev = confusion_matrix(true, pred, np.array([2, 1, 0]))
    assert cm_rev.tolist() == [[1, 0, 1], [0, 2, 0], [0, 1, 1]]
    np.testing.assert_allclose(row_normalize(cm), [[0.5, 0.5, 0], [0, 1, 0], [0.5, 0, 0.5]])
    with pytest.raises(ValueError):
        accuracy(true, pred[:-1])


def test_majority_vote_causal_ties_and_segments():
    pred = np.array([1, 2, 2, 1, 1, 3, 3, 3])
    # k=3 windows: [1] [1,2] [1,2,2] [2,2,1] [2,1,1] [1,1,3] [1,3,3] [3,3,3]
    assert majority_vote(pred, 3).tolist() == [1, 2, 2, 2, 1, 1, 3, 3]
    assert majority_vote(pred, 1).tolist() == pred.tolist()
    # a segment boundary resets the window: sample 4 only sees itself and sample 5
    seg = np.array([0, 0, 0, 0, 1, 1, 1, 1])
    assert majority_vote(pred, 3, seg).tolist() == [1, 2, 2, 2, 1, 3, 3, 3]
    # causality: changing the future never changes the past
    future = pred.copy()
    future[6:] = 9
    assert majority_vote(future, 3)[:6].tolist() == majority_vote(pred, 3)[:6].tolist()
    with pytest.raises(ValueError):
        majority_vote(pred, 0)


def test_collapse_levenshtein_and_mer():
    assert collapse(np.array([0, 0, 3, 3, 0])) == [0, 3, 0]
    assert levenshtein([0, 3, 0], [0, 3, 0]) == 0
    assert levenshtein([0, 3, 0], [0, 4, 0]) == 1  # substitution
    assert levenshtein([0, 3, 0], [0, 3, 5, 3, 0]) == 2  # two insertions
    assert levenshtein([0, 3, 0], [0]) == 2  # two deletions
    true = np.array([0, 0, 3, 3, 3, 0, 0, 0, 5, 5, 0])
    pred = np.array([0, 0, 0, 3, 3, 0, 0, 0, 5, 5, 0])  # only a delay: MER 0
    seg = np.array([0] * 8 + [1] * 3)
    assert movement_error_rate(true, pred, seg) == 0.0
    pred2 = pred.copy()
    pred2[4] = 7  # a spurious movement at the end of the grasp
    # segment 0 true [0,3,0], pred [0,3,7,0] -> 1 ; segment 1 true [5,0] -> 0; lengths 3 + 2
    assert movement_error_rate(true, pred2, seg) == pytest.approx(1 / 5)
    # without segments the two true 0-runs across the boundary merge: true [0,3,0,5,0]
    assert movement_error_rate(true, pred2) == pytest.approx(1 / 5)


def test_prediction_delay():
    t = np.arange(12) * 0.01
    true = np.array([0, 0, 0, 4, 4, 4, 4, 0, 0, 0, 2, 2])
    pred = np.array([0, 0, 0, 0, 0, 4, 4, 4, 0, 0, 0, 0])
    d = prediction_delay(true, pred, t)
    # change at 3 (0->4): first correct at 5 -> 0.02; change at 7 (4->0): first correct at 8 -> 0.01;
    # change at 10 (0->2): never correct -> missed
    assert d["n_changes"] == 3 and d["n_missed"] == 1
    assert d["delay_s"] == pytest.approx(0.015)
    # a segment boundary is not a label change
    seg = np.array([0] * 7 + [1] * 5)
    d2 = prediction_delay(true, pred, t, seg)
    assert d2["n_changes"] == 2 and d2["n_missed"] == 1 and d2["delay_s"] == pytest.approx(0.02)
    # an immediately correct change has delay 0
    assert prediction_delay(true, true, t)["delay_s"] == 0.0


def test_normalized_error_bins():
    # one prehension: 4 rest samples, then 4 grasp samples (2 bins per phase)
    true = np.array([0, 0, 0, 0, 3, 3, 3, 3])
    pred = np.array([0, 0, 0, 3, 0, 0, 3, 3])
    out = normalized_error(true, pred, n_bins=2)
    np.testing.assert_allclose(out["centers"], [-0.75, -0.25, 0.25, 0.75])
    np.testing.assert_allclose(out["error"], [0.0, 0.5, 1.0, 0.0])
    assert out["count"].tolist() == [2, 2, 2, 2]
    # a grasp not preceded by rest in its segment is not a prehension
    out2 = normalized_error(np.array([3, 3, 0, 0]), np.array([0, 0, 0, 0]), n_bins=2)
    assert out2["count"].sum() == 0 and np.all(np.isnan(out2["error"]))


def test_contiguous_segments():
    t = np.array([0.0, 0.01, 0.02, 5.0, 5.01, 9.0])
    assert contiguous_segments(t, 0.015).tolist() == [0, 0, 0, 1, 1, 2]
