"""Holding the visual feature of the latest fixation until the next one (paper III-B), offline.

"The CNN feature associated with a certain fixation is maintained for all the subsequent samples, until the
next fixation." :func:`hold_indices` gives, for each query time, the index of the fixation whose feature is
held, vectorized (the training sets of :mod:`edge.datasets`). Before the first fixation there is no feature.
Optional ``max_age_s`` drops a feature older than that (None = hold forever, as in the paper). Times are
seconds. (Online, :meth:`edge.online_predictor.OnlinePredictor.set_visual` holds the latest one.)
"""

from __future__ import annotations

import numpy as np


def hold_indices(fixation_times: np.ndarray, query_times: np.ndarray, max_age_s: float | None = None) -> np.ndarray:
    """(Q,) int64: index into ``fixation_times`` (increasing, seconds) of the feature held at each query time,
    -1 before the first fixation (or past ``max_age_s``). A fixation at exactly t is held at t."""
    fix = np.asarray(fixation_times, dtype=np.float64)
    q = np.asarray(query_times, dtype=np.float64)
    if fix.ndim != 1 or np.any(np.diff(fix) <= 0):
        raise ValueError("fixation_times must be 1-D and strictly increasing")
    idx = np.searchsorted(fix, q, side="right") - 1
    if max_age_s is not None and len(fix):
        idx = np.where((idx >= 0) & (q - fix[np.maximum(idx, 0)] > max_age_s), -1, idx)
    return idx.astype(np.int64)
