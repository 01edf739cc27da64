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


@numba.njit(parallel=True, cache=True, nogil=True, error_model="numpy")
def _chi2_upper(x: np.ndarray, x_t: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
    # D(x, x): row block [r0, r1) from column r0 on (the upper triangle and the block's diagonal), the terms and
    # their order as in _chi2_rows, so every entry is bit-identical to it; blocks in the order 0, nb-1, 1, nb-2,
    # ... so that numba's contiguous chunks of the range give each thread about the same number of terms
    n, d = x.shape
    zero = out.dtype.type(0.0)
    nb = (n + _ROWS - 1) // _ROWS
    for t in numba.prange(nb):
        b = t // 2 if t % 2 == 0 else nb - 1 - t // 2
        r0 = b * _ROWS
        r1 = min(r0 + _ROWS, n)
        for c0 in range(r0, n, _TILE):
            c1 = min(c0 + _TILE, n)
            w = c1 - c0
            for i in range(r0, r1):
                row = out[i, c0:c1]
                row[:] = zero
                for k in range(d):
                    xv = x[i, k]
                    yk = x_t[k, c0:c1]
                    for j in range(w):
                        s = xv + yk[j]
                        t2 = xv - yk[j]
                        row[j] += t2 * t2 / s if s > zero else zero


@numba.njit(parallel=True, cache=True, nogil=True)
def _mirror_lower(out: np.ndarray) -> None:  # pragma: no cover - compiled
    # out[i, j] = out[j, i] left of each row block's first column (what _chi2_upper did not compute), in
    # 64 x 64 blocks (cache-friendly transposes), block rows in the balanced order of _chi2_upper
    n = out.shape[0]
    nb = (n + _ROWS - 1) // _ROWS
    for t in numba.prange(nb):
        b = t // 2 if t % 2 == 0 else nb - 1 - t // 2
        r0 = b * _ROWS
        r1 = min(r0 + _ROWS, n)
        for c0 in range(0, r0, 64):
            c1 = min(c0 + 64, r0)
            for i in range(r0, r1):
                for j in range(c0, c1):
                    out[i, j] = out[j, i]


def chi2_distance_jit(x: np.ndarray, y: np.ndarray | None, threads: int | None = None,
                      out: np.ndarray | None = None) -> np.ndarray:
    """(n, m) chi2 distances of checked, same-dtype (float32 or float64), non-negative, finite x (n, d), y (m, d).

    ``y`` None: the symmetric D(x, x), half of the terms computed and the other half mirrored (bit-identical to
    ``chi2_distance_jit(x, x)``: each term is symmetric in its two operands, and the sum runs in the same order).
    ``out``: an (n, m) C-contiguous array of x's dtype to write into (reused buffers: a fresh large array costs
    its page faults, up to the time of the computation itself on a virtual machine); returned.
    ``threads``: numba threads for this call (capped at numba's pool size; default: the pool size). Callers
    pass torch's thread count so one setting (e.g. one thread per evaluation worker) governs both."""
    x = np.ascontiguousarray(x)
    m = x.shape[0] if y is None else y.shape[0]
    if out is None:
        out = np.empty((x.shape[0], m), dtype=x.dtype)
    elif out.shape != (x.shape[0], m) or out.dtype != x.dtype or not out.flags.c_contiguous:
        raise ValueError(f"out must be a C-contiguous {x.dtype} array of shape {(x.shape[0], m)}, got "
                         f"{out.dtype} {out.shape}")
    if out.size:
        with _LAUNCH:
            if threads is not None:
                numba.set_num_threads(max(1, min(int(threads), numba.config.NUMBA_NUM_THREADS)))
            if y is None:
                _chi2_upper(x, np.ascontiguousarray(x.T), out)
                _mirror_lower(out)
            else:
                _chi2_rows(x, np.ascontiguousarray(y.T), out)
    return out
