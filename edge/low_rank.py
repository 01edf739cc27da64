"""Kernels over feature sets with repeated rows (held CNN features): exact low-rank fit and prediction.

A visual feature is held from one fixation to the next, so n training rows carry only U distinct vectors
(U ~ the fixations, a few hundred to ~1,300, against n ~ 19,000). With P the (n, U) 0/1 row -> distinct-vector
matrix and K_U the (U, U) kernel of the distinct vectors, the training kernel is ``K = P K_U P^T`` and:

- **Fit** (:func:`solve_low_rank`): ``(r I + P K_U P^T)^{-1} Y = (Y - P beta) / r`` with
  ``(r I + K_U C) beta = K_U P^T Y`` and ``C = P^T P = diag(counts)`` (push-through identity; the same
  Woodbury algebra as the grid search's CNN-only configurations, :mod:`edge.ridge_spectral`, but without
  dropping eigenvalues: exact). Symmetrized with ``C^{1/2}`` it is the SPD system
  ``(r I + C^{1/2} K_U C^{1/2}) g = C^{1/2} K_U P^T Y``, ``beta = C^{-1/2} g`` (eigenvalues >= r, one U^2
  Cholesky in float64 instead of an n^2 one).
- **Prediction**: ``K(X, X_fit) alpha = P_x K(U_x, U_fit) (P_fit^T alpha)``: the (m, n) kernel is never formed.

Both are exact identities (equal to the dense computation up to float rounding; tested).
Rows are grouped by their bytes (:func:`row_groups`): equal rows with different bytes (0.0 and -0.0) only
count as two vectors, which keeps the identities exact.
"""

from __future__ import annotations

import numpy as np
import torch

from edge.factorization import NotPositiveDefinite

_HASH_SEED = 20180101


def row_groups(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(first (U,), inverse (n,)): ``x[first]`` are the distinct rows of ``x`` (n, d), ``x[first[inverse]] == x``.

    Runs of equal consecutive rows are found first (one comparison pass); the runs' first rows are grouped by a
    random projection (one product), with a check that every run equals its group's first row; if two
    different rows share a projection (never seen: the check makes it safe), an exact byte-wise sort decides.
    Equality is bit-wise (0.0 and -0.0 differ)."""
    a = np.ascontiguousarray(x)
    if a.ndim != 2:
        raise ValueError(f"rows must be 2-D (n, d), got shape {a.shape}")
    if len(a) == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    # held features come in runs of equal consecutive rows: group the runs' first rows, not every row
    bits = a.view(np.dtype(f"u{a.dtype.itemsize}")) if a.dtype.itemsize in (1, 2, 4, 8) else a.view(np.uint8)
    same = np.all(bits[1:] == bits[:-1], axis=1)
    starts = np.concatenate(([0], 1 + np.flatnonzero(~same)))
    run = np.cumsum(np.concatenate(([True], ~same))) - 1  # (n,) run id of each row
    reps = a[starts]
    proj = np.random.default_rng(_HASH_SEED).standard_normal(a.shape[1]).astype(a.dtype)
    _, first, inverse = np.unique(reps @ proj, return_index=True, return_inverse=True)
    inverse = inverse.reshape(-1)
    if not np.array_equal(reps.view(np.uint8), reps[first[inverse]].view(np.uint8)):
        rows = reps.view(np.dtype((np.void, reps.dtype.itemsize * reps.shape[1]))).reshape(-1)
        _, first, inverse = np.unique(rows, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
    return starts[first].astype(np.int64), inverse[run].astype(np.int64)


def solve_low_rank(k_u: torch.Tensor, inverse: np.ndarray, targets: torch.Tensor, ridge: float) -> torch.Tensor:
    """Dual coefficients (n, c) float64 of ``(r I + P K_U P^T) alpha = targets`` (module doc).

    ``k_u`` (U, U) symmetric PSD kernel of the distinct vectors; ``inverse`` (n,) each row's vector index
    (every vector used at least once); ``targets`` (n, c); ``ridge`` r > 0.
    """
    k = k_u.to(torch.float64)
    inv = torch.as_tensor(inverse, dtype=torch.int64)
    y = targets.to(torch.float64)
    u = k.shape[0]
    counts = torch.bincount(inv, minlength=u).to(torch.float64)
    if len(inv) and int(counts.min()) == 0:
        raise ValueError("every distinct vector must be used by at least one row")
    sq = counts.sqrt()
    p_y = torch.zeros((u, y.shape[1]), dtype=torch.float64).index_add_(0, inv, y)  # P^T Y
    system = sq[:, None] * k * sq[None, :]
    system.diagonal().add_(float(ridge))
    factor, info = torch.linalg.cholesky_ex(system)
    if int(info) != 0:
        raise NotPositiveDefinite(f"low-rank system (U = {u}) + {ridge:g} I is not positive definite in float64")
    g = torch.cholesky_solve(sq[:, None] * (k @ p_y), factor)
    beta = g / sq[:, None]
    return (y - beta[inv]) / float(ridge)


def project_dual(inverse: np.ndarray, n_distinct: int, alpha: torch.Tensor) -> torch.Tensor:
    """``P^T alpha`` (n_distinct, c): the dual coefficients summed per distinct training vector."""
    inv = torch.as_tensor(inverse, dtype=torch.int64)
    return torch.zeros((n_distinct, alpha.shape[1]), dtype=alpha.dtype).index_add_(0, inv, alpha)
