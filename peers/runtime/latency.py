"""A fixed-memory latency histogram (:class:`LatencyHistogram`: percentiles without keeping every sample).
"""

from __future__ import annotations

import bisect
import itertools
import math


class LatencyHistogram:
    """Percentiles of a long-running latency series (seconds) in bounded memory.

    A fixed log-spaced histogram (1 us to 100 s, bins 1 % wide) plus the exact maximum: a day-long session
    (millions of values) keeps a few kB, where a list of floats grows ~32 bytes a value. ``percentile(q)``
    is the upper edge of the bin holding the q-th percentile (within 1 %), never above the maximum.
    """

    _EDGES = [1e-6 * 1.01**i for i in range(1853)]  # ratio 1.01 between edges, to ~100 s

    def __init__(self) -> None:
        self._counts = [0] * (len(self._EDGES) + 1)  # [0]: below 1 us (or negative), [-1]: above 100 s
        self.max = -math.inf
        self.n = 0

    def add(self, value_s: float) -> None:
        self._counts[bisect.bisect_right(self._EDGES, value_s)] += 1
        self.max = max(self.max, value_s)
        self.n += 1

    def percentile(self, q: float) -> float | None:
        if not self.n:
            return None
        i = bisect.bisect_left(list(itertools.accumulate(self._counts)), q / 100.0 * self.n)
        edge = self._EDGES[i] if i < len(self._EDGES) else self.max  # bin i: [EDGES[i-1], EDGES[i])
        return float(min(edge, self.max))
