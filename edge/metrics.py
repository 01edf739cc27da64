"""Evaluation metrics of the paper (V): accuracy, majority vote, Movement Error Rate, prediction delay,
normalized error over the rest/grasp phases, confusion matrices.

Sequences are per test sample in time order; ``segment`` (n,) ids mark contiguous stretches of recording
(the test data of one split is one repetition of every task: consecutive samples of different tasks are
seconds apart). Smoothing and sequence metrics never cross a segment boundary.

Exact definitions implemented (Gijsberts et al. 2014, from a secondary description; not verified against its text):
- majority vote of length k (:func:`majority_vote`): causal; the output at sample i is the most frequent
  prediction among samples max(i-k+1, segment start) .. i; ties go to the tied class predicted most recently
  (the online vote of :mod:`edge.majority_vote`, restarted per segment).
- Movement Error Rate (:func:`movement_error_rate`): per segment, collapse runs of equal labels into a
  movement sequence (true and predicted); MER = sum over segments of the Levenshtein distance (unit cost
  substitutions, deletions, insertions) / sum over segments of the true sequence length.
- prediction delay (:func:`prediction_delay`): for every true label change inside a segment (sample i with
  true[i] != true[i-1]), the time t[j] - t[i] of the first j >= i in the same true run with pred[j] == true[j];
  a change with no correct prediction before the next change (or the segment end) is "missed": counted,
  not averaged. Delay = mean over the non-missed changes, seconds.
- normalized error (:func:`normalized_error`): every grasp run (true label != rest) preceded in its segment by
  a rest run is one prehension; rest samples map linearly to [-1, 0), grasp samples to [0, 1); the error rate
  (pred != true) is pooled per bin over all prehensions.
"""

from __future__ import annotations

import numpy as np

from edge.majority_vote import majority_vote_batch

MAJORITY_VOTE_KS: tuple[int, ...] = (1, 3, 5, 11, 25, 50, 100, 150, 250)


def _check(true: np.ndarray, pred: np.ndarray, segment: np.ndarray | None = None):
    true, pred = np.asarray(true), np.asarray(pred)
    if true.shape != pred.shape or true.ndim != 1:
        raise ValueError(f"true and pred must be equal-length 1-D arrays, got {true.shape} and {pred.shape}")
    seg = np.zeros(len(true), np.int64) if segment is None else np.asarray(segment)
    if seg.shape != true.shape:
        raise ValueError(f"segment must have shape {true.shape}, got {seg.shape}")
    return true, pred, seg


def accuracy(true: np.ndarray, pred: np.ndarray) -> float:
    true, pred, _ = _check(true, pred)
    return float(np.mean(true == pred)) if len(true) else float("nan")


def segment_starts(segment: np.ndarray) -> np.ndarray:
    """Boolean (n,): True where a new segment begins (the first sample, and where the id changes)."""
    seg = np.asarray(segment)
    start = np.ones(len(seg), bool)
    start[1:] = seg[1:] != seg[:-1]
    return start


def contiguous_segments(t: np.ndarray, max_gap_s: float) -> np.ndarray:
    """Segment ids (n,) for sample times ``t``: a new segment wherever consecutive times differ by > max_gap_s."""
    t = np.asarray(t, np.float64)
    return np.concatenate([[0], np.cumsum(np.diff(t) > max_gap_s)]).astype(np.int64) if len(t) else np.zeros(0, int)


def majority_vote(pred: np.ndarray, k: int, segment: np.ndarray | None = None) -> np.ndarray:
    """Causal majority vote over the last ``k`` predictions of the same segment (definition in module doc).

    The vote itself is :func:`edge.majority_vote.majority_vote_batch` (the online vote's offline twin), restarted
    at every segment start.
    """
    pred, _, seg = _check(pred, pred, segment)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    if k == 1 or len(pred) == 0:
        return pred.copy()
    out = np.empty_like(pred)
    for s in _segment_slices(seg):
        out[s] = majority_vote_batch(pred[s], k)
    return out


def collapse(labels: np.ndarray) -> list:
    """Runs of equal consecutive labels collapsed into one: [0, 0, 3, 3, 0] -> [0, 3, 0]."""
    labels = np.asarray(labels)
    if len(labels) == 0:
        return []
    keep = np.ones(len(labels), bool)
    keep[1:] = labels[1:] != labels[:-1]
    return labels[keep].tolist()


def levenshtein(a: list, b: list) -> int:
    """Edit distance with unit-cost substitution, deletion and insertion."""
    prev = list(range(len(b) + 1))
    for i, ai in enumerate(a, 1):
        cur = [i] + [0] * len(b)
        for j, bj in enumerate(b, 1):
            cur[j] = min(prev[j] + 1, cur[j - 1] + 1, prev[j - 1] + (ai != bj))
        prev = cur
    return prev[-1]


def _segment_slices(seg: np.ndarray) -> list[slice]:
    starts = np.flatnonzero(segment_starts(seg))
    ends = np.append(starts[1:], len(seg))
    return [slice(int(a), int(b)) for a, b in zip(starts, ends, strict=True)]


def movement_error_rate(true: np.ndarray, pred: np.ndarray, segment: np.ndarray | None = None) -> float:
    """MER = sum of per-segment Levenshtein distances of collapsed sequences / sum of true sequence lengths."""
    true, pred, seg = _check(true, pred, segment)
    dist = length = 0
    for s in _segment_slices(seg) if len(seg) else []:
        t, p = collapse(true[s]), collapse(pred[s])
        dist += levenshtein(t, p)
        length += len(t)
    return dist / length if length else float("nan")


def prediction_delay(true: np.ndarray, pred: np.ndarray, t: np.ndarray,
                     segment: np.ndarray | None = None) -> dict:
    """Delay from each true label change to the first correct prediction: {"delay_s", "n_changes", "n_missed"}."""
    true, pred, seg = _check(true, pred, segment)
    t = np.asarray(t, np.float64)
    if t.shape != true.shape:
        raise ValueError(f"t must have shape {true.shape}, got {t.shape}")
    change = np.zeros(len(true), bool)
    change[1:] = (true[1:] != true[:-1]) & ~segment_starts(seg)[1:]
    run_start = segment_starts(seg) | change  # true runs inside segments
    run_id = np.cumsum(run_start) - 1
    correct = true == pred
    # first correct index per run
    n_runs = int(run_id[-1]) + 1 if len(run_id) else 0
    first_correct = np.full(n_runs, -1, np.int64)
    idx = np.flatnonzero(correct)[::-1]
    first_correct[run_id[idx]] = idx  # reversed assignment leaves the smallest index
    delays = []
    missed = 0
    for i in np.flatnonzero(change):
        j = first_correct[run_id[i]]
        if j < 0:
            missed += 1
        else:
            delays.append(t[j] - t[i])
    return {"delay_s": float(np.mean(delays)) if delays else float("nan"),
            "n_changes": int(change.sum()), "n_missed": missed}


def normalized_error(true: np.ndarray, pred: np.ndarray, segment: np.ndarray | None = None, rest_class: int = 0,
                     n_bins: int = 20) -> dict:
    """Error rate over normalized prehension time: {"centers" (2*n_bins,), "error" (2*n_bins,), "count"}.

    Bins cover rest [-1, 0) then grasp [0, 1); "error" is NaN in empty bins.
    """
    true, pred, seg = _check(true, pred, segment)
    errors = np.zeros(2 * n_bins)
    counts = np.zeros(2 * n_bins, np.int64)
    for s in _segment_slices(seg) if len(seg) else []:
        lab = true[s]
        wrong = (pred[s] != lab).astype(np.int64)
        starts = np.flatnonzero(np.r_[True, lab[1:] != lab[:-1]])
        ends = np.append(starts[1:], len(lab))
        for r in range(1, len(starts)):
            if lab[starts[r]] == rest_class or lab[starts[r - 1]] != rest_class:
                continue
            for a, b, offset in ((starts[r - 1], ends[r - 1], 0), (starts[r], ends[r], n_bins)):
                pos = (np.arange(b - a) / (b - a) * n_bins).astype(np.int64) + offset
                np.add.at(errors, pos, wrong[a:b])
                np.add.at(counts, pos, 1)
    edges = np.linspace(-1.0, 1.0, 2 * n_bins + 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        err = np.where(counts > 0, errors / np.maximum(counts, 1), np.nan)
    return {"centers": (edges[:-1] + edges[1:]) / 2, "error": err, "count": counts}


def confusion_matrix(true: np.ndarray, pred: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """Counts (n_classes, n_classes): rows true class, columns predicted class, in the order of ``classes``."""
    true, pred, _ = _check(true, pred)
    classes = np.asarray(classes)
    order = np.argsort(classes)
    sorted_classes = classes[order]
    keep = np.isin(true, classes) & np.isin(pred, classes)
    ti = order[np.searchsorted(sorted_classes, true[keep])]
    pi = order[np.searchsorted(sorted_classes, pred[keep])]
    out = np.zeros((len(classes), len(classes)), np.int64)
    np.add.at(out, (ti, pi), 1)
    return out


def row_normalize(cm: np.ndarray) -> np.ndarray:
    """Confusion counts -> per-true-class fractions (rows sum to 1; empty rows stay 0)."""
    cm = np.asarray(cm, np.float64)
    return cm / np.maximum(cm.sum(axis=1, keepdims=True), 1.0)
