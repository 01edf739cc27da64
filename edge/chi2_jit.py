"""Compiled (numba) chi-square distance matrix: the CPU path of :func:`edge.kernels.chi2_distance`.

``D[i, j] = sum_k (x_ik - y_jk)^2 / (x_ik + y_jk)``, a term with ``x_ik + y_jk = 0`` counting 0.

Why compiled: the torch formulation makes, per feature dimension, three passes over an (rows, m) block that
lives in main memory (memory-bound: ~1 useful flop per 12 bytes moved). Here the loop over the d dimensions is
innermost per output tile, so each output tile (``_TILE`` columns of one row, in L1) and the matching tile of
``y^T`` (d x ``_TILE``, in L2) are reused across the whole sum: the work is bound by the one division per term
(vectorized over the columns, AVX2 on this machine). Rows are split across threads (``numba.prange`` over row
blocks; :func:`edge.kernels.chi2_distance` uses torch's thread count).

Accumulation is in the inputs' precision, term by term in dimension order (float32 in float32 as the torch path;
the two differ by float32 rounding only: the torch path uses the algebraically equal ``x + y - 4 / (1/x + 1/y)``).
Compiled once per dtype and cached on disk (``cache=True``, numba's cache beside this module or in the user's
cache directory), so only the very first call in an installation pays the ~1-2 s compilation.
"""

from __future__ import annotations

import threading

import numba
import numpy as np

# numba's default "workqueue" threading layer must not launch parallel kernels from two threads at once (e.g.
# two evaluation jobs in one multi-threaded worker process): calls are serialized per process.
_LAUNCH = threading.Lock()

_TILE = 256  # output columns per tile: 1 KB (float32) of accumulators, y^T tile d x 256 (48 KB at d = 48)
_ROWS = 16  # rows per parallel task (amortizes the y^T tile loads from L2)


@numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")
def _chi2_rows(x: np.ndarray, y_t: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    # error_model="numpy": no ZeroDivisionError branch in the inner loop (it blocked vectorization); s == 0 is
    # handled by the select, which vectorizes (the masked lanes' 0/0 is discarded)
    n, d = x.shape
    m = y_t.shape[1]
    zero = out.dtype.type(0.0)
    for b in numba.prange((n + _ROWS - 1) // _ROWS):
        r0 = b * _ROWS
        r1 = min(r0 + _ROWS, n)
        for c0 in range(0, m, _TILE):
            c1 = min(c0 + _TILE, m)
            w = c1 - c0
            for i in range(r0, r1):
                row = out[i, c0:c1]
                row[:] = zero
                for k in range(d):
                    xv = x[i, k]
                    yk = y_t[k, c0:c1]
                    for j in range(w):
                        s = xv + yk[j]
                        t = xv - yk[j]
                        row[j] += t * t / s if s > zero else zero


def chi2_distance_jit(x: np.ndarray, y: np.ndarray, threads: int | None = None) -> np.ndarray:
    """(n, m) chi2 distances of checked, same-dtype (float32 or float64), non-negative, finite x (n, d), y (m, d).

    ``threads``: numba threads for this call (capped at numba's pool size; default: the pool size). Callers
    pass torch's thread count so one setting (e.g. one thread per evaluation worker) governs both."""
    x = np.ascontiguousarray(x)
    y_t = np.ascontiguousarray(y.T)
    out = np.empty((x.shape[0], y.shape[0]), dtype=x.dtype)
    if out.size:
        with _LAUNCH:
            if threads is not None:
                numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
            _chi2_rows(x, y_t, out)
    return out
