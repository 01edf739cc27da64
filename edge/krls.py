"""Kernel Regularized Least Squares classifier (Rifkin 2003), one-vs-all with +-1 targets, argmax prediction.

NOT kernel *recursive* least squares. Rifkin's RLS minimizes ``1/n sum_i (y_i - f(x_i))^2 + lam ||f||_K^2``,
whose solution is ``f(x) = sum_i alpha_i k(x, x_i)`` with

    (K + lam * n * I) alpha = Y,        Y[i, c] = +1 if y_i == class c else -1      (no bias term).

The ``lam * n`` scaling (Rifkin's) keeps one lambda meaningful across training-set sizes, which matters here:
lambda is chosen on the hyper-parameter subset (~3,000 samples) and used on the training set (~18,000).
``scale_lambda_by_n=False`` gives ``(K + lam I)`` instead.

Dense solve by Cholesky in torch (scipy's bundled OpenBLAS has crashed in a threaded 18,000^2 Cholesky): float32 by
default (the kernel's diagonal is sum(w) = 1 and lam * n >= 2^-14 * 3000 keeps the condition number < ~2e4);
if the float32 factorization fails the fit is redone in float64.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import numpy as np
import torch

from edge.kernels import CueKernel, MultiCueKernel, n_samples

_PREDICT_BLOCK = 4096


def one_vs_all_targets(y: np.ndarray, classes: np.ndarray) -> np.ndarray:
    """(n, n_classes) float targets: +1 for the sample's class, -1 elsewhere."""
    y = np.asarray(y)
    out = -np.ones((len(y), len(classes)), np.float64)
    out[np.arange(len(y)), np.searchsorted(classes, y)] = 1.0
    return out


class KRLSClassifier:
    """Multi-cue KRLS classifier, scikit-learn estimator style.

    Parameters
    ----------
    cues : the kernel, one :class:`edge.kernels.CueKernel` per named cue (weights, gammas).
    lam : regularization lambda (paper grid 2^-14 ... 2^-4).
    scale_lambda_by_n : Rifkin's ``lam * n`` ridge (default) or plain ``lam``.
    dtype : "float32" or "float64" for kernel and solve.

    ``fit(X, y)``: X maps cue name -> (n, d_c) features, y (n,) integer class ids.
    Learned: ``classes_`` (n_classes,), ``X_fit_`` (cue name -> (n, d_c) in ``dtype``), ``dual_coef_`` (n, n_classes).
    """

    def __init__(self, cues: Sequence[CueKernel] = (), lam: float = 2.0**-10, scale_lambda_by_n: bool = True,
                 dtype: str = "float32"):
        self.cues = tuple(cues)
        self.lam = lam
        self.scale_lambda_by_n = scale_lambda_by_n
        self.dtype = dtype

    @property
    def kernel(self) -> MultiCueKernel:
        return MultiCueKernel(self.cues)

    @property
    def _torch_dtype(self) -> torch.dtype:
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")
        return getattr(torch, self.dtype)

    def ridge(self, n: int) -> float:
        return float(self.lam) * (n if self.scale_lambda_by_n else 1)

    def fit(self, X: Mapping[str, np.ndarray], y: np.ndarray,
            distances: Mapping[str, torch.Tensor] | None = None) -> KRLSClassifier:
        """Fit on ``X``; ``distances`` may give precomputed (n, n) training distances per cue (in ``dtype``,
        consumed: :class:`edge.kernels.MultiCueKernel`) so a caller fitting several classifiers on the same
        samples computes each distance matrix once."""
        if not self.lam > 0:
            raise ValueError(f"lam must be > 0, got {self.lam}")
        kernel = self.kernel
        n = n_samples({c.name: X[c.name] for c in kernel.active})
        y = np.asarray(y)
        if y.shape != (n,):
            raise ValueError(f"y must have shape ({n},), got {y.shape}")
        self.classes_ = np.unique(y)
        self.X_fit_ = {c.name: np.ascontiguousarray(X[c.name], dtype=self.dtype) for c in kernel.active}
        targets = torch.as_tensor(one_vs_all_targets(y, self.classes_))
        try:
            alpha = fit_dual(kernel(self.X_fit_, self.X_fit_, self._torch_dtype, distances), targets,
                             self.ridge(n))
        except NotPositiveDefinite:
            if self._torch_dtype == torch.float64:
                raise
            alpha = fit_dual(kernel(self.X_fit_, self.X_fit_, torch.float64), targets, self.ridge(n))
        self.dual_coef_ = alpha.to(self._torch_dtype).numpy()
        return self

    def decision_function(self, X: Mapping[str, np.ndarray],
                          distances: Mapping[str, torch.Tensor] | None = None) -> np.ndarray:
        """(m, n_classes) one-vs-all scores ``K(X, X_fit) @ dual_coef``, in row blocks of :data:`_PREDICT_BLOCK`.

        ``distances`` may give precomputed (m, n_fit) distances per cue (in ``dtype``; consumed)."""
        kernel = self.kernel
        m = n_samples({c.name: X[c.name] for c in kernel.active})
        alpha = torch.as_tensor(self.dual_coef_, dtype=self._torch_dtype)
        out = np.empty((m, alpha.shape[1]), np.float64)
        for r0 in range(0, m, _PREDICT_BLOCK):
            block = {c.name: np.asarray(X[c.name][r0:r0 + _PREDICT_BLOCK]) for c in kernel.active}
            dist = None if distances is None else {k: d[r0:r0 + _PREDICT_BLOCK] for k, d in distances.items()}
            out[r0:r0 + _PREDICT_BLOCK] = (kernel(block, self.X_fit_, self._torch_dtype, dist) @ alpha).numpy()
        return out

    def predict(self, X: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.classes_[np.argmax(self.decision_function(X), axis=1)]


class NotPositiveDefinite(np.linalg.LinAlgError):
    """The regularized kernel matrix could not be factorized (in the given precision)."""


def fit_dual(k: torch.Tensor, targets: torch.Tensor, ridge: float) -> torch.Tensor:
    """Dual coefficients solving ``(K + ridge I) alpha = targets`` by Cholesky.

    ``k`` (n, n) is overwritten by its factor (saves one n^2 copy: 1.3 GB at n = 18,000 in float32).
    Raises :class:`NotPositiveDefinite` when the factorization fails.
    """
    k.diagonal().add_(ridge)
    info = torch.empty((), dtype=torch.int32)
    factor, info = torch.linalg.cholesky_ex(k, out=(k, info))
    if int(info) != 0:
        raise NotPositiveDefinite(f"kernel matrix + {ridge:g} I is not positive definite in {k.dtype}")
    return cholesky_solve(factor, targets.to(k.dtype))


def cholesky_solve(factor: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Solve ``L L^T x = b`` for lower-triangular ``factor`` L by two triangular solves (faster than
    ``torch.cholesky_solve`` for n ~ 3,000 and 11 right-hand sides: ``benchmarks/bench_learning.py`` measures
    both)."""
    z = torch.linalg.solve_triangular(factor, b, upper=False)
    return torch.linalg.solve_triangular(factor.T, z, upper=True)
