"""Few-shot recalibration: add a new session's first repetitions to a trained KRLS model without retraining.

KRLS (:mod:`edge.krls`) solves ``(K + r I) alpha = Y``. :class:`IncrementalKRLS` keeps the lower Cholesky factor
``L`` of ``K + r I`` of its stored training rows and appends m new rows by a block Cholesky step (the Schur
complement): with ``B = K(X_old, X_new)`` (n, m) and ``C = K(X_new, X_new) + r I`` (m, m),

    W = L^{-1} B,   L_S = chol(C - W^T W),   L_new = [[L, 0], [W^T, L_S]],   alpha = L_new^{-T} L_new^{-1} Y

which is the factor of the union's ``K + r I`` exactly (equal to a from-scratch fit on the union up to float
rounding: tested in float64). Cost: one (n, m) triangular solve, ``n^2 m`` flops, against ``(n + m)^3 / 3`` for the
Cholesky of a from-scratch fit (plus its (n + m)^2 kernel); ``benchmarks/bench_recalibration.py`` measures both.

**Ridge convention.** The ridge ``r`` is held fixed at the value of the model's fit: ``r = lam * n0`` for
Rifkin's scaling (``scale_lambda_by_n``, the default), ``lam`` otherwise. Rescaling it to ``lam * (n0 + m)``
would change every diagonal entry of the system, which no low-rank step can follow (it needs a new
factorization); at K = 1 repetition the difference is m / n0 of the ridge (a few percent). So that a
recalibrated classifier still describes its own solution, its stored ``lam`` becomes ``r / n`` (``n`` = rows now
stored) when scaled by n: ``KRLSClassifier(same params).fit(stored rows)`` reproduces it.

**Budget.** ``budget`` bounds the stored training rows of a classifier. An update that would exceed it first
drops old rows by this rule: *oldest generation first* (generation 0 = the original training rows, g = the
g-th recalibration; the rows being added are never dropped), *evenly spaced in time within a generation* (every
k-th row, so each class and repetition of that session keeps its share and no class disappears); the kept
rows are then re-factorized from their kernel (a rank-k downdate of rows at the front of a Cholesky factor
costs ~``4 n^2 k`` flops with a blocked orthogonal update, no less than the ``n^3 / 3`` of a re-factorization
when k ~ n / 10, so it is not implemented). The update reports what was dropped (``last_update_``). An update
with more new rows than the budget is refused (:class:`RecalibrationError`).

**Classes.** The model's classes are fixed: a new row of a class the model does not have is refused (one line;
train a new model); a class of the model missing from the new rows is allowed (its old rows stay, the new rows
count as negatives for it) and reported in ``last_update_["missing_classes"]``.

State from a stored model: :meth:`IncrementalKRLS.from_classifier` re-builds ``L`` from the classifier's stored
rows and ridge, and recovers the training labels from the solution (``Y = (K + r I) alpha`` is +-1; rows that
do not round to a one-vs-all target are refused).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
import torch

from edge.factorization import NotPositiveDefinite
from edge.kernels import CueKernel, MultiCueKernel, n_samples
from edge.krls import KRLSClassifier, check_is_fitted, one_vs_all_targets, ridge
from edge.model_io import GraspModel
from edge.reduced_set import TickBudgetParams, tick_terms

_LABEL_TOLERANCE = 0.25  # |Y - (+-1)| above which a recovered training target is not a one-vs-all target


class RecalibrationError(ValueError):
    """A recalibration that cannot be done as asked (unknown class, budget, incompatible data)."""


@dataclass(frozen=True)
class RecalibrationParams:
    """``reps``: the first K repetitions of the new session used to update (the rest is for scoring);
    ``budget``: maximum stored training rows per classifier (None: unbounded); ``step_s``: sub-sampling of the
    new session's samples (None: the model's training step)."""

    reps: int = 1
    budget: int | None = None
    step_s: float | None = None

    def __post_init__(self) -> None:
        if int(self.reps) < 1:
            raise RecalibrationError(f"reps must be >= 1, got {self.reps}")
        if self.budget is not None and int(self.budget) < 1:
            raise RecalibrationError(f"budget must be >= 1 row, got {self.budget}")
        if self.step_s is not None and not self.step_s > 0:
            raise RecalibrationError(f"step_s must be > 0, got {self.step_s}")


def eviction_rows(generation: np.ndarray, k: int) -> np.ndarray:
    """Sorted indices (k,) of stored rows to drop (module doc's rule): oldest generation first, evenly spaced
    within a generation. ``generation`` (n,) int, non-decreasing in storage order; ``k`` <= n."""
    generation = np.asarray(generation, np.int64)
    if not 0 <= k <= len(generation):
        raise RecalibrationError(f"cannot drop {k} of {len(generation)} rows")
    out = []
    left = k
    for g in np.unique(generation):
        if left == 0:
            break
        rows = np.flatnonzero(generation == g)
        take = min(left, len(rows))
        # evenly spaced positions (centred) so the session's classes and repetitions lose alike
        pick = np.floor((np.arange(take) + 0.5) * len(rows) / take).astype(np.int64)
        out.append(rows[pick])
        left -= take
    return np.sort(np.concatenate(out)) if out else np.zeros(0, np.int64)


class IncrementalKRLS:
    """One-vs-all KRLS with incremental (block Cholesky) updates and a row budget; scikit-learn estimator style.

    Parameters: ``cues``, ``lam``, ``scale_lambda_by_n``, ``dtype`` as :class:`edge.krls.KRLSClassifier`;
    ``budget`` (rows, None = unbounded).

    ``fit(X, y)`` (X: cue name -> (n, d_c), y (n,) class ids) fixes the classes and the ridge ``r`` (module doc);
    ``partial_fit(X, y)`` appends rows (dropping old ones first if the budget requires). Learned: ``classes_``,
    ``ridge_``, ``X_fit_``, ``y_fit_`` (n,), ``generation_`` (n,), ``factor_`` (n, n) torch lower Cholesky factor of
    ``K + r I``, ``dual_coef_`` (n, n_classes), ``dtype_`` (the precision in use: float64 after a failed float32
    factorization), ``last_update_`` (dict: rows added/dropped, generation, missing classes, seconds).
    :meth:`to_classifier` gives the equivalent :class:`edge.krls.KRLSClassifier` (what a model file stores).
    """

    _PARAMS = ("cues", "lam", "scale_lambda_by_n", "dtype", "budget")

    def __init__(self, cues: Sequence[CueKernel] = (), lam: float = 2.0**-10, scale_lambda_by_n: bool = True,
                 dtype: str = "float32", budget: int | None = None):
        self.cues = tuple(cues)
        self.lam = lam
        self.scale_lambda_by_n = scale_lambda_by_n
        self.dtype = dtype
        self.budget = budget

    def get_params(self, deep: bool = False) -> dict:
        return {name: getattr(self, name) for name in self._PARAMS}

    def __repr__(self) -> str:
        return f"{type(self).__name__}({', '.join(f'{k}={v!r}' for k, v in self.get_params().items())})"

    @property
    def kernel(self) -> MultiCueKernel:
        return MultiCueKernel(self.cues)

    # -- fitting ---------------------------------------------------------------------------------------------
    def fit(self, X: Mapping[str, np.ndarray], y: np.ndarray, generation: np.ndarray | None = None,
            ridge_value: float | None = None) -> IncrementalKRLS:
        """Fit from scratch; ``ridge_value`` overrides ``r`` (default ``ridge(lam, n, scale_lambda_by_n)``),
        ``generation`` (n,) the rows' generations (default 0)."""
        if not self.lam > 0:
            raise ValueError(f"lam must be > 0, got {self.lam}")
        X = self._rows(X)
        n = n_samples(X)
        y = np.asarray(y, np.int64)
        if y.shape != (n,):
            raise ValueError(f"y must have shape ({n},), got {y.shape}")
        if self.budget is not None and n > self.budget:
            raise RecalibrationError(f"{n} training rows exceed the budget of {self.budget}")
        self.classes_ = np.unique(y)
        self.ridge_ = float(ridge(self.lam, n, self.scale_lambda_by_n) if ridge_value is None else ridge_value)
        gen = np.zeros(n, np.int64) if generation is None else np.asarray(generation, np.int64)
        self._refactor(X, y, gen, self.dtype)
        self.last_update_ = {"added": n, "dropped": 0, "refactorized": True}
        return self

    @classmethod
    def from_classifier(cls, clf: KRLSClassifier, budget: int | None = None,
                        generation: np.ndarray | None = None) -> IncrementalKRLS:
        """The state of a fitted (e.g. loaded) classifier: its rows, ridge ``ridge(lam, n)``, labels recovered
        from its solution (module doc). Costs one factorization (kernel + Cholesky of its n rows)."""
        check_is_fitted(clf)
        n = clf.dual_coef_.shape[0]
        inc = cls([c for c in clf.cues if c.weight > 0], clf.lam, clf.scale_lambda_by_n,
                  getattr(clf, "dtype_", None) or clf.dtype, budget)
        if budget is not None and n > budget:
            raise RecalibrationError(f"the model stores {n} training rows, more than the budget of {budget}")
        inc.classes_ = np.asarray(clf.classes_, np.int64)
        inc.ridge_ = float(clf.ridge(n))
        X = inc._rows(clf.X_fit_)
        gen = np.zeros(n, np.int64) if generation is None else np.asarray(generation, np.int64)
        if gen.shape != (n,) or np.any(np.diff(gen) < 0):
            raise RecalibrationError(f"row generations must be ({n},) and non-decreasing")
        inc._factorize(X, inc.dtype)
        alpha = torch.as_tensor(np.asarray(clf.dual_coef_), dtype=inc.factor_.dtype)
        targets = (inc.factor_ @ (inc.factor_.T @ alpha)).double().numpy()  # (K + r I) alpha = Y
        y_idx = np.argmax(targets, axis=1)
        expected = one_vs_all_targets(inc.classes_[y_idx], inc.classes_)
        worst = float(np.abs(targets - expected).max(initial=0.0))
        if worst > _LABEL_TOLERANCE:
            raise RecalibrationError(f"cannot recover the training labels from the model's solution (a target is "
                                     f"off by {worst:.2f}): the model's rows, ridge or coefficients disagree")
        inc.X_fit_, inc.y_fit_, inc.generation_ = X, inc.classes_[y_idx], gen
        inc._solve()
        inc.last_update_ = {"added": n, "dropped": 0, "refactorized": True}
        return inc

    def partial_fit(self, X: Mapping[str, np.ndarray], y: np.ndarray) -> IncrementalKRLS:
        """Append rows ``X`` (cue -> (m, d_c)) with labels ``y`` (m,) as a new generation (module doc: block
        Cholesky step; budget rule first when n + m > budget)."""
        check_is_fitted(self)
        t0 = time.perf_counter()
        X = self._rows(X)
        m = n_samples(X)
        y = np.asarray(y, np.int64)
        if y.shape != (m,):
            raise ValueError(f"y must have shape ({m},), got {y.shape}")
        unknown = sorted(set(np.unique(y).tolist()) - set(self.classes_.tolist()))
        if unknown:
            raise RecalibrationError(f"classes {unknown} are not among the model's classes "
                                     f"{self.classes_.tolist()}: recalibration cannot add a class (train a new model)")
        for name, x in X.items():
            if x.shape[1] != self.X_fit_[name].shape[1]:
                raise RecalibrationError(f"cue {name!r}: new rows have {x.shape[1]} features, the model "
                                         f"{self.X_fit_[name].shape[1]}")
        n = len(self.y_fit_)
        if self.budget is not None and m > self.budget:
            raise RecalibrationError(f"{m} new rows exceed the budget of {self.budget} rows on their own")
        gen_new = int(self.generation_.max(initial=-1)) + 1
        missing = sorted(set(self.classes_.tolist()) - set(np.unique(y).tolist()))
        drop = np.zeros(0, np.int64)
        if self.budget is not None and n + m > self.budget:
            drop = eviction_rows(self.generation_, n + m - self.budget)
        dropped_gen, dropped_count = np.unique(self.generation_[drop], return_counts=True)
        if m == 0:
            pass
        elif len(drop):
            keep = np.setdiff1d(np.arange(n), drop)
            rows = {k: np.concatenate([v[keep], X[k]]) for k, v in self.X_fit_.items()}
            self._refactor(rows, np.concatenate([self.y_fit_[keep], y]),
                           np.concatenate([self.generation_[keep], np.full(m, gen_new)]), self.dtype_)
        else:
            self._append(X, y, gen_new)
        self.last_update_ = {"added": m, "dropped": int(len(drop)), "generation": gen_new,
                             "dropped_by_generation": {int(g): int(c) for g, c in
                                                       zip(dropped_gen, dropped_count, strict=True)},
                             "refactorized": bool(len(drop)), "missing_classes": missing,
                             "n_rows": int(len(self.y_fit_)), "seconds": time.perf_counter() - t0}
        return self

    # -- prediction and export -------------------------------------------------------------------------------
    def to_classifier(self) -> KRLSClassifier:
        """The :class:`KRLSClassifier` holding this solution (``lam`` such that its ridge is ``ridge_``)."""
        check_is_fitted(self)
        n = len(self.y_fit_)
        lam = self.ridge_ / n if self.scale_lambda_by_n else self.ridge_
        clf = KRLSClassifier(self.cues, lam, self.scale_lambda_by_n, self.dtype, solver="cholesky")
        clf.classes_ = self.classes_.copy()
        clf.X_fit_ = {k: v.copy() for k, v in self.X_fit_.items()}
        clf.dual_coef_ = self.dual_coef_.copy()
        clf.dtype_ = self.dtype_
        clf._groups = None
        return clf

    def decision_function(self, X: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.to_classifier().decision_function(X)

    def predict(self, X: Mapping[str, np.ndarray]) -> np.ndarray:
        return self.to_classifier().predict(X)

    # -- internals -------------------------------------------------------------------------------------------
    def _rows(self, X: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        kernel = self.kernel
        for c in kernel.active:
            if c.name not in X:
                raise RecalibrationError(f"cue {c.name!r} missing from the rows (have {sorted(X)})")
        return {c.name: np.ascontiguousarray(X[c.name], np.float32) for c in kernel.active}

    def _factorize(self, X: Mapping[str, np.ndarray], dtype: str) -> None:
        """``factor_`` of ``K(X, X) + r I`` in ``dtype`` (float64 retry, which then stays: as :func:`solve_dual`)."""
        for dt in dict.fromkeys((dtype, "float64")):
            k = self.kernel(X, X, getattr(torch, dt))
            k.diagonal().add_(self.ridge_)
            info = torch.empty((), dtype=torch.int32)
            factor, info = torch.linalg.cholesky_ex(k, out=(k, info))
            if int(info) == 0:
                self.factor_, self.dtype_ = factor, dt
                return
        raise NotPositiveDefinite(f"kernel matrix + {self.ridge_:g} I is not positive definite in float64")

    def _refactor(self, X: dict[str, np.ndarray], y: np.ndarray, gen: np.ndarray, dtype: str) -> None:
        self._factorize(X, dtype)
        self.X_fit_, self.y_fit_, self.generation_ = X, np.asarray(y, np.int64), np.asarray(gen, np.int64)
        self._solve()

    def _append(self, X: dict[str, np.ndarray], y: np.ndarray, gen_new: int) -> None:
        """The block Cholesky step (module doc); float32 Schur failure: re-factorize the union in float64."""
        dt = self.factor_.dtype
        b = self.kernel(self.X_fit_, X, dt)  # (n, m)
        c = self.kernel(X, X, dt)
        c.diagonal().add_(self.ridge_)
        w = torch.linalg.solve_triangular(self.factor_, b, upper=False)
        del b
        c.addmm_(w.T, w, alpha=-1.0)  # Schur complement C - W^T W
        ls, info = torch.linalg.cholesky_ex(c)
        rows = {k: np.concatenate([v, X[k]]) for k, v in self.X_fit_.items()}
        y_all = np.concatenate([self.y_fit_, y])
        gen = np.concatenate([self.generation_, np.full(len(y), gen_new, np.int64)])
        if int(info) != 0:
            if dt == torch.float64:
                raise NotPositiveDefinite(f"Schur complement + {self.ridge_:g} I is not positive definite in float64")
            self._refactor(rows, y_all, gen, "float64")
            return
        n, m = self.factor_.shape[0], len(y)
        # the solution by blocks: the old rows' forward solution z1 = L^-1 Y1 is kept from the last solve, so
        # only one n x n triangular solve (the backward one) is left instead of two
        targets = torch.as_tensor(one_vs_all_targets(y_all, self.classes_), dtype=dt)
        fwd = getattr(self, "_forward", None)
        z1 = fwd if fwd is not None and fwd.shape[0] == n else \
            torch.linalg.solve_triangular(self.factor_, targets[:n], upper=False)
        z2 = torch.linalg.solve_triangular(ls, targets[n:] - w.T @ z1, upper=False)
        a2 = torch.linalg.solve_triangular(ls.T, z2, upper=True)
        a1 = torch.linalg.solve_triangular(self.factor_.T, z1 - w @ a2, upper=True)
        factor = torch.empty((n + m, n + m), dtype=dt)  # not zeros: only the upper-right block needs them
        factor[:n, :n] = self.factor_
        factor[:n, n:] = 0.0
        factor[n:, :n] = w.T
        factor[n:, n:] = ls  # lower triangular, zeros above its diagonal
        self.factor_ = factor
        self.X_fit_, self.y_fit_, self.generation_ = rows, y_all, gen
        self._forward = torch.cat([z1, z2])
        self.dual_coef_ = torch.cat([a1, a2]).numpy()

    def _solve(self) -> None:
        targets = torch.as_tensor(one_vs_all_targets(self.y_fit_, self.classes_), dtype=self.factor_.dtype)
        self._forward = torch.linalg.solve_triangular(self.factor_, targets, upper=False)  # L^-1 Y, kept
        self.dual_coef_ = torch.linalg.solve_triangular(self.factor_.T, self._forward, upper=True).numpy()


# -- models -----------------------------------------------------------------------------------------------------
def first_repetitions(samples, k: int):
    """(the samples of the first ``k`` repetitions, the others) of a :class:`edge.datasets.SampleSet`: the k
    smallest repetition numbers present (a repetition = a movement and the rest before it)."""
    reps = np.unique(samples.repetition[samples.repetition > 0])
    if len(reps) < k:
        raise RecalibrationError(f"the session has {len(reps)} repetition(s) ({reps.tolist()}), fewer than the "
                                 f"{k} asked for")
    first = np.isin(samples.repetition, reps[:k])
    return samples.take(np.flatnonzero(first)), samples.take(np.flatnonzero(~first))


def check_session(model, n_channels: int, emg_fs: float) -> str | None:
    """Why a session of ``n_channels`` at ``emg_fs`` Hz cannot update ``model`` (None if it can): the front end
    and the feature vector must be the model's."""
    settings = model.feature_settings or {}
    if settings.get("n_channels") is not None and int(settings["n_channels"]) != int(n_channels):
        return f"the session has {n_channels} EMG channels, the model was trained on {settings['n_channels']}"
    if settings.get("emg_fs") is not None and float(settings["emg_fs"]) != float(emg_fs):
        return f"the session's EMG rate is {emg_fs:g} Hz, the model's {float(settings['emg_fs']):g} Hz"
    return None


def _runs_to_generation(counts: Sequence[int] | None, n: int) -> np.ndarray:
    if not counts:
        return np.zeros(n, np.int64)
    counts = [int(c) for c in counts]
    if sum(counts) != n or min(counts) < 0:
        raise RecalibrationError(f"the model's row generations {counts} do not add up to its {n} rows")
    return np.repeat(np.arange(len(counts)), counts)


def _generation_runs(gen: np.ndarray) -> list[int]:
    return np.bincount(gen).tolist() if len(gen) else []


def _same_classifier(a: KRLSClassifier, b: KRLSClassifier) -> bool:
    """Main and fallback hold one EMG-only solution (the model of an EMG-only training)."""
    act = [c for c in a.cues if c.weight > 0]
    return (act == [c for c in b.cues if c.weight > 0] and [c.name for c in act] == ["emg"]
            and a.lam == b.lam and a.scale_lambda_by_n == b.scale_lambda_by_n
            and np.array_equal(a.X_fit_["emg"], b.X_fit_["emg"]) and np.array_equal(a.dual_coef_, b.dual_coef_))


class ModelRecalibrator:
    """The update state of a :class:`edge.model_io.GraspModel`: one :class:`IncrementalKRLS` per classifier
    (one for both when main and fallback are the same EMG-only solution). Building it costs one factorization per
    classifier (``build_s``); each :meth:`update` then costs the block step (or the budget's re-factorization).

    ``update(samples)`` (a :class:`edge.datasets.SampleSet` of the new session, already the first K repetitions,
    sub-sampled) returns the recalibrated model: new ``model_id`` (set when it is saved), ``info["parent_model_id"]``
    the model it came from, ``info["lineage"]`` every earlier id (oldest first), ``info["recalibration"]`` the
    update's report and each classifier's row generations (run lengths, kept in the file for the budget rule).
    """

    def __init__(self, model, budget: int | None = None):
        t0 = time.perf_counter()
        self.model = model
        self.budget = budget
        gens = (model.info.get("recalibration") or {}).get("generations") or {}
        self.states: dict[str, IncrementalKRLS] = {}
        self.shared = _same_classifier(model.main, model.fallback)
        for name in ("main",) if self.shared else ("main", "fallback"):
            clf = getattr(model, name)
            gen = _runs_to_generation(gens.get(name), clf.dual_coef_.shape[0])
            self.states[name] = IncrementalKRLS.from_classifier(clf, budget, gen)
        self.build_s = time.perf_counter() - t0

    _STATE = ("X_fit_", "y_fit_", "generation_", "factor_", "_forward", "dual_coef_", "dtype_", "last_update_")

    def checkpoint(self) -> dict:
        """The update state now (references, no copies: an update builds new arrays and factors rather than
        writing into the old ones), for :meth:`restore` after an update that is not kept (a refused guard)."""
        return {"model": self.model, "states": {k: {a: getattr(s, a) for a in self._STATE}
                                                for k, s in self.states.items()}}

    def restore(self, checkpoint: dict) -> None:
        """Back to a :meth:`checkpoint`: the next update starts from that model, as if the later one never ran."""
        self.model = checkpoint["model"]
        for name, attrs in checkpoint["states"].items():
            for a, v in attrs.items():
                setattr(self.states[name], a, v)

    def _cues(self, samples, name: str) -> tuple[dict[str, np.ndarray], np.ndarray]:
        """Scaled cue rows and labels of ``samples`` for classifier ``name`` (visual rows only for a visual main)."""
        state = self.states[name]
        visual = [c.name for c in state.kernel.active if c.name != "emg"]
        rows = samples
        if visual:
            rows = samples.take(np.flatnonzero(samples.has_visual))
        scale = self.model.cue_scales
        out = {"emg": np.asarray(rows.emg, np.float32) * np.float32(scale.get("emg", 1.0))}
        for cue in visual:
            out[cue] = rows.visual_table[rows.visual_index] * np.float32(scale.get(cue, 1.0))
        return out, np.asarray(rows.grasp, np.int64)

    def update(self, samples) -> tuple[object, dict]:
        """(recalibrated model, report) from the new session's ``samples`` (class doc)."""
        dim = self.model.cue_dims.get("emg")
        if samples.emg.ndim != 2 or samples.emg.shape[1] != dim:
            raise RecalibrationError(f"the session's EMG features have {samples.emg.shape[-1]} values, the model's "
                                     f"{dim} (another channel count or feature setting)")
        if len(samples) == 0:
            raise RecalibrationError("no samples to recalibrate with")
        report: dict = {"budget": self.budget, "build_s": self.build_s, "classifiers": {}}
        t0 = time.perf_counter()
        for name, state in self.states.items():
            x, y = self._cues(samples, name)
            if len(y) == 0:
                report["classifiers"][name] = {"added": 0, "note": "no new rows with a visual feature"}
                continue
            state.partial_fit(x, y)
            report["classifiers"][name] = dict(state.last_update_)
        report["update_s"] = time.perf_counter() - t0
        main = self.states["main"].to_classifier()
        fallback = main if self.shared else self.states["fallback"].to_classifier()
        old = self.model.info
        parent = old.get("model_id")
        gens = {"main": _generation_runs(self.states["main"].generation_)}
        gens["fallback"] = gens["main"] if self.shared else _generation_runs(self.states["fallback"].generation_)
        history = list((old.get("recalibration") or {}).get("history") or [])
        entry = {k: v for k, v in report.items() if k != "classifiers"}
        entry["classifiers"] = {k: {f: v[f] for f in ("added", "dropped") if f in v}
                                for k, v in report["classifiers"].items()}
        entry["parent_model_id"] = parent
        info = {k: v for k, v in old.items() if k not in ("model_id", "created")}
        info.update({"parent_model_id": parent, "lineage": [*(old.get("lineage") or []), *([parent] if parent else [])],
                     "n_train": int(fallback.dual_coef_.shape[0]),
                     "recalibration": {"generations": gens, "history": [*history, entry],
                                       "ridge": {k: s.ridge_ for k, s in self.states.items()}}})
        # a reduced tick term approximates the parent's solution: derive it anew for the updated one (same budget)
        rows = (old.get("tick_budget") or {}).get("rows") if self.model.tick_terms else None
        info.pop("tick_budget", None)
        model = GraspModel(main, fallback, self.model.class_ids, list(self.model.class_names),
                           dict(self.model.cue_dims), dict(self.model.cue_scales), dict(self.model.feature_settings),
                           self.model.backbone, info, holdout=self.model.holdout)  # the guard set stays
        if rows is not None:
            t1 = time.perf_counter()
            model.tick_terms = tick_terms({"main": main, "fallback": fallback}, TickBudgetParams(rows))
            report["tick_terms_s"] = time.perf_counter() - t1
            model.info["tick_budget"] = {"rows": rows, "reduce_s": report["tick_terms_s"]}
        self.model = model
        report["missing_classes"] = sorted({c for v in report["classifiers"].values()
                                            for c in v.get("missing_classes", [])})
        return model, report


def recalibrate(model, samples, params: RecalibrationParams = RecalibrationParams()) -> tuple[object, dict]:
    """One-shot: the model updated with the first ``params.reps`` repetitions of ``samples`` (a whole session's
    :class:`edge.datasets.SampleSet`, sub-sampled to ``params.step_s`` or the model's training step); (model,
    report). Builds the update state first (:class:`ModelRecalibrator`)."""
    first, _ = first_repetitions(samples, int(params.reps))
    first = first.every(sample_stride(model, params.step_s))
    return ModelRecalibrator(model, params.budget).update(first)


def sample_stride(model, step_s: float | None) -> int:
    sampling = (model.feature_settings or {}).get("sampling") or {}
    test = float(sampling.get("test_step_s", 0.01))
    step = float(step_s if step_s is not None else sampling.get("train_step_s", 0.1))
    r = step / test
    if r < 1 or abs(r - round(r)) > 1e-6:
        raise RecalibrationError(f"step {step:g} s must be a whole multiple of the model's tick {test:g} s")
    return int(round(r))
