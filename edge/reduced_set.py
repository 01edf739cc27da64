"""A bounded per-tick cost for KRLS prediction: the EMG term of a trained classifier on a reduced set of rows.

Every tick the fusion peer computes the EMG part of the scores, ``f(x) = w k_chi2(x, X) @ alpha``: one exp-chi2
row over all n training rows, O(n d). A model trained on a whole 44-minute subject has ~20,000 rows, several
times what a wearable's compute unit affords at 100 Hz. :func:`reduce_emg_term` replaces ``f`` by
``g(x) = k_chi2(x, Z) @ beta`` over m <= ``budget`` basis rows Z, fitted to the trained model itself (not to
the labels again): ``beta = argmin sum_i ||k_chi2(x_i, Z) beta - f(x_i)||^2 + mu ||beta||^2`` over training
rows x_i (``fit_factor x m`` of them, evenly spaced), so the reduced model predicts what the full one predicts
(a "reduced-set" approximation, Schoelkopf et al. 1999, with the basis taken from the training rows). Its cost
per tick is O(m d).

Basis rule (documented, deterministic, no seed): each class keeps a share of the budget proportional to its
rows (at least one), taken evenly spaced through its rows in training order. Training rows are 100 ms ticks
in time order, so neighbours are near-duplicates and an even stride loses little; every repetition and
phase of a movement stays represented.

The visual term (once per fixation, :meth:`edge.online_predictor.OnlinePredictor.set_visual`) keeps the full
rows: it is not on the tick path. The fit's relative error on the training rows is stored with the term
(``fit_rel_rmse``); the accuracy against the full model is measured by ``benchmarks/bench_tick_budget.py``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # torch: loaded when a model is reduced, not by the train command's argument parsing
    from edge.krls import KRLSClassifier

#: training rows per block when computing the full model's scores (a (block, n) float32 distance block)
_BLOCK = 1024


@dataclass(frozen=True)
class TickBudgetParams:
    """``rows``: the most training rows the per-tick EMG term may use (None: all, the paper's model).
    ``ridge``: mu of the fit, relative to the mean diagonal of ``K_ZX K_XZ`` (a numerical safeguard).
    ``fit_factor``: the fit matches the full term on ``fit_factor x rows`` training rows (evenly spaced; all
    when fewer): the full term on a row costs O(n d), so this bounds the reduction's cost at O(4 m n d)."""

    rows: int | None = 2048
    ridge: float = 1e-6
    fit_factor: int = 4

    def __post_init__(self) -> None:
        if self.rows is not None and self.rows < 1:
            raise ValueError(f"tick budget rows must be >= 1 (or None for all), got {self.rows}")
        if self.fit_factor < 1:
            raise ValueError(f"tick budget fit_factor must be >= 1, got {self.fit_factor}")
        if not (self.ridge > 0 and np.isfinite(self.ridge)):
            raise ValueError(f"tick budget ridge must be finite and > 0, got {self.ridge}")


@dataclass(frozen=True)
class ReducedEmgTerm:
    """``weight * exp(-gamma chi2(x, basis)) @ coef``: basis (m, d) float32 (cue-scaled, like ``X_fit_``),
    coef (m, n_classes) float32; ``source_rows`` the n rows of the term it replaces; ``fit_rel_rmse`` the
    RMS of (g - f) over the RMS of f on the training rows."""

    basis: np.ndarray
    coef: np.ndarray
    gamma: float
    weight: float
    source_rows: int
    fit_rel_rmse: float

    def __post_init__(self) -> None:
        if self.basis.ndim != 2 or self.coef.ndim != 2 or len(self.basis) != len(self.coef):
            raise ValueError(f"reduced term needs basis (m, d) and coef (m, C), got {self.basis.shape}, "
                             f"{self.coef.shape}")
        if not (np.all(np.isfinite(self.basis)) and np.all(np.isfinite(self.coef))) or self.basis.min(
                initial=0.0) < 0:
            raise ValueError("reduced term must be finite, its basis non-negative")


DEFAULT_TICK_BUDGET = TickBudgetParams()


def basis_rows(y: np.ndarray, budget: int) -> np.ndarray:
    """Indices (m,) sorted, m <= budget: per class a share proportional to its rows (>= 1), evenly spaced."""
    y = np.asarray(y)
    n = len(y)
    if budget >= n:
        return np.arange(n)
    classes, counts = np.unique(y, return_counts=True)
    share = np.maximum(1, np.floor(budget * counts / n).astype(np.int64))
    while share.sum() > budget:  # more classes than the rounding allows: trim the largest shares
        share[np.argmax(share)] -= 1
    picked = []
    for c, k in zip(classes, share, strict=True):
        rows = np.flatnonzero(y == c)
        picked.append(rows[np.linspace(0, len(rows) - 1, int(k)).round().astype(np.int64)])
    return np.unique(np.concatenate(picked))


def _exp_chi2(x: np.ndarray, z: np.ndarray, gamma: float) -> np.ndarray:
    # imported here, not at the top: keeps start-up fast
    from edge.kernels import chi2_distance  # torch: imported when a model is reduced, never on the tick path

    d = chi2_distance(x, z).numpy()
    d *= -gamma
    np.exp(d, out=d)
    return d


def reduce_emg_term(clf: KRLSClassifier, params: TickBudgetParams = TickBudgetParams()) -> ReducedEmgTerm | None:
    """The reduced EMG term of a fitted classifier, or None when it needs no reduction (no EMG cue, no budget,
    or no more rows than the budget). The basis is stratified by the full term's own decision on each training
    row (what the reduction must preserve; the labels are not stored in a model). Cost: the full term on the
    fit rows, O(fit_factor m n d), then O(fit_factor m^2 (d + m))."""
    cue = {c.name: c for c in clf.cues if c.weight > 0}.get("emg")
    if cue is None or params.rows is None:
        return None
    x = np.ascontiguousarray(clf.X_fit_["emg"], np.float32)
    n = len(x)
    if n <= params.rows:
        return None
    alpha = np.asarray(clf.dual_coef_, np.float64)
    x_fit = x[np.unique(np.linspace(0, n - 1, min(n, params.fit_factor * params.rows)).round().astype(np.int64))]
    f = np.empty((len(x_fit), alpha.shape[1]))
    for r0 in range(0, len(x_fit), _BLOCK):
        f[r0:r0 + _BLOCK] = cue.weight * (_exp_chi2(x_fit[r0:r0 + _BLOCK], x, cue.gamma).astype(np.float64) @ alpha)
    z = x_fit[basis_rows(np.argmax(f, axis=1), params.rows)]
    m = len(z)
    gram = np.zeros((m, m))
    rhs = np.zeros((m, alpha.shape[1]))
    for r0 in range(0, len(x_fit), _BLOCK):
        a = _exp_chi2(x_fit[r0:r0 + _BLOCK], z, cue.gamma).astype(np.float64)  # (b, m)
        gram += a.T @ a
        rhs += a.T @ f[r0:r0 + _BLOCK]
    ridged = gram.copy()
    ridged[np.diag_indices(m)] += params.ridge * max(float(np.trace(gram)) / m, 1e-300)
    coef = np.linalg.solve(ridged, rhs)
    f_sq = float((f * f).sum())
    # ||A c - f||^2 = c'Gc - 2 c'r + ||f||^2, without another pass over the rows
    err_sq = max(float(np.einsum("ic,ij,jc->", coef, gram, coef) - 2 * (coef * rhs).sum()) + f_sq, 0.0)
    rel = float(np.sqrt(err_sq / f_sq)) if f_sq > 0 else 0.0
    return ReducedEmgTerm(z, coef.astype(np.float32), float(cue.gamma), 1.0, n, rel)


def tick_terms(classifiers: dict[str, KRLSClassifier], params: TickBudgetParams) -> dict[str, ReducedEmgTerm]:
    """The reduced EMG terms of those of ``classifiers`` (name -> fitted classifier) that exceed the budget."""
    out = {}
    for name, clf in classifiers.items():
        term = reduce_emg_term(clf, params)
        if term is not None:
            out[name] = term
    return out
