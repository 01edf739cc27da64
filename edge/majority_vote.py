"""Majority vote over the last k class predictions (Gigli et al. 2018, section V; Gijsberts et al. 2014).

The paper smooths the 10 ms prediction stream with a majority vote over a trailing window of k predictions,
k in :data:`PAPER_K` = {1, 3, 5, 11, 25, 50, 100, 150, 250}. It does not say how ties are broken; we break a tie
in favour of the tied class predicted most recently (a causal choice that keeps the output stable when the
window is split evenly and follows a new movement as soon as it is at least as frequent as the old one).

Online: :class:`MajorityVote` is O(1) per prediction (counts + a ring of the last k labels) plus an arg-max over
the tied classes. Offline twin: :func:`majority_vote_batch` gives the same output for a whole sequence.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

#: The majority-vote window lengths the paper evaluates (in predictions, one every 10 ms).
PAPER_K: tuple[int, ...] = (1, 3, 5, 11, 25, 50, 100, 150, 250)


@dataclass(frozen=True)
class MajorityVoteParams:
    """k: number of trailing predictions voted over (1 = no smoothing). Default 11 (110 ms at 10 ms steps),
    one of the paper's k below 50, where the paper reports halved MER at unchanged delay."""

    k: int = 11

    def __post_init__(self) -> None:
        if int(self.k) < 1:
            raise ValueError(f"majority vote k must be >= 1, got {self.k}")


class MajorityVote:
    """Streaming majority vote over the last ``k`` non-negative integer labels."""

    def __init__(self, params: MajorityVoteParams | None = None) -> None:
        self.params = params or MajorityVoteParams()
        self._window: deque[int] = deque()
        self._counts: dict[int, int] = {}
        self._last_seen: dict[int, int] = {}  # label -> index of its latest prediction in the window
        self._n = 0

    @property
    def k(self) -> int:
        return int(self.params.k)

    def reset(self) -> None:
        """Forget the history (e.g. after the EMG stream was interrupted)."""
        self._window.clear()
        self._counts.clear()
        self._last_seen.clear()

    def __len__(self) -> int:
        return len(self._window)

    def update(self, label: int) -> int:
        """Add one prediction, return the voted label over the last k (including this one)."""
        label = int(label)
        if label < 0:
            raise ValueError(f"labels must be non-negative, got {label}")
        self._window.append(label)
        self._counts[label] = self._counts.get(label, 0) + 1
        self._last_seen[label] = self._n
        self._n += 1
        if len(self._window) > self.k:
            old = self._window.popleft()
            c = self._counts[old] - 1
            if c:
                self._counts[old] = c
            else:
                del self._counts[old]
                del self._last_seen[old]
        best = max(self._counts.values())
        return max((lab for lab, c in self._counts.items() if c == best), key=self._last_seen.__getitem__)


def majority_vote_batch(labels: np.ndarray, k: int) -> np.ndarray:
    """Offline twin of :class:`MajorityVote`: voted label at every position of ``labels`` (N,) int, causal."""
    labels = np.asarray(labels)
    if labels.ndim != 1:
        raise ValueError(f"labels must be 1-D, got shape {labels.shape}")
    if len(labels) == 0:
        return labels.astype(np.int64)
    if labels.min() < 0:
        raise ValueError("labels must be non-negative")
    k = int(k)
    if k < 1:
        raise ValueError(f"k must be >= 1, got {k}")
    lab = labels.astype(np.int64)
    n_classes = int(lab.max()) + 1
    onehot = np.zeros((len(lab), n_classes), np.int64)
    onehot[np.arange(len(lab)), lab] = 1
    csum = np.cumsum(onehot, axis=0)
    prev = np.zeros_like(csum)
    prev[k:] = csum[:-k]
    counts = csum - prev  # counts over the trailing window of k (fewer at the start)
    # last index at which each class occurred, for the tie-break
    idx = np.where(onehot.astype(bool), np.arange(len(lab))[:, None], -1)
    last = np.maximum.accumulate(idx, axis=0)
    best = counts.max(axis=1, keepdims=True)
    score = np.where(counts == best, last, -1)
    return score.argmax(axis=1).astype(np.int64)
