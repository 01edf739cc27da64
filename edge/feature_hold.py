"""Holding the visual feature of the latest fixation until the next one (paper III-B).

"The CNN feature associated with a certain fixation is maintained for all the subsequent samples, until the
next fixation." Online: :class:`FeatureHold` keeps the latest accepted feature with the fixation id and time
it came from. Features arrive from a vision worker, possibly late and out of order: a feature of a
fixation older than (or the same as) the held one is rejected and counted, never applied. Before the first
fixation there is no feature (the predictor runs EMG-only). Optional ``max_age_s`` drops a feature older
than that (None = hold forever, as in the paper).

Offline twin: :func:`hold_indices` gives, for each query time, the index of the fixation whose feature is
held, vectorized; a test checks both agree. Times are seconds.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class HeldFeature:
    vector: np.ndarray  # (dim,) float32, read-only
    fixation_id: int
    t: float  # fixation time, seconds


class FeatureHold:
    """Latest fixation feature. ``update`` returns True when accepted; rejections are counted by reason."""

    def __init__(self, dim: int | None = None, max_age_s: float | None = None) -> None:
        if max_age_s is not None and not max_age_s > 0:
            raise ValueError(f"max_age_s must be positive or None, got {max_age_s}")
        self.dim = dim
        self.max_age_s = max_age_s
        self._held: HeldFeature | None = None
        self.accepted = 0
        self.rejected: dict[str, int] = {"stale": 0, "bad_vector": 0}

    def update(self, vector: np.ndarray, fixation_id: int, t: float) -> bool:
        """Hold ``vector`` (dim,) of fixation ``fixation_id`` at time ``t`` unless it is older than the held one."""
        v = np.asarray(vector, dtype=np.float32).reshape(-1)
        if (self.dim is not None and v.shape != (self.dim,)) or v.size == 0 or not np.all(np.isfinite(v)) \
                or not np.isfinite(t):
            self.rejected["bad_vector"] += 1
            return False
        if self._held is not None and t <= self._held.t:
            self.rejected["stale"] += 1
            return False
        if self.dim is None:
            self.dim = int(v.size)
        v = v.copy()
        v.setflags(write=False)
        self._held = HeldFeature(v, int(fixation_id), float(t))
        self.accepted += 1
        return True

    def get(self, now: float | None = None) -> HeldFeature | None:
        """The held feature (None before the first fixation, or when older than ``max_age_s`` at ``now``)."""
        held = self._held
        if held is None:
            return None
        if self.max_age_s is not None and now is not None and now - held.t > self.max_age_s:
            return None
        return held

    def reset(self) -> None:
        self._held = None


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
