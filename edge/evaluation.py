"""The paper's evaluation protocol (IV-B, V) and model training, on :class:`edge.datasets.SampleSet` s.

Protocol per subject: 4 splits, each repetition tested once and the other three trained on. Per split:
1. hyper-parameter set = training repetitions every 400 ms; grid search (:func:`edge.model_selection.
   grid_search`) with one fold per training repetition. One search serves three classifiers: EMG+CNN (best
   overall, w_emg in the grid including 0 and 1), EMG (best with w_emg = 1), CNN (best with w_emg = 0);
2. each classifier is fitted on the training repetitions every 100 ms, and predicts the test repetition every
   10 ms; Baseline predicts the most common training class;
3. metrics (:mod:`edge.metrics`): accuracy, MER and delay after majority votes of every k, normalized error,
   confusion matrices.
Shared work (same results, tested): EMG+CNN's training rows are a subset of EMG's, so both fits use one exp-chi2
distance matrix (peak memory: the n_train^2 matrix and its n_visual^2 sub-matrix at once, about what EMG+CNN's
two cue kernels needed before), and test prediction computes the chi2 block of each test block once for EMG and
EMG+CNN (:func:`predict_all`). Splits are independent (:func:`evaluate_split`): ``gazegrasp evaluate`` runs them
as separate jobs.

Samples without a visual feature (before the first detected fixation) are left out of the multi-cue and CNN
training and hyper-parameter sets; at test time EMG+CNN predicts them with its EMG-only fallback (as the online
predictor does) and CNN with the Baseline class.

Feature normalization (a choice: the paper's gamma grids assume a feature scale it does not state, and our EMG
is in volts): each cue is multiplied by one scalar fitted on the training set, so that the median pairwise
distance of the cue equals the inverse of the geometric centre of its gamma grid (2^11 for exp-chi2 with
gamma in 2^-14..2^-8, 2^17 for RBF with gamma in 2^-20..2^-14). A scalar keeps mDWT features non-negative and
chi2 shape intact (D_chi2(s x, s y) = s D_chi2(x, y); squared Euclidean scales by s^2). The paper grid then
spans gamma * median distance in 2^-3 .. 2^3 for each cue. Scales are stored in the model and reported.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np
import torch

from edge import krls
from edge.datasets import DatasetParams, SampleSet, recording_samples
from edge.kernels import chi2_distance, index_runs, principal_submatrix, sq_euclidean_distance
from edge.krls import KRLSClassifier
from edge.metrics import (
    MAJORITY_VOTE_KS,
    accuracy,
    confusion_matrix,
    majority_vote,
    movement_error_rate,
    normalized_error,
    prediction_delay,
    row_normalize,
)
from edge.model_io import GraspModel, HeldBack, validate
from edge.model_selection import Choice, GridSpec, SearchResult, grid_search
from edge.reduced_set import DEFAULT_TICK_BUDGET, TickBudgetParams, tick_terms
from edge.taxonomy import GRASPS

CLASSIFIERS = ("Baseline", "CNN", "EMG", "EMG+CNN")


@dataclass(frozen=True)
class ScalingParams:
    """Per-cue scalar normalization (module doc). ``enabled=False`` uses raw features (scale 1)."""

    enabled: bool = True
    target_chi2: float = 2.0**11
    target_sqeuclid: float = 2.0**17
    max_samples: int = 1000  # rows used to estimate the median distance


@dataclass(frozen=True)
class TrainParams:
    grid: GridSpec = field(default_factory=GridSpec)
    dataset: DatasetParams = field(default_factory=DatasetParams)
    scaling: ScalingParams = field(default_factory=ScalingParams)
    ks: tuple[int, ...] = MAJORITY_VOTE_KS
    normalized_error_bins: int = 20

    def to_json(self) -> dict:
        return {"grid": self.grid.to_json(), "dataset": self.dataset.to_json(), "scaling": vars(self.scaling),
                "majority_vote_ks": list(self.ks)}


def _median_offdiag(d: torch.Tensor) -> float:
    n = d.shape[0]
    if n < 2:
        return float("nan")
    iu = torch.triu_indices(n, n, offset=1)
    return float(torch.median(d[iu[0], iu[1]]))


def fit_cue_scales(samples: SampleSet, params: ScalingParams = ScalingParams()) -> dict[str, float]:
    """Scalar per cue ("emg", "cnn") from the training samples (module doc); 1.0 when disabled or degenerate."""
    scales = {"emg": 1.0, "cnn": 1.0}
    if not params.enabled or len(samples) < 2:
        return scales
    pick = np.unique(np.linspace(0, len(samples) - 1, min(params.max_samples, len(samples))).astype(int))
    med = _median_offdiag(chi2_distance(samples.emg[pick], samples.emg[pick], torch.float64))
    if np.isfinite(med) and med > 0:
        scales["emg"] = params.target_chi2 / med
    used = np.unique(samples.visual_index[samples.has_visual])
    if len(used) >= 2:
        rows = samples.visual_table[used[np.linspace(0, len(used) - 1, min(params.max_samples, len(used))).astype(int)]]
        med = _median_offdiag(sq_euclidean_distance(rows, rows, torch.float64))
        if np.isfinite(med) and med > 0:
            scales["cnn"] = float(np.sqrt(params.target_sqeuclid / med))
    return scales


def _scaled_cues(samples: SampleSet, scales: dict[str, float], visual: bool) -> dict[str, np.ndarray]:
    out = {"emg": samples.emg * np.float32(scales["emg"])}
    if visual:  # scale the table, then gather (the same values; one pass over the (n, d) rows instead of two)
        out["cnn"] = (samples.visual_table * np.float32(scales["cnn"]))[samples.visual_index]
    return out


@dataclass
class FittedClassifiers:
    """What one training run produces: the three KRLS classifiers (None if a cue is missing) and their story."""

    emg: KRLSClassifier
    cnn: KRLSClassifier | None
    emg_cnn: KRLSClassifier | None
    baseline_class: int
    classes: np.ndarray
    scales: dict[str, float]
    choices: dict[str, Choice]
    search: SearchResult
    times_s: dict[str, float]
    visual_rows: np.ndarray | None = None  # rows of the EMG fit's training set that EMG+CNN and CNN were fit on


def fit_classifiers(train: SampleSet, hyper: SampleSet, params: TrainParams = TrainParams(),
                    progress: bool = False) -> FittedClassifiers:
    """Grid search on ``hyper`` (one fold per repetition), then fit EMG, CNN and EMG+CNN on ``train``."""
    times: dict[str, float] = {}
    t0 = time.perf_counter()
    scales = fit_cue_scales(train, params.scaling)
    has_visual = len(train.visual_table) > 0 and train.has_visual.any() and hyper.has_visual.any()
    grid = params.grid
    if not has_visual:  # no video/fixations: EMG-only search over the first cue's grid
        grid = GridSpec(lams=grid.lams, gammas=grid.gammas[:1], weights=(1.0,), cues=grid.cues[:1],
                        scale_lambda_by_n=grid.scale_lambda_by_n, dtype=grid.dtype)
        hyper_v = hyper
    else:
        hyper_v = hyper.take(np.flatnonzero(hyper.has_visual))
    search = grid_search(_scaled_cues(hyper_v, scales, has_visual), hyper_v.grasp, hyper_v.repetition, grid,
                         progress=progress)
    times["grid_search"] = time.perf_counter() - t0
    choices = {"EMG": search.best_single["emg"]}
    kw = {"scale_lambda_by_n": grid.scale_lambda_by_n, "dtype": grid.dtype}
    t1 = time.perf_counter()
    classes = np.unique(train.grasp)
    if has_visual:
        choices["CNN"] = search.best_single["cnn"]
        choices["EMG+CNN"] = search.best
    xe = _scaled_cues(train, scales, False)
    # EMG and EMG+CNN share one chi2 matrix: EMG+CNN's training rows are a subset of EMG's, and the distance of
    # a pair does not depend on the other rows, so the sub-matrix equals its own computation (tested)
    emg_dist = chi2_distance(xe["emg"], xe["emg"], getattr(torch, grid.dtype))
    shared = None
    vis_rows = np.flatnonzero(train.has_visual)
    if has_visual and choices["EMG+CNN"].weights[0] > 0:
        shared = {"emg": principal_submatrix(emg_dist, vis_rows)}
    emg = KRLSClassifier(choices["EMG"].cue_kernels(grid), choices["EMG"].lam, **kw)
    emg.fit(xe, train.grasp, distances={"emg": emg_dist})
    del emg_dist
    times["fit_emg"] = time.perf_counter() - t1
    cnn = emg_cnn = None
    if has_visual:
        train_v = train.take(vis_rows)
        if not np.array_equal(np.unique(train_v.grasp), classes):
            raise ValueError("training samples with a visual feature miss some classes; cannot train EMG+CNN")
        xv = _scaled_cues(train_v, scales, True)
        t2 = time.perf_counter()
        cnn = KRLSClassifier(choices["CNN"].cue_kernels(grid), choices["CNN"].lam, **kw).fit(xv, train_v.grasp)
        times["fit_cnn"] = time.perf_counter() - t2
        t3 = time.perf_counter()
        emg_cnn = KRLSClassifier(choices["EMG+CNN"].cue_kernels(grid), choices["EMG+CNN"].lam, **kw)
        emg_cnn.fit(xv, train_v.grasp, distances=shared)
        del shared
        times["fit_emg_cnn"] = time.perf_counter() - t3
    values, counts = np.unique(train.grasp, return_counts=True)
    return FittedClassifiers(emg, cnn, emg_cnn, int(values[np.argmax(counts)]), classes, scales, choices, search,
                             times, vis_rows if has_visual else None)


def predict_all(fit: FittedClassifiers, test: SampleSet) -> dict[str, np.ndarray]:
    """Predicted class per test sample for each classifier of the protocol (module doc for missing visuals).

    In blocks of test rows, the chi2 distances of a block to the EMG training rows are computed once and serve
    EMG and (their visual-row / visual-column sub-matrix) EMG+CNN; EMG's scores are those of
    ``fit.emg.predict`` exactly, EMG+CNN's equal ``fit.emg_cnn.predict`` up to float rounding of the products
    (blocks of other rows; tested equal predictions)."""
    out = {"Baseline": np.full(len(test), fit.baseline_class, np.int64)}
    xe = _scaled_cues(test, fit.scales, False)
    multi = fit.emg_cnn is not None and fit.cnn is not None
    share = multi and fit.visual_rows is not None and any(c.name == "emg" for c in fit.emg_cnn.kernel.active)
    if not share:
        out["EMG"] = fit.emg.predict(xe)
    vis = np.flatnonzero(test.has_visual)
    xv = _scaled_cues(test.take(vis), fit.scales, True) if multi else {}
    if share:
        dtype = fit.emg._torch_dtype
        cols = torch.as_tensor(fit.visual_rows)
        # EMG+CNN's training rows as a range of EMG's (the protocol's case: all but the rows before the first
        # fixation): its columns are a slice of the block, copied without a gather
        runs = index_runs(fit.visual_rows)
        col_range = runs[0] if len(runs) == 1 else None
        emg_scores = np.empty((len(test), len(fit.emg.classes_)))
        mc_scores = np.empty((len(vis), len(fit.emg_cnn.classes_)))
        # two block buffers reused by every block (each block's distances are consumed in place): fresh large
        # arrays per block cost their page faults, on a virtual machine up to the chi2 time itself
        block = min(krls._PREDICT_BLOCK, len(test))
        d_buf = torch.empty((block, len(fit.emg.X_fit_["emg"])), dtype=dtype)
        dv_buf = torch.empty((block, len(cols)), dtype=dtype) if len(vis) else None
        for r0 in range(0, len(test), krls._PREDICT_BLOCK):
            r1 = min(r0 + krls._PREDICT_BLOCK, len(test))
            d = chi2_distance(xe["emg"][r0:r1], fit.emg.X_fit_["emg"], dtype, out=d_buf[: r1 - r0])
            lo, hi = np.searchsorted(vis, [r0, r1])
            dv = None
            if hi > lo:  # one gather pass: the columns, and the rows only when some lack a visual feature
                dv = dv_buf[: r1 - r0]
                if col_range is not None:
                    dv.copy_(d[:, col_range[0]:col_range[1]])
                else:
                    torch.index_select(d, 1, cols, out=dv)
                if hi - lo < r1 - r0:
                    dv = dv[torch.as_tensor(vis[lo:hi] - r0)]
            emg_scores[r0:r1] = fit.emg.decision_function({"emg": xe["emg"][r0:r1]}, {"emg": d})
            if dv is not None:
                mc_scores[lo:hi] = fit.emg_cnn.decision_function({k: v[lo:hi] for k, v in xv.items()}, {"emg": dv})
        out["EMG"] = fit.emg.classes_[np.argmax(emg_scores, axis=1)]
    if multi:
        out["EMG+CNN"] = out["EMG"].copy()
        out["CNN"] = out["Baseline"].copy()
        if len(vis):
            out["EMG+CNN"][vis] = (fit.emg_cnn.classes_[np.argmax(mc_scores, axis=1)] if share
                                   else fit.emg_cnn.predict(xv))
            out["CNN"][vis] = fit.cnn.predict(xv)
    return out


def split_metrics(test: SampleSet, pred: np.ndarray, classes: np.ndarray, params: TrainParams) -> dict:
    """Accuracy, MER/delay per majority-vote k, normalized error and confusion counts of one prediction run."""
    mer, delay, missed = {}, {}, {}
    for k in params.ks:
        voted = majority_vote(pred, k, test.segment)
        mer[str(k)] = movement_error_rate(test.grasp, voted, test.segment)
        d = prediction_delay(test.grasp, voted, test.t, test.segment)
        delay[str(k)], missed[str(k)] = d["delay_s"], d["n_missed"]
    ne = normalized_error(test.grasp, pred, test.segment, rest_class=0, n_bins=params.normalized_error_bins)
    return {"accuracy": accuracy(test.grasp, pred), "mer": mer, "delay_s": delay, "delay_missed": missed,
            "normalized_error": ne["error"].tolist(), "normalized_error_count": ne["count"].tolist(),
            "confusion": confusion_matrix(test.grasp, pred, classes).tolist()}


def check_repetitions(samples: SampleSet) -> list[int]:
    """The repetitions of ``samples`` (sorted); raises unless there are >= 3 (2 to cross-validate + 1 test)."""
    reps = [int(r) for r in np.unique(samples.repetition)]
    if len(reps) < 3:
        raise ValueError(f"the protocol needs >= 3 repetitions (2 to cross-validate), got {reps}")
    return reps


def evaluate_split(samples: SampleSet, test_rep: int, params: TrainParams = TrainParams(),
                   progress: bool = False) -> dict:
    """One split of the protocol: train on every repetition but ``test_rep``, test on ``test_rep``.

    Returns the split's report entry (chosen hyper-parameters, sizes, times in seconds, per-classifier
    :func:`split_metrics`). The classes are those of all of ``samples`` (the subject), so splits can be merged
    by :func:`subject_summary`.
    """
    reps = check_repetitions(samples)
    if test_rep not in reps:
        raise ValueError(f"test repetition {test_rep} not in the samples' repetitions {reps}")
    sampling = params.dataset.sampling
    classes = np.unique(samples.grasp)
    t0 = time.perf_counter()
    train_reps = [r for r in reps if r != test_rep]
    train_all = samples.repetitions(train_reps)
    train = train_all.every(sampling.stride(sampling.train_step_s))
    hyper = train_all.every(sampling.stride(sampling.hyper_step_s))
    test = samples.repetitions([test_rep])
    fit = fit_classifiers(train, hyper, params, progress)
    t1 = time.perf_counter()
    preds = predict_all(fit, test)
    predict_s = time.perf_counter() - t1
    return {"test_repetition": test_rep, "train_repetitions": train_reps, "n_train": len(train),
            "n_hyper": len(hyper), "n_test": len(test), "scales": fit.scales,
            "chosen": {name: c.to_json(fit.search.grid) for name, c in fit.choices.items()},
            "n_factorizations": fit.search.n_factorizations,
            "times_s": {**fit.times_s, "predict": predict_s, "total": time.perf_counter() - t0},
            "classifiers": {name: split_metrics(test, p, classes, params) for name, p in preds.items()}}


def evaluate_samples(samples: SampleSet, params: TrainParams = TrainParams(), progress: bool = False,
                     on_split: Callable[[int, dict], None] | None = None) -> dict:
    """All splits of one subject's samples -> the subject's part of the report (see :func:`subject_summary`).

    In one process, one split after the other (:func:`evaluate_split`); ``gazegrasp evaluate`` runs the same
    splits as separate jobs.
    """
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    reps = check_repetitions(samples)
    splits = []
    for test_rep in tqdm(reps, desc="splits", unit="split", disable=None if progress else True, leave=False):
        split = evaluate_split(samples, test_rep, params, progress)
        splits.append(split)
        if on_split is not None:
            on_split(test_rep, split)
    return subject_summary(splits, np.unique(samples.grasp), params)


def subject_summary(splits: list[dict], classes: np.ndarray, params: TrainParams) -> dict:
    """Average the splits: per classifier accuracy, MER/delay per k, normalized error, summed confusion."""
    out: dict = {"classes": [int(c) for c in classes],
                 "class_names": [GRASPS[c] if 0 <= c < len(GRASPS) else str(c) for c in classes],
                 "splits": splits, "classifiers": {}}
    names = [n for n in CLASSIFIERS if all(n in s["classifiers"] for s in splits)]
    for name in names:
        per = [s["classifiers"][name] for s in splits]
        ne_err = np.array([p["normalized_error"] for p in per], dtype=float)
        with np.errstate(invalid="ignore"):
            ne = np.nanmean(ne_err, axis=0) if np.isfinite(ne_err).any() else ne_err[0]
        out["classifiers"][name] = {
            "accuracy": float(np.mean([p["accuracy"] for p in per])),
            "accuracy_per_split": [p["accuracy"] for p in per],
            "mer": {k: _nanmean([p["mer"][k] for p in per]) for k in per[0]["mer"]},
            "delay_s": {k: _nanmean([p["delay_s"][k] for p in per]) for k in per[0]["delay_s"]},
            "normalized_error": [None if not np.isfinite(v) else float(v) for v in ne],
            "confusion": np.sum([p["confusion"] for p in per], axis=0).tolist(),
        }
    for name in ("EMG", "CNN", "EMG+CNN"):
        chosen = [s["chosen"][name] for s in splits if name in s["chosen"]]
        if chosen:
            out.setdefault("chosen", {})[name] = {
                "per_split": chosen,
                "w_emg": float(np.mean([c.get("w_emg", 1.0) for c in chosen])),
                "w_cnn": float(np.mean([c.get("w_cnn", 0.0) for c in chosen])),
                "grid_edges": sorted({e for c in chosen for e in c["grid_edges"]}),
            }
    if "EMG" in out["classifiers"] and "EMG+CNN" in out["classifiers"]:
        a = row_normalize(np.array(out["classifiers"]["EMG+CNN"]["confusion"]))
        b = row_normalize(np.array(out["classifiers"]["EMG"]["confusion"]))
        out["confusion_difference"] = (a - b).tolist()  # EMG+CNN - EMG, row-normalized
    edges = np.linspace(-1, 1, 2 * params.normalized_error_bins + 1)
    out["normalized_error_centers"] = ((edges[:-1] + edges[1:]) / 2).tolist()
    return out


def _nanmean(values: Sequence[float]) -> float | None:
    v = np.array([np.nan if x is None else x for x in values], float)
    return float(np.nanmean(v)) if np.isfinite(v).any() else None


def build_model(fit: FittedClassifiers, n_channels: int, emg_fs: float, params: TrainParams,
                backbone: str | None, info: dict | None = None) -> GraspModel:
    """A :class:`GraspModel` (EMG+CNN main + EMG-only fallback) from fitted classifiers."""
    main = fit.emg_cnn if fit.emg_cnn is not None else fit.emg
    dims = {"emg": int(fit.emg.X_fit_["emg"].shape[1])}
    if fit.emg_cnn is not None and "cnn" in fit.emg_cnn.X_fit_:
        dims["cnn"] = int(fit.emg_cnn.X_fit_["cnn"].shape[1])
    names = [GRASPS[c] if 0 <= c < len(GRASPS) else str(c) for c in fit.classes]
    settings = {**params.dataset.to_json(), "emg_fs": float(emg_fs), "n_channels": int(n_channels)}
    meta = {"chosen": {k: c.to_json(fit.search.grid) for k, c in fit.choices.items()},
            "grid": fit.search.grid.to_json(), "scaling": vars(params.scaling), "times_s": fit.times_s,
            "baseline_class": fit.baseline_class, **(info or {})}
    return GraspModel(main, fit.emg, fit.classes, names, dims, fit.scales, settings, backbone, meta)


def train_model(recording, params: TrainParams = TrainParams(), fixation_times: np.ndarray | None = None,
                fixation_features: np.ndarray | None = None, backbone: str | None = None,
                repetitions: Sequence[int] | None = None, relabel: bool = True, progress: bool = False,
                samples: SampleSet | None = None, tick_budget: TickBudgetParams = DEFAULT_TICK_BUDGET) -> GraspModel:
    """Train the deployable model of one subject: grid search + EMG+CNN main + EMG-only fallback.

    ``recording``: an :class:`edge.recording.Recording`; visual cue from ``fixation_times`` (K,) s and
    ``fixation_features`` (K, dim) (e.g. :func:`sim_sources.feature_cache.fixation_features` of the detected
    fixations), or EMG-only when None. ``repetitions``: which to train on (default all). ``samples`` may pass
    a prebuilt :class:`SampleSet` of the recording. ``tick_budget``: the most training rows the per-tick EMG
    term may use (:mod:`edge.reduced_set`; ``TickBudgetParams(None)``: all rows, the paper's model).
    """
    t0 = time.perf_counter()
    if samples is None:
        samples = recording_samples(recording, params.dataset, relabel, fixation_times, fixation_features)
    t_samples = time.perf_counter() - t0
    if repetitions is not None:
        samples = samples.repetitions(repetitions)
    sampling = params.dataset.sampling
    train = samples.every(sampling.stride(sampling.train_step_s))
    hyper = samples.every(sampling.stride(sampling.hyper_step_s))
    fit = fit_classifiers(train, hyper, params, progress)
    info = {"subject": recording.subject, "repetitions": sorted(int(r) for r in np.unique(samples.repetition)),
            "n_train": len(train), "n_hyper": len(hyper), "samples_s": t_samples,
            "train_total_s": time.perf_counter() - t0}
    model = build_model(fit, recording.n_channels, recording.emg_fs, params, backbone, info)
    t1 = time.perf_counter()
    model.tick_terms = tick_terms({"main": model.main, "fallback": model.fallback}, tick_budget)
    model.info["tick_budget"] = {"rows": tick_budget.rows, "reduce_s": time.perf_counter() - t1,
                                 **{name: {"rows": len(t.basis), "source_rows": t.source_rows,
                                           "fit_rel_rmse": t.fit_rel_rmse} for name, t in model.tick_terms.items()}}
    known = samples.take(np.flatnonzero(np.isin(samples.grasp, model.class_ids)))
    model.holdout = held_back(known, sampling.stride(sampling.train_step_s))
    model.info["holdout"] = {"rows": len(model.holdout), "rule": HELD_BACK_RULE}
    validate(model)
    return model


#: the most held-back calibration windows a model file carries (the adaptation guard's set; ~40 kB at 12 channels)
HELD_BACK_ROWS = 400
HELD_BACK_RULE = "ticks half a training step after the training rows (never trained on), evenly spaced"


def held_back(samples: SampleSet, stride: int, rows: int = HELD_BACK_ROWS) -> HeldBack:
    """The guard set of :mod:`edge.adaptation` (:class:`edge.model_io.HeldBack`): of the calibration samples on
    the ticks half a training step after the training rows (``tick % stride == stride // 2``: never trained on),
    at most ``rows`` evenly spaced in time, so every class and repetition keeps its share. ``stride``: ticks per
    training step (10 at 100 ms / 10 ms)."""
    off = samples.take(np.flatnonzero(samples.tick % stride == stride // 2)) if stride > 1 else samples
    if len(off) > rows:
        off = off.take(np.floor((np.arange(rows) + 0.5) * len(off) / rows).astype(np.int64))
    used = np.unique(off.visual_index[off.visual_index >= 0])
    remap = np.full(len(off.visual_table) + 1, -1, np.int64)
    remap[used] = np.arange(len(used))
    table = off.visual_table[used] if len(used) else np.zeros((0, 0), np.float32)
    return HeldBack(off.emg, off.grasp, np.where(off.visual_index >= 0, remap[off.visual_index], -1), table)
