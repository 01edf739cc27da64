"""EMG-only evaluation on real "one file per repetition x class" recordings: the paper's method beside the field's
standard pipelines, in one run, on the split the dataset's authors use (pure: arrays in, report dicts out).

Windows (:class:`WindowParams`): 200 ms every 50 ms by default, inside each file (a file is a segment: no
window, filter state or metric crosses a file boundary). Window k of a file of T samples ends at sample
``n + k * step`` (exclusive, ``n``/``step`` the window/step in samples, rounded), while it fits: LibEMG's own
``get_windows``, so every method sees the same windows. The label of a window is its file's class.

Methods (:data:`METHODS`):
- ``gazegrasp``: the paper's EMG path as the online front end computes it (:mod:`edge.frontend`): causal
  powerline notch over the file, then the mDWT of each window (:func:`edge.mdwt.mdwt_batch`, the offline twin
  of :class:`edge.mdwt.MdwtStream`; tested equal to the online front end fed the file in chunks), then
  exp-chi2 KRLS with the per-cue scaling and grid search of :func:`edge.evaluation.fit_classifiers`
  (hyper-parameters by cross-validation on the training files only, one fold per training repetition);
- ``HTD|LS4|TDPSD + LDA|SVM``: LibEMG's standard pipelines, features :mod:`edge.td_features` on the raw
  windows (LibEMG filters nothing by default), classifiers :class:`edge.lda.LDAClassifier` (scikit-learn's LDA,
  ported) and scikit-learn's ``SVC(kernel="linear", probability=True, random_state=0)`` predicted by the
  argmax of its probabilities, as ``libemg.emg_predictor.EMGClassifier('SVM')`` does (scikit-learn: the
  ``baselines`` extra; without it the SVM pipelines are reported as skipped).

Cross-validation groups: one fold per training repetition (the ``rep`` of the file name; with several training
sessions a repetition is the (session, rep) pair). With a single training repetition (e.g. CIIL's minimal
training set), each file is cut into :attr:`RealEvalParams.cv_blocks` contiguous blocks of windows and the
blocks are the folds (windows of neighbouring blocks overlap by up to one window: a documented, mild leak that
affects only the choice of hyper-parameters, never the test).

Envelope data (``kind == "envelope"``, e.g. unibo-inail: the rectified, smoothed output of the electrodes, not
raw EMG) is refused by :func:`check_raw` with one line: the mDWT of a signal whose power lies below 5 Hz, and
sign-change counts (ZC, SSC) of a never-negative signal, carry no information this comparison is about.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from edge.datasets import DatasetParams, SampleSet
from edge.evaluation import ScalingParams, TrainParams, build_model, fit_classifiers, predict_all
from edge.frontend import FrontEndParams
from edge.lda import LDAClassifier
from edge.mdwt import mdwt_batch
from edge.metrics import confusion_matrix
from edge.model_selection import GridSpec
from edge.powerline import causal_powerline
from edge.td_features import group_features, windows_at

METHOD = "gazegrasp"
BASELINES = ("HTD+LDA", "HTD+SVM", "LS4+LDA", "LS4+SVM", "TDPSD+LDA", "TDPSD+SVM")
METHODS = (METHOD, *BASELINES)
#: the baseline the wins/ties/losses are counted against first (the pipeline users pick most)
REFERENCE_BASELINE = "HTD+LDA"


class RealEvalError(ValueError):
    """The evaluation cannot run as asked (envelope data, a class missing from training, too few windows)."""


@dataclass(frozen=True)
class WindowParams:
    """Analysis windows: length and step in seconds (LibEMG's ``parse_windows(200, 50)`` at 1 kHz)."""

    window_s: float = 0.2
    step_s: float = 0.05

    def lengths(self, fs: float) -> tuple[int, int]:
        """(window, step) in samples at ``fs`` Hz (rounded; both >= 1)."""
        n, step = int(round(self.window_s * fs)), int(round(self.step_s * fs))
        if n < 3 or step < 1:
            raise RealEvalError(f"windows of {self.window_s} s every {self.step_s} s at {fs} Hz are {n} and {step} "
                                "samples: need a window of >= 3 samples and a step of >= 1")
        return n, step


def window_ends(n_samples: int, fs: float, params: WindowParams = WindowParams()) -> np.ndarray:
    """Exclusive end indices (K,) of the windows inside a file of ``n_samples`` samples (module doc)."""
    n, step = params.lengths(fs)
    if n_samples < n:
        return np.zeros(0, np.int64)
    return np.arange(n, n_samples + 1, step, dtype=np.int64)


def default_grid() -> GridSpec:
    """The paper's EMG grid (lambda 2^-14..2^-4, gamma_chi2 2^-14..2^-8), EMG cue only."""
    g = GridSpec()
    return GridSpec(lams=g.lams, gammas=g.gammas[:1], weights=(1.0,), cues=g.cues[:1])


@dataclass(frozen=True)
class RealEvalParams:
    """Everything that changes the numbers. ``frontend``: the method's powerline notch and mDWT (its window is
    set to ``windows.window_s``); ``hyper_max``: at most this many training windows (evenly spread) serve the
    grid search (the paper sub-samples its hyper-parameter set too); ``tie_points``: a difference of accuracy
    below this many points counts as a tie."""

    windows: WindowParams = field(default_factory=WindowParams)
    frontend: FrontEndParams = field(default_factory=FrontEndParams)
    grid: GridSpec = field(default_factory=default_grid)
    scaling: ScalingParams = field(default_factory=ScalingParams)
    methods: tuple[str, ...] = METHODS
    hyper_max: int = 4000
    cv_blocks: int = 3
    tie_points: float = 0.5

    def __post_init__(self) -> None:
        unknown = [m for m in self.methods if m not in METHODS]
        if unknown:
            raise RealEvalError(f"unknown method(s) {unknown}; expected some of {', '.join(METHODS)}")

    def method_frontend(self) -> FrontEndParams:
        """The front end of the method with its mDWT window = the evaluation window."""
        return replace(self.frontend, mdwt=replace(self.frontend.mdwt, window_s=self.windows.window_s))

    def train_params(self) -> TrainParams:
        return TrainParams(grid=self.grid, dataset=DatasetParams(frontend=self.method_frontend()),
                           scaling=self.scaling)

    def to_json(self) -> dict:
        return {"windows": asdict(self.windows), "frontend": asdict(self.method_frontend()),
                "grid": self.grid.to_json(), "scaling": asdict(self.scaling), "methods": list(self.methods),
                "hyper_max": self.hyper_max, "cv_blocks": self.cv_blocks, "tie_points": self.tie_points}


@dataclass(frozen=True)
class LabelledSegment:
    """One file: ``emg`` (T, C) volts (or counts x scale), its class index into the subject's class list, its
    CV group (the repetition key) and its name (relative path, for reports)."""

    emg: np.ndarray
    label: int
    group: str
    name: str


def check_raw(kind: str) -> None:
    """Raise :class:`RealEvalError` unless ``kind`` is "raw" (module doc: envelope data is refused)."""
    if kind != "raw":
        raise RealEvalError(f"the data are an EMG {kind} (rectified, smoothed), not raw EMG: the mDWT and the "
                            "sign-change features (ZC, SSC) of every method compared here are meaningless on it, so "
                            "evaluate refuses it")


def method_features(emg: np.ndarray, fs: float, ends: np.ndarray, frontend: FrontEndParams) -> np.ndarray:
    """The method's features of one file: causal powerline notch, then the mDWT of the windows ending at ``ends``
    -> (K, bands*C) float64 (what :class:`edge.frontend.FrontEnd` computes online for the file as a segment)."""
    y = causal_powerline(np.asarray(emg, dtype=np.float64), fs, frontend.powerline)
    if len(ends) == 0:
        return np.zeros((0, frontend.mdwt.n_bands() * y.shape[1]))
    return mdwt_batch(y, ends, frontend.mdwt.window_len(fs), frontend.mdwt)


def _kinds(methods: Sequence[str]) -> list[str]:
    out = []
    for m in methods:
        kind = "mdwt" if m == METHOD else m.split("+")[0]
        if kind not in out:
            out.append(kind)
    return out


@dataclass
class FeatureTable:
    """Windows of a set of files: features per kind ("mdwt", "HTD", ...) (n, d), class index (n,), CV group index
    (n,), file index (n,), window position within its file (n,)."""

    features: dict[str, np.ndarray]
    label: np.ndarray
    group: np.ndarray
    file: np.ndarray
    position: np.ndarray
    group_names: list[str]
    file_names: list[str]


def feature_table(segments: Sequence[LabelledSegment], fs: float, params: RealEvalParams,
                  kinds: Sequence[str]) -> FeatureTable:
    """Features of every window of every file (files stay separate: :func:`window_ends` per file)."""
    n, _ = params.windows.lengths(fs)
    frontend = params.method_frontend()
    feats: dict[str, list[np.ndarray]] = {k: [] for k in kinds}
    labels, groups, files, positions = [], [], [], []
    group_names: list[str] = []
    for i, seg in enumerate(segments):
        ends = window_ends(len(seg.emg), fs, params.windows)
        if len(ends) == 0:
            continue
        for k in kinds:
            if k == "mdwt":
                feats[k].append(method_features(seg.emg, fs, ends, frontend))
            else:
                feats[k].append(group_features(k, windows_at(np.asarray(seg.emg, np.float64), ends, n)))
        if seg.group not in group_names:
            group_names.append(seg.group)
        labels.append(np.full(len(ends), seg.label, np.int64))
        groups.append(np.full(len(ends), group_names.index(seg.group), np.int64))
        files.append(np.full(len(ends), i, np.int64))
        positions.append(np.arange(len(ends), dtype=np.int64))

    def cat(parts: list[np.ndarray], width: int = 0) -> np.ndarray:
        return np.concatenate(parts) if parts else np.zeros((0, width) if width else 0)

    return FeatureTable({k: cat(v, 1) for k, v in feats.items()}, cat(labels).astype(np.int64),
                        cat(groups).astype(np.int64), cat(files).astype(np.int64), cat(positions).astype(np.int64),
                        group_names, [s.name for s in segments])


def cv_groups(table: FeatureTable, blocks: int) -> np.ndarray:
    """The CV fold of each training window (module doc): the repetition, or blocks within each file."""
    if len(np.unique(table.group)) >= 2:
        return table.group
    out = np.zeros(len(table.label), np.int64)
    for f in np.unique(table.file):
        idx = np.flatnonzero(table.file == f)
        out[idx] = (np.arange(len(idx)) * blocks) // max(len(idx), 1)
    return out


def sample_set(emg: np.ndarray, label: np.ndarray, group: np.ndarray, file: np.ndarray) -> SampleSet:
    """The windows as an EMG-only :class:`edge.datasets.SampleSet` (what :mod:`edge.evaluation` fits on)."""
    n = len(label)
    return SampleSet(t=np.arange(n, dtype=np.float64), tick=np.arange(n, dtype=np.int64),
                     emg=np.asarray(emg, np.float32), grasp=np.asarray(label, np.int64),
                     repetition=np.asarray(group, np.int64), segment=np.asarray(file, np.int64),
                     visual_index=np.full(n, -1, np.int64), visual_table=np.zeros((0, 0), np.float32))


def fit_method(train: FeatureTable, params: RealEvalParams, progress: bool = False):
    """Grid search (CV on ``train`` only) and KRLS fit of the method -> :class:`edge.evaluation.FittedClassifiers`."""
    groups = cv_groups(train, params.cv_blocks)
    if len(np.unique(groups)) < 2:
        raise RealEvalError("cross-validation needs >= 2 groups of training windows")
    samples = sample_set(train.features["mdwt"], train.label, groups, train.file)
    hyper = samples
    if len(samples) > params.hyper_max:
        hyper = samples.take(np.unique(np.linspace(0, len(samples) - 1, params.hyper_max).astype(np.int64)))
    return fit_classifiers(samples, hyper, params.train_params(), progress)


def _svm():
    try:
        # imported here, not at the top: an optional extra (baselines)
        from sklearn.svm import SVC
    except ImportError:
        return None
    return SVC(kernel="linear", probability=True, random_state=0)


def _fit_predict_baseline(method: str, train: FeatureTable, test: FeatureTable) -> tuple[np.ndarray | None, str]:
    kind, clf_name = method.split("+")
    x_tr, x_te = train.features[kind], test.features[kind]
    if not (np.isfinite(x_tr).all() and np.isfinite(x_te).all()):
        bad = "training" if not np.isfinite(x_tr).all() else "test"
        return None, f"{kind} features of some {bad} windows are not finite (a flat or all-zero window)"
    if clf_name == "LDA":
        return LDAClassifier().fit(x_tr, train.label).predict(x_te), ""
    svm = _svm()
    if svm is None:
        return None, "scikit-learn is not installed (pip install 'gazegrasp[baselines]')"
    with warnings.catch_warnings():  # scikit-learn 1.9 deprecates probability=True; LibEMG 2.0.3 uses it
        warnings.simplefilter("ignore", FutureWarning)
        svm.fit(x_tr, train.label)
        return svm.classes_[np.argmax(svm.predict_proba(x_te), axis=1)], ""


def evaluate_subject(train_segments: Sequence[LabelledSegment], test_segments: Sequence[LabelledSegment],
                     fs: float, n_classes: int, params: RealEvalParams = RealEvalParams(),
                     progress: bool = False) -> dict:
    """Every method of ``params.methods`` trained on ``train_segments`` and tested on ``test_segments``.

    Returns {"n_train", "n_test", "n_train_files", "n_test_files", "methods": {name: {"accuracy",
    "confusion" (n_classes x n_classes counts, rows true), "seconds"} | {"skipped": reason}}, "chosen":
    {lambda, gamma_emg, cv_accuracy, grid_edges, scale}, "timing_s"}.
    """
    t0 = time.perf_counter()
    kinds = _kinds(params.methods)
    train = feature_table(train_segments, fs, params, kinds)
    test = feature_table(test_segments, fs, params, kinds)
    t_feat = time.perf_counter() - t0
    if len(train.label) == 0 or len(test.label) == 0:
        raise RealEvalError(f"no {'training' if len(train.label) == 0 else 'test'} windows: files shorter than the "
                            f"{params.windows.window_s} s window?")
    missing = sorted(set(np.unique(test.label).tolist()) - set(np.unique(train.label).tolist()))
    if missing:
        raise RealEvalError(f"test class index(es) {missing} absent from the training windows")
    classes = np.arange(n_classes)
    out: dict = {"n_train": int(len(train.label)), "n_test": int(len(test.label)),
                 "n_train_files": len(train_segments), "n_test_files": len(test_segments), "methods": {}}
    for m in params.methods:
        t1 = time.perf_counter()
        if m == METHOD:
            fit = fit_method(train, params, progress)
            pred = predict_all(fit, sample_set(test.features["mdwt"], test.label, test.group, test.file))["EMG"]
            c = fit.choices["EMG"]
            out["chosen"] = {**c.to_json(fit.search.grid), "scale": fit.scales["emg"],
                             "cv_groups": int(len(np.unique(cv_groups(train, params.cv_blocks))))}
            reason = ""
        else:
            pred, reason = _fit_predict_baseline(m, train, test)
        if pred is None:
            out["methods"][m] = {"skipped": reason}
            continue
        out["methods"][m] = {"accuracy": float(np.mean(pred == test.label)),
                             "confusion": confusion_matrix(test.label, pred, classes).tolist(),
                             "seconds": time.perf_counter() - t1}
    out["timing_s"] = {"features": t_feat, "total": time.perf_counter() - t0}
    return out


def summarize(subjects: dict[str, dict], params: RealEvalParams = RealEvalParams()) -> dict:
    """Across subjects: per method mean / median / worst (subject and accuracy) / n; the method's
    wins / ties / losses (a tie: within ``params.tie_points``) and mean difference against each baseline; summed
    confusion per method."""
    methods = [m for m in params.methods if any("accuracy" in s["methods"].get(m, {}) for s in subjects.values())]
    out: dict = {"methods": {}, "versus": {}}
    for m in methods:
        acc = {sid: s["methods"][m]["accuracy"] for sid, s in subjects.items() if "accuracy" in s["methods"].get(m, {})}
        worst = min(acc, key=acc.get)
        out["methods"][m] = {"mean": float(np.mean(list(acc.values()))), "median": float(np.median(list(acc.values()))),
                             "worst": acc[worst], "worst_subject": worst, "n": len(acc),
                             "confusion": np.sum([subjects[s]["methods"][m]["confusion"] for s in acc],
                                                 axis=0).tolist()}
    if METHOD in methods:
        tol = params.tie_points / 100.0
        for b in (m for m in methods if m != METHOD):
            diffs = [s["methods"][METHOD]["accuracy"] - s["methods"][b]["accuracy"] for s in subjects.values()
                     if "accuracy" in s["methods"].get(b, {}) and "accuracy" in s["methods"].get(METHOD, {})]
            out["versus"][b] = {"wins": int(sum(d > tol for d in diffs)),
                                "ties": int(sum(abs(d) <= tol for d in diffs)),
                                "losses": int(sum(d < -tol for d in diffs)),
                                "mean_difference": float(np.mean(diffs)) if diffs else None, "n": len(diffs)}
    return out


def train_method_model(segments: Sequence[LabelledSegment], fs: float, n_channels: int, class_names: Sequence[str],
                       params: RealEvalParams = RealEvalParams(), info: dict | None = None, progress: bool = False):
    """The deployable EMG-only :class:`edge.model_io.GraspModel` of the method, trained on ``segments``.

    Class ids are the indices into ``class_names`` (the dataset's classes in order); ``feature_settings`` carry
    the dataset's rate and channel count and the front end (notch, mDWT window / wavelet / levels) that
    :func:`edge.frontend.config_from_json` rebuilds for the online front end. Main = fallback (no visual cue).
    """
    table = feature_table(segments, fs, params, ["mdwt"])
    if len(table.label) == 0:
        raise RealEvalError(f"no training windows: files shorter than the {params.windows.window_s} s window?")
    fit = fit_method(table, params, progress)
    model = build_model(fit, n_channels, fs, params.train_params(), None,
                        {"real": True, "n_train": int(len(table.label)), "n_train_files": len(segments),
                         "windows": asdict(params.windows), **(info or {})})
    model.class_names = [str(class_names[c]) for c in fit.classes]
    return model
