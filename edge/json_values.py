"""Plain JSON values from results: strict JSON has no NaN or infinity, and no numpy scalars.

- :func:`json_safe`: NaN / infinity -> ``None`` (recursively through dicts, lists and tuples), numpy scalars ->
  Python numbers, tuples -> lists;
- :func:`percentile_or_none`: a percentile of a possibly empty sample (``None`` when empty).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def json_safe(value: Any) -> Any:
    """``value`` with every non-finite float replaced by ``None`` and numpy scalars made Python numbers."""
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.generic):
        value = value.item()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def percentile_or_none(values: Sequence[float] | np.ndarray, q: float) -> float | None:
    """The ``q``-th percentile (0-100) of ``values``, ``None`` when there are none."""
    return float(np.percentile(values, q)) if len(values) else None
