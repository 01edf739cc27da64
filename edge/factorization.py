"""The error of a failed kernel-system factorization, shared by the solvers (:mod:`edge.krls`, :mod:`edge.low_rank`).

Its own module so that both solvers import it without importing each other.
"""

from __future__ import annotations

import numpy as np


class NotPositiveDefinite(np.linalg.LinAlgError):
    """The regularized kernel matrix could not be factorized (in the given precision)."""
