"""Kernel Regularized Least Squares classifier (Rifkin 2003), one-vs-all with +-1 targets, argmax prediction.

NOT kernel *recursive* least squares. Rifkin's RLS minimizes ``1/n sum_i (y_i - f(x_i))^2 + lam ||f||_K^2``,
whose solution is ``f(x) = sum_i alpha_i k(x, x_i)`` with

    (K + lam * n * I) alpha = Y,        Y[i, c] = +1 if y_i == class c else -1      (no bias term).

The ``lam * n`` scaling (Rifkin's) keeps one lambda meaningful across training-set sizes, which matters here:
lambda is chosen on the hyper-parameter subset (~3,000 samples) and used on the training set (~18,000).
``scale_lambda_by_n=False`` gives ``(K + lam I)`` instead.

Dense solve by Cholesky in torch (scipy's bundled OpenBLAS has crashed in a threaded 18,000^2 Cholesky): float32 by
default (the kernel's diagonal is sum(w) = 1 and lam * n >= 2^-14 * 3000 keeps the condition number < ~2e4);
if the float32 factorization fails the fit is redone in float64 and then *stays* float64 (kernel and dual
coefficients: casting the solution back to float32 would throw away what the retry bought).
:func:`solve_dual` is this one solve (ridge, Cholesky, float64 retry); :class:`KRLSClassifier` and the grid
search (:func:`edge.model_selection.grid_search`) both call it.

Repeated rows (held CNN features): when the training rows carry U <= n / 4 distinct vectors (of all active
cues), ``KRLSClassifier(solver="auto")`` solves the same system exactly through a (U, U) float64 system
(:func:`edge.low_rank.solve_low_rank`), and prediction evaluates such a cue through its distinct vectors
(:mod:`edge.low_rank`); the CNN classifier of the protocol then needs no n^2 kernel or Cholesky at all.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence

import numpy as np
import torch

from edge.factorization import NotPositiveDefinite
from edge.kernels import CueKernel, KernelInputError, MultiCueKernel, distance, n_samples
from edge.low_rank import project_dual, row_groups, solve_low_rank

_PREDICT_BLOCK = 4096
SOLVERS = ("auto", "cholesky", "low_rank")


def _joint_groups(groups: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """(first, inverse) of the rows distinct in all cues at once, from each cue's own :func:`row_groups`."""
    first, inverse = groups[0]
    for _, inv in groups[1:]:
        key = inverse * (int(inv.max(initial=0)) + 1) + inv
        _, first, inverse = np.unique(key, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
    return first, inverse


class NotFittedError(ValueError, AttributeError):
    """An estimator was used before ``fit`` (scikit-learn's ``NotFittedError`` contract: both a ValueError and
    an AttributeError)."""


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
    solver : "auto" (default), "cholesky" or "low_rank". "cholesky": the dense (n, n) Cholesky of :func:`solve_dual`.
        "low_rank": the exact solve through the distinct training rows (:func:`edge.low_rank.solve_low_rank`:
        a (U, U) float64 system when the n rows carry U distinct vectors of all active cues, e.g. held CNN
        features; the coefficients are stored in ``dtype``). "auto": "low_rank" when U <= n / 4, else "cholesky".
        Both give the same coefficients up to rounding (tested).

    Prediction evaluates each cue whose training rows repeat (U_c <= n / 4 distinct vectors) through its
    distinct vectors (``K(X, X_fit) alpha = P_x K(U_x, U_fit) (P_fit^T alpha)``, :mod:`edge.low_rank`): the
    (m, n) kernel of that cue is never formed.

    ``fit(X, y)``: X maps cue name -> (n, d_c) features, y (n,) integer class ids.
    Learned: ``classes_`` (n_classes,), ``X_fit_`` (cue name -> (n, d_c) in ``dtype``), ``dual_coef_`` (n, n_classes)
    and ``dtype_``: the precision the solve succeeded in, in which ``dual_coef_`` is stored and the kernel is
    evaluated at prediction: ``dtype``, or "float64" after the float64 retry of :func:`solve_dual`.
    ``predict``/``decision_function`` before ``fit`` raise :class:`NotFittedError`.
    """

    _PARAMS = ("cues", "lam", "scale_lambda_by_n", "dtype", "solver")

    def __init__(self, cues: Sequence[CueKernel] = (), lam: float = 2.0**-10, scale_lambda_by_n: bool = True,
                 dtype: str = "float32", solver: str = "auto"):
        self.cues = tuple(cues)
        self.lam = lam
        self.scale_lambda_by_n = scale_lambda_by_n
        self.dtype = dtype
        self.solver = solver

    def get_params(self, deep: bool = False) -> dict:
        """The constructor parameters (scikit-learn's ``get_params``; there are no nested estimators)."""
        return {name: getattr(self, name) for name in self._PARAMS}

    def __repr__(self) -> str:
        args = ", ".join(f"{k}={v!r}" for k, v in self.get_params().items())
        return f"{type(self).__name__}({args})"

    @property
    def kernel(self) -> MultiCueKernel:
        return MultiCueKernel(self.cues)

    @property
    def _torch_dtype(self) -> torch.dtype:
        if self.dtype not in ("float32", "float64"):
            raise ValueError(f"dtype must be 'float32' or 'float64', got {self.dtype!r}")
        return getattr(torch, self.dtype)

    @property
    def _fit_torch_dtype(self) -> torch.dtype:
        """The precision of the fitted solution (``dtype_``; a model without it, e.g. from an older file, was
        solved in ``dtype``)."""
        check_is_fitted(self, "dual_coef_")
        return getattr(torch, getattr(self, "dtype_", None) or self.dtype)

    def ridge(self, n: int) -> float:
        return ridge(self.lam, n, self.scale_lambda_by_n)

    def fit(self, X: Mapping[str, np.ndarray], y: np.ndarray,
            distances: Mapping[str, torch.Tensor] | None = None) -> KRLSClassifier:
        """Fit on ``X``; ``distances`` may give precomputed (n, n) training distances per cue (in ``dtype``,
        consumed: :class:`edge.kernels.MultiCueKernel`) so a caller fitting several classifiers on the same
        samples computes each distance matrix once."""
        if not self.lam > 0:
            raise ValueError(f"lam must be > 0, got {self.lam}")
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        kernel = self.kernel
        n = n_samples({c.name: X[c.name] for c in kernel.active})
        y = np.asarray(y)
        if y.shape != (n,):
            raise ValueError(f"y must have shape ({n},), got {y.shape}")
        self.classes_ = np.unique(y)
        self.X_fit_ = {c.name: np.ascontiguousarray(X[c.name], dtype=self.dtype) for c in kernel.active}
        self._groups = None
        targets = torch.as_tensor(one_vs_all_targets(y, self.classes_))
        dtype = self._torch_dtype
        if self.solver != "cholesky":
            first, inverse = _joint_groups([row_groups(self.X_fit_[c.name]) for c in kernel.active])
            if self.solver == "low_rank" or len(first) <= n // 4:
                rows = {name: x[first] for name, x in self.X_fit_.items()}
                alpha = solve_low_rank(kernel(rows, rows, torch.float64), inverse, targets, self.ridge(n))
                self.dual_coef_ = alpha.to(dtype).numpy()
                self.dtype_ = self.dtype
                return self

        def kernel_in(dt: torch.dtype) -> torch.Tensor:  # precomputed distances are in ``dtype`` only
            return kernel(self.X_fit_, self.X_fit_, dt, distances if dt == dtype else None)

        alpha = solve_dual(kernel_in, targets, self.ridge(n), dtype)
        self.dual_coef_ = alpha.numpy()
        self.dtype_ = str(alpha.dtype).removeprefix("torch.")
        return self

    def _cue_groups(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Per active cue with repeated training rows (U_c <= n / 4): (first, inverse) of its distinct rows."""
        if getattr(self, "_groups", None) is None:
            n = self.dual_coef_.shape[0]
            groups = {}
            for cue in self.kernel.active:
                first, inverse = row_groups(self.X_fit_[cue.name])
                if len(first) <= n // 4:
                    groups[cue.name] = (first, inverse)
            self._groups = groups
        return self._groups

    def decision_function(self, X: Mapping[str, np.ndarray],
                          distances: Mapping[str, torch.Tensor] | None = None) -> np.ndarray:
        """(m, n_classes) one-vs-all scores ``K(X, X_fit) @ dual_coef``: the sum over cues of ``w_c K_c @ alpha``,
        dense cues in row blocks of :data:`_PREDICT_BLOCK`, cues with repeated training rows through their
        distinct vectors (class doc).

        ``distances`` may give precomputed (m, n_fit) distances per dense cue (consumed; in ``dtype``, or
        converted to ``dtype_`` after a float64 retry)."""
        dtype = self._fit_torch_dtype  # checks fitted
        kernel = self.kernel
        m = n_samples({c.name: X[c.name] for c in kernel.active})
        alpha = torch.as_tensor(self.dual_coef_, dtype=dtype)
        groups = self._cue_groups()
        out = np.zeros((m, alpha.shape[1]), np.float64)
        for cue in kernel.active:
            if cue.name in groups:
                out += self._low_rank_scores(cue, np.asarray(X[cue.name]), *groups[cue.name])
        dense = [c for c in kernel.active if c.name not in groups]
        if not dense:
            return out
        # per dense cue exp(-gamma D) @ (w alpha): the weight goes on the (n, c) coefficients, not the kernel
        for r0 in range(0, m, _PREDICT_BLOCK):
            scores = None
            for cue in dense:
                if distances is not None and cue.name in distances:
                    d = distances[cue.name][r0:r0 + _PREDICT_BLOCK].to(dtype)
                    if tuple(d.shape) != (min(m - r0, _PREDICT_BLOCK), len(alpha)):
                        raise KernelInputError(f"cue {cue.name!r}: precomputed distances have shape "
                                               f"{tuple(distances[cue.name].shape)}, need {(m, len(alpha))}")
                else:
                    d = distance(cue.kind, np.asarray(X[cue.name][r0:r0 + _PREDICT_BLOCK]), self.X_fit_[cue.name],
                                 dtype)
                part = d.mul_(-cue.gamma).exp_() @ (alpha * cue.weight if cue.weight != 1.0 else alpha)
                scores = part if scores is None else scores.add_(part)
                del d
            out[r0:r0 + _PREDICT_BLOCK] += scores.numpy()
        return out

    def _low_rank_scores(self, cue: CueKernel, x: np.ndarray, first: np.ndarray, inverse: np.ndarray) -> np.ndarray:
        """``w K_c(x, X_fit) @ alpha`` (m, n_classes) as ``P_x (w K_c(U_x, U_fit)) (P_fit^T alpha)``."""
        dtype = self._fit_torch_dtype
        beta = project_dual(inverse, len(first), torch.as_tensor(self.dual_coef_, dtype=torch.float64)).to(dtype)
        fx, ix = row_groups(x)
        k = distance(cue.kind, x[fx], self.X_fit_[cue.name][first], dtype).mul_(-cue.gamma).exp_()
        return (cue.weight * (k @ beta)).numpy().astype(np.float64)[ix]

    def predict(self, X: Mapping[str, np.ndarray]) -> np.ndarray:
        scores = self.decision_function(X)  # first: it checks that the classifier is fitted
        return self.classes_[np.argmax(scores, axis=1)]


def check_is_fitted(estimator: object, attribute: str = "dual_coef_") -> None:
    """Raise :class:`NotFittedError` unless ``estimator`` has the learned ``attribute`` (set by ``fit``)."""
    if not hasattr(estimator, attribute):
        raise NotFittedError(f"this {type(estimator).__name__} instance is not fitted yet; call 'fit' with "
                             "appropriate arguments before using this estimator")


def ridge(lam: float, n: int, scale_lambda_by_n: bool = True) -> float:
    """The ridge added to the kernel's diagonal: Rifkin's ``lam * n`` (default) or plain ``lam``."""
    return float(lam) * (n if scale_lambda_by_n else 1)


def solve_dual(kernel: Callable[[torch.dtype], torch.Tensor], targets: torch.Tensor, ridge: float,
               dtype: torch.dtype = torch.float32) -> torch.Tensor:
    """The KRLS solve: dual coefficients of ``(K + ridge I) alpha = targets`` (targets (n, n_classes)).

    ``kernel(dt)`` returns a fresh (n, n) kernel matrix in precision ``dt`` (overwritten by its factor). The
    Cholesky factorization runs in ``dtype``; if it fails in float32 the kernel is asked for again in float64
    and solved there. The result is in the precision that succeeded (float64 after a retry: callers keep it and
    evaluate the kernel in float64 at prediction). Raises :class:`NotPositiveDefinite` if float64 fails too.
    """
    try:
        return fit_dual(kernel(dtype), targets, ridge)
    except NotPositiveDefinite:
        if dtype == torch.float64:
            raise
    return fit_dual(kernel(torch.float64), targets, ridge)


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
