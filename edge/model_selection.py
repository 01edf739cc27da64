"""Hyper-parameter search for multi-cue KRLS (paper IV-B): a dense grid, k-fold CV with one fold per repetition.

Grid (paper defaults, :class:`GridSpec`): lambda in {2^-14, 2^-12, ..., 2^-4}; gamma_chi2 in {2^-14, ..., 2^-8}
for the first cue ("emg"); gamma_rbf in {2^-20, ..., 2^-14} for the second ("cnn"); w_first in {0, 0.1, ..., 1}
with w_second = 1 - w_first. One search gives all three classifiers of the protocol: the best configuration
overall (EMG+CNN), the best with w_first = 1 (first cue only: EMG) and with w_first = 0 (second cue only: CNN).
The single-cue configurations are always searched, even when 0 or 1 is not in the weight grid.

Score: the mean over folds of the validation accuracy. Ties go to the first configuration in the order
(w, gamma_1, gamma_2, lambda) as listed in the grid (deterministic).

Cost model (N hyper-opt samples, F folds of n_t training / n_v validation samples, c classes, d_c dims):
- distance matrices, once per search: one N x N matrix per cue, O(N^2 d_c); reused for every gamma
  (held CNN features repeat, so the RBF distances cost O(U^2 d) over the U unique vectors);
- per fold, the kernel matrices exp(-gamma D) of every (cue, gamma): sum_c |G_c| (n_t^2 + n_v n_t) exps;
- per fold and kernel configuration (w, gamma_1, gamma_2), with w = 0 and w = 1 collapsing one gamma axis,
  C = (|W_inner|) |G_1| |G_2| + |G_1| + |G_2| configurations (152 for the paper grid): one n_t^2 weighted sum,
  then per lambda one Cholesky (n_t^3 / 3), one solve (n_t^2 c) and one validation product (n_v n_t c).
  Cholesky per lambda (``solver="cholesky"``, default) beats one eigendecomposition per configuration
  (``solver="eigh"``: K = Q diag(e) Q^T once, then every lambda costs O(n_v n_t c)) here: torch, 2 cores,
  n_t = 3,000: Cholesky 0.07-0.12 s, eigh 1.6-2.1 s, so 6 lambdas < 1 eigh (benchmarks/bench_learning.py
  measures both). Paper grid: F * C * |Lambda| = 3 * 152 * 6 = 2,736 Choleskys of ~3,300^2 (~12 GFLOP each,
  ~33 TFLOP for one search) or 456 eigendecompositions.
Each Cholesky is :func:`edge.krls.solve_dual`, the classifier's own solve (ridge, float64 retry); after a retry
the coefficients and the validation product stay float64.
Memory: the per-cue N^2 distances plus, per fold, sum_c |G_c| (n_t^2 + n_v n_t) cached kernels (float32).

Choices at the edge of a grid (lambda or a used gamma at its smallest or largest value) are reported in
:attr:`SearchResult.edges` so the report can flag them.
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass, field

import numpy as np
import torch

from edge.factorization import NotPositiveDefinite
from edge.kernels import CueKernel, distance, n_samples
from edge.krls import one_vs_all_targets, ridge, solve_dual
from edge.ridge_spectral import distinct_rows, fold_scores, spectral_applies

SOLVERS = ("auto", "cholesky", "eigh", "spectral")


def _pow2(lo: int, hi: int, step: int = 2) -> tuple[float, ...]:
    return tuple(2.0**e for e in range(lo, hi + 1, step))


@dataclass(frozen=True)
class GridSpec:
    """The search grid. ``cues`` = ((name, kernel kind), ...) of one or two cues; gammas per cue in order."""

    lams: tuple[float, ...] = _pow2(-14, -4)
    gammas: tuple[tuple[float, ...], ...] = (_pow2(-14, -8), _pow2(-20, -14))
    weights: tuple[float, ...] = tuple(round(0.1 * i, 1) for i in range(11))  # of the first cue
    cues: tuple[tuple[str, str], ...] = (("emg", "chi2"), ("cnn", "rbf"))
    scale_lambda_by_n: bool = True
    dtype: str = "float32"
    # "auto" (default): "spectral" where it applies (edge.ridge_spectral.spectral_applies), else "cholesky";
    # "cholesky": one per lambda; "eigh": one eigendecomposition (float64) per configuration for all lambdas;
    # "spectral": one eigendecomposition per (fold, first-cue gamma) for every weight and lambda, the second cue
    # (held CNN features) through its low rank (edge.ridge_spectral)
    solver: str = "auto"

    def __post_init__(self) -> None:
        if self.solver not in SOLVERS:
            raise ValueError(f"solver must be one of {SOLVERS}, got {self.solver!r}")
        if len(self.cues) not in (1, 2) or len(self.gammas) != len(self.cues):
            raise ValueError("a grid needs one or two cues and one gamma list per cue")
        for values, what in [(self.lams, "lams"), *((g, "gammas") for g in self.gammas)]:
            if not values or min(values) <= 0:
                raise ValueError(f"grid {what} must be non-empty and > 0, got {values}")
        if any(not 0 <= w <= 1 for w in self.weights):
            raise ValueError(f"weights must be in [0, 1], got {self.weights}")

    @classmethod
    def small(cls, **kw) -> GridSpec:
        """A coarse grid for demos and tests (3 lambdas x 2 x 2 gammas x 5 weights)."""
        return cls(lams=_pow2(-12, -4, 4), gammas=(_pow2(-13, -9, 4), _pow2(-19, -15, 4)),
                   weights=(0.0, 0.25, 0.5, 0.75, 1.0), **kw)

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, d: Mapping) -> GridSpec:
        return cls(lams=tuple(d["lams"]), gammas=tuple(tuple(g) for g in d["gammas"]),
                   weights=tuple(d["weights"]), cues=tuple(tuple(c) for c in d["cues"]),
                   scale_lambda_by_n=bool(d.get("scale_lambda_by_n", True)), dtype=str(d.get("dtype", "float32")),
                   solver=str(d.get("solver", "auto")))

    def configurations(self) -> list[tuple[float, tuple[float | None, ...]]]:
        """Kernel configurations (w_first, (gamma per cue or None if its weight is 0)), collapsed at w = 0, 1."""
        if len(self.cues) == 1:
            return [(1.0, (g,)) for g in self.gammas[0]]
        out: list[tuple[float, tuple[float | None, ...]]] = []
        weights = sorted(set(self.weights) | {0.0, 1.0})
        for w in weights:
            if w == 1.0:
                out += [(1.0, (g, None)) for g in self.gammas[0]]
            elif w == 0.0:
                out += [(0.0, (None, g)) for g in self.gammas[1]]
            else:
                out += [(w, gs) for gs in itertools.product(*self.gammas)]
        return out


@dataclass(frozen=True)
class Choice:
    """One chosen configuration: lambda, per-cue gamma (None if unused) and weight, and its CV accuracy."""

    lam: float
    gammas: tuple[float | None, ...]
    weights: tuple[float, ...]
    score: float
    edges: tuple[str, ...] = ()  # e.g. ("lam=min", "gamma[emg]=max")

    def cue_kernels(self, grid: GridSpec) -> list[CueKernel]:
        return [CueKernel(name, kind, float(g), float(w))
                for (name, kind), g, w in zip(grid.cues, self.gammas, self.weights, strict=True) if w > 0]

    def to_json(self, grid: GridSpec) -> dict:
        return {"lambda": self.lam, "cv_accuracy": self.score, "grid_edges": list(self.edges),
                **{f"gamma_{name}": g for (name, _), g in zip(grid.cues, self.gammas, strict=True)},
                **{f"w_{name}": w for (name, _), w in zip(grid.cues, self.weights, strict=True)}}


@dataclass
class SearchResult:
    grid: GridSpec
    configurations: list[tuple[float, tuple[float | None, ...]]]
    scores: np.ndarray  # (n_configurations, n_lams, n_folds) validation accuracies
    best: Choice  # over all configurations (multi-cue)
    best_single: dict[str, Choice] = field(default_factory=dict)  # cue name -> best using only that cue
    n_factorizations: int = 0


def repetition_folds(repetition: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """One CV fold per distinct repetition value: (train indices, validation indices), in repetition order."""
    repetition = np.asarray(repetition)
    values = np.unique(repetition)
    if len(values) < 2:
        raise ValueError(f"cross-validation by repetition needs >= 2 repetitions, got {values.tolist()}")
    return [(np.flatnonzero(repetition != r), np.flatnonzero(repetition == r)) for r in values]


def _edges(choice_lam: float, gammas: Sequence[float | None], grid: GridSpec) -> tuple[str, ...]:
    out = []
    if len(grid.lams) > 1 and choice_lam in (min(grid.lams), max(grid.lams)):
        out.append(f"lambda={'min' if choice_lam == min(grid.lams) else 'max'}")
    for (name, _), g, values in zip(grid.cues, gammas, grid.gammas, strict=True):
        if g is not None and len(values) > 1 and g in (min(values), max(values)):
            out.append(f"gamma_{name}={'min' if g == min(values) else 'max'}")
    return tuple(out)


def _spectral_setup(X: Mapping[str, np.ndarray], grid: GridSpec, folds) -> tuple[np.ndarray, torch.Tensor] | None:
    """(row -> distinct second-cue vector index (n,), (U, U) distances between them) when the spectral solver
    is used (``solver="spectral"``, or ``"auto"`` and every fold's training rows hold few distinct vectors)."""
    if grid.solver not in ("auto", "spectral") or len(grid.cues) != 2:
        if grid.solver == "spectral":
            raise ValueError("solver 'spectral' needs two cues")
        return None
    name, kind = grid.cues[1]
    u, inv = distinct_rows(X[name])
    if grid.solver == "auto" and not all(spectral_applies(len(tr), len(np.unique(inv[tr]))) for tr, _ in folds):
        return None
    return inv, distance(kind, u, u, torch.float64)


def spectral_fold_inputs(dist_first: torch.Tensor, spectral: tuple[np.ndarray, torch.Tensor], tr: np.ndarray,
                         va: np.ndarray, y: np.ndarray, classes: np.ndarray, grid: GridSpec) -> tuple:
    """The arguments of :func:`edge.ridge_spectral.fold_scores` for the fold (train ``tr``, validation ``va``)."""
    tr_t, va_t = torch.as_tensor(tr), torch.as_tensor(va)
    inv, d2_u = spectral
    return (dist_first[tr_t][:, tr_t], dist_first[va_t][:, tr_t], inv[tr], inv[va], d2_u, y[tr], y[va], classes,
            grid.configurations(), [ridge(lam, len(tr), grid.scale_lambda_by_n) for lam in grid.lams])


def grid_search(X: Mapping[str, np.ndarray], y: np.ndarray, repetition: np.ndarray, grid: GridSpec = GridSpec(),
                progress: bool = False) -> SearchResult:
    """Search ``grid`` by cross-validation with one fold per value of ``repetition`` (n,).

    ``X`` maps cue name -> (n, d_c) features (names as in ``grid.cues``), ``y`` (n,) class ids.
    """
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    dtype = getattr(torch, grid.dtype)
    names = [name for name, _ in grid.cues]
    n_samples({k: X[k] for k in names})  # validates equal sample counts
    y = np.asarray(y)
    classes = np.unique(y)
    folds = repetition_folds(repetition)
    spectral = _spectral_setup(X, grid, folds)
    # the spectral solver needs the second cue's distances between distinct vectors only (in ``spectral``)
    dists = [distance(kind, X[name], X[name], dtype) for name, kind in grid.cues[: 1 if spectral is not None else None]]
    configs = grid.configurations()
    scores = np.zeros((len(configs), len(grid.lams), len(folds)))
    n_fact = 0
    bar = tqdm(total=len(configs) * len(folds), desc="grid search", unit="cfg", disable=None if progress else True,
               leave=False)
    for f, (tr, va) in enumerate(folds):
        tr_t, va_t = torch.as_tensor(tr), torch.as_tensor(va)
        if spectral is not None:  # every configuration and lambda of the fold from few eigendecompositions
            scores[:, :, f], n = fold_scores(*spectral_fold_inputs(dists[0], spectral, tr, va, y, classes, grid))
            n_fact += n
            bar.update(len(configs))
            continue
        # exp(-gamma D) per (cue, gamma), restricted to this fold: reused by every weight and lambda
        cache: dict[tuple[int, float], tuple[torch.Tensor, torch.Tensor]] = {}
        for c, gammas in enumerate(grid.gammas):
            d_tt = dists[c][tr_t][:, tr_t]
            d_vt = dists[c][va_t][:, tr_t]
            for g in gammas:
                cache[(c, g)] = (torch.exp(d_tt * -g), torch.exp(d_vt * -g))
        targets = torch.as_tensor(one_vs_all_targets(y[tr], classes), dtype=dtype)
        y_va = y[va]
        for i, (w, gammas) in enumerate(configs):
            cue_w = (w, 1.0 - w)[: len(gammas)]
            parts = [(wc, cache[(c, g)]) for c, (wc, g) in enumerate(zip(cue_w, gammas, strict=True)) if g is not None]
            k_tt = sum(wc * kk[0] for wc, kk in parts)
            k_vt = sum(wc * kk[1] for wc, kk in parts)
            if grid.solver == "eigh":  # one eigendecomposition serves every lambda
                evals, q = torch.linalg.eigh(k_tt.to(torch.float64))
                n_fact += 1
                qty = q.T @ targets.to(torch.float64)
                kvq = k_vt.to(torch.float64) @ q
                for j, lam in enumerate(grid.lams):
                    r = ridge(lam, len(tr), grid.scale_lambda_by_n)
                    pred = classes[torch.argmax(kvq @ (qty / (evals + r)[:, None]), dim=1).numpy()]
                    scores[i, j, f] = float(np.mean(pred == y_va))
                bar.update(1)
                continue
            fresh_k_tt = functools.partial(k_tt.to, copy=True)  # dtype -> a copy the solve may overwrite
            for j, lam in enumerate(grid.lams):
                n_fact += 1
                try:  # after a float64 retry alpha stays float64, and so does the validation product
                    alpha = solve_dual(fresh_k_tt, targets, ridge(lam, len(tr), grid.scale_lambda_by_n), dtype)
                except NotPositiveDefinite as e:
                    raise NotPositiveDefinite(f"fold {f}, config {w, gammas}, lambda {lam}: {e}") from e
                pred = classes[torch.argmax(k_vt.to(alpha.dtype) @ alpha, dim=1).numpy()]
                scores[i, j, f] = float(np.mean(pred == y_va))
            bar.update(1)
    bar.close()
    best, single = choose(grid, configs, scores)
    return SearchResult(grid, configs, scores, best, single, n_factorizations=n_fact)


def choose(grid: GridSpec, configs: Sequence[tuple[float, tuple[float | None, ...]]], scores: np.ndarray
           ) -> tuple[Choice, dict[str, Choice]]:
    """The best choice overall and per single cue from ``scores`` (n_configs, n_lams, n_folds) (module doc)."""
    mean = scores.mean(axis=2)
    names = [name for name, _ in grid.cues]

    def pick(mask: np.ndarray) -> Choice:
        masked = np.where(mask[:, None], mean, -np.inf)
        i, j = np.unravel_index(int(np.argmax(masked)), masked.shape)
        w, gammas = configs[i]
        weights = (1.0,) if len(grid.cues) == 1 else (w, round(1.0 - w, 10))
        return Choice(grid.lams[j], gammas, weights, float(mean[i, j]), _edges(grid.lams[j], gammas, grid))

    ws = np.array([w for w, _ in configs])
    single = {names[0]: pick(ws == 1.0)}
    if len(names) == 2:
        single[names[1]] = pick(ws == 0.0)
    return pick(np.ones(len(configs), bool)), single
