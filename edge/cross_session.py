"""Cross-session evaluation: a model trained on one session (day, band position, posture) tested on each later
session, statically (``none``) and after few-shot recalibration (``recalibrate``) — the decay curve and what the
update buys (pure: labelled files in, report dicts out).

Per subject: the method (the paper's mDWT + exp-chi2 KRLS, hyper-parameters by cross-validation on the training
session: :func:`edge.real_evaluation.fit_method`) and the Hudgins+LDA baseline (:mod:`edge.td_features`,
:class:`edge.lda.LDAClassifier`) are trained on the training session's files. Each test session's files are split
by repetition: the first K repetitions (natural order of the file names' ``rep``) are the recalibration set, the
others are scored, and every strategy is scored on the same windows:

- ``none``: the training-session models as they are;
- ``recalibrate``: the KRLS updated with the K repetitions' windows by :class:`edge.recalibration.
  IncrementalKRLS` (block Cholesky step, same hyper-parameters, ridge and feature scale; each test session starts
  from the training-session model, updates are not chained), and the LDA refit on the union of the training
  windows and the K repetitions' (an LDA has no cheaper exact update worth having: its fit is one pass);
- ``unsupervised``: the same K repetitions' windows *without their labels*: each is pseudo-labelled by the
  training-session model where it is confident (KRLS: top-1 minus top-2 score >= ``unsup_margin``, the fusion
  peer's ``--adapt confidence`` rule of :func:`edge.adaptation.pseudo_label`; LDA: posterior >= ``unsup_posterior``)
  and the model is updated with those rows exactly as ``recalibrate`` does. Reported beside the accuracy: how many
  windows were taken and the pseudo-labels' precision (the files' labels are known here, never used to choose).

The training session's own point of the curve is the cross-validated accuracy on it (one fold per training
repetition: the grid search's for the KRLS, the same folds for the LDA). Windows, features and folds are those
of :mod:`edge.real_evaluation` (files are segments; nothing crosses a file boundary).
"""

from __future__ import annotations

import copy
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np

from edge.lda import LDAClassifier
from edge.real_evaluation import (
    LabelledSegment,
    RealEvalError,
    RealEvalParams,
    cv_groups,
    feature_table,
    fit_method,
)
from edge.recalibration import IncrementalKRLS

ADAPT = ("none", "recalibrate", "unsupervised")
METHOD = "gazegrasp"
BASELINE = "HTD+LDA"


@dataclass(frozen=True)
class CrossSessionParams:
    """``adapt``: strategies to score; ``reps``: K, the recalibration repetitions of each test session;
    ``budget``: the recalibrated KRLS's row budget (None: unbounded); ``real``: windows, front end, grid;
    ``unsup_margin`` (KRLS score units) / ``unsup_posterior`` (LDA): the confidence of an ``unsupervised`` row."""

    real: RealEvalParams = field(default_factory=lambda: RealEvalParams(methods=(METHOD, BASELINE)))
    adapt: tuple[str, ...] = ("none", "recalibrate")
    reps: int = 1
    budget: int | None = None
    unsup_margin: float = 1.0
    unsup_posterior: float = 0.9

    def __post_init__(self) -> None:
        bad = [a for a in self.adapt if a not in ADAPT]
        if bad or not self.adapt:
            raise RealEvalError(f"unknown adaptation strategy {bad}; expected some of {', '.join(ADAPT)}")
        if int(self.reps) < 1:
            raise RealEvalError(f"the recalibration repetitions must be >= 1, got {self.reps}")

    def to_json(self) -> dict:
        return {"real": self.real.to_json(), "adapt": list(self.adapt), "reps": int(self.reps),
                "budget": self.budget, "unsup_margin": self.unsup_margin, "unsup_posterior": self.unsup_posterior}


def natural_key(v: str) -> tuple:
    return (0, int(v), "") if str(v).lstrip("-").isdigit() else (1, 0, str(v))


def _lda_cv(x: np.ndarray, y: np.ndarray, groups: np.ndarray) -> float:
    """Mean fold accuracy of the LDA over ``groups`` (each fold tested once, trained on the others)."""
    accs = []
    for g in np.unique(groups):
        test = groups == g
        if len(np.unique(y[~test])) < 2:
            continue
        accs.append(float(np.mean(LDAClassifier().fit(x[~test], y[~test]).predict(x[test]) == y[test])))
    return float(np.mean(accs)) if accs else float("nan")


def evaluate_subject_sessions(train_segments: Sequence[LabelledSegment],
                              sessions: Mapping[str, Sequence[LabelledSegment]], fs: float,
                              params: CrossSessionParams = CrossSessionParams()) -> dict:
    """One subject: train on ``train_segments``, test every session of ``sessions`` (name -> files, each file's
    ``group`` its repetition) with every strategy (module doc).

    Returns {"train": {"n", "cv": {method: accuracy}, "chosen"}, "sessions": {name: {"reps_update", "reps_scored",
    "n_update", "n_scored", "update_s", "accuracy": {strategy: {method: accuracy}}}}}.
    """
    real = params.real
    kinds = ["mdwt", "HTD"]
    train = feature_table(train_segments, fs, real, kinds)
    if len(train.label) == 0:
        raise RealEvalError("no training windows: files shorter than the window?")
    fit = fit_method(train, real)
    scale = np.float32(fit.scales["emg"])
    updating = {"recalibrate", "unsupervised"} & set(params.adapt)
    state = IncrementalKRLS.from_classifier(fit.emg, params.budget) if updating else None
    lda = LDAClassifier().fit(train.features["HTD"], train.label)
    groups = cv_groups(train, real.cv_blocks)
    out: dict = {"train": {"n": int(len(train.label)),
                           "cv": {METHOD: float(fit.choices["EMG"].score),
                                  BASELINE: _lda_cv(train.features["HTD"], train.label, groups)},
                           "chosen": {**fit.choices["EMG"].to_json(fit.search.grid), "scale": float(scale)}},
                 "sessions": {}}
    for name, segs in sessions.items():
        reps = sorted({s.group for s in segs}, key=natural_key)
        if len(reps) <= params.reps:
            raise RealEvalError(f"session {name!r} has {len(reps)} repetition(s) ({', '.join(reps)}): need more than "
                                f"the {params.reps} used to recalibrate, so that some are scored")
        first = set(reps[:params.reps])
        table = feature_table(segs, fs, real, kinds)
        upd = np.isin(np.asarray(table.group_names + [""])[table.group], list(first))
        if not upd.any() or upd.all():
            raise RealEvalError(f"session {name!r}: no windows to {'update with' if not upd.any() else 'score'}")
        x_te = {"emg": (table.features["mdwt"][~upd] * scale).astype(np.float32)}
        y_te = table.label[~upd]
        h_te = table.features["HTD"][~upd]
        acc: dict = {}
        res = {"reps_update": sorted(first, key=natural_key), "reps_scored": reps[params.reps:],
               "n_update": int(upd.sum()), "n_scored": int((~upd).sum()), "accuracy": acc}
        if "none" in params.adapt:
            acc["none"] = {METHOD: float(np.mean(fit.emg.predict(x_te) == y_te)),
                           BASELINE: float(np.mean(lda.predict(h_te) == y_te))}
        if "recalibrate" in params.adapt:
            t0 = time.perf_counter()
            inc = copy.deepcopy(state)
            inc.partial_fit({"emg": (table.features["mdwt"][upd] * scale).astype(np.float32)}, table.label[upd])
            res["update_s"] = time.perf_counter() - t0
            res["dropped"] = inc.last_update_["dropped"]
            lda_u = LDAClassifier().fit(np.concatenate([train.features["HTD"], table.features["HTD"][upd]]),
                                        np.concatenate([train.label, table.label[upd]]))
            acc["recalibrate"] = {METHOD: float(np.mean(inc.predict(x_te) == y_te)),
                                  BASELINE: float(np.mean(lda_u.predict(h_te) == y_te))}
        if "unsupervised" in params.adapt:
            x_up = (table.features["mdwt"][upd] * scale).astype(np.float32)
            acc["unsupervised"], res["unsupervised"] = _unsupervised(
                fit.emg, state, lda, train, x_up, table.features["HTD"][upd], table.label[upd], x_te, h_te, y_te,
                params)
        out["sessions"][name] = res
    return out


def _confident(scores: np.ndarray, classes: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """(pseudo-labels (n,), taken (n,) bool): argmax where top-1 minus top-2 of ``scores`` (n, C) >= threshold."""
    top2 = np.partition(scores, -2, axis=1)[:, -2:] if scores.shape[1] > 1 else np.c_[scores, scores - np.inf]
    return classes[np.argmax(scores, axis=1)], (top2[:, 1] - top2[:, 0]) >= threshold


def _unsupervised(krls, state, lda, train, x_up, h_up, y_up, x_te, h_te, y_te, params) -> tuple[dict, dict]:
    """``unsupervised``: accuracy per method after updating with the confident pseudo-labelled update windows,
    and per method the rows taken and their precision against the (unused) true labels."""
    acc, info = {}, {}
    labels, take = _confident(krls.decision_function({"emg": x_up}), np.asarray(krls.classes_), params.unsup_margin)
    inc = copy.deepcopy(state)
    if take.any():
        inc.partial_fit({"emg": x_up[take]}, labels[take])
    acc[METHOD] = float(np.mean(inc.predict(x_te) == y_te))
    info[METHOD] = {"taken": int(take.sum()), "of": int(len(take)),
                    "precision": float(np.mean(labels[take] == y_up[take])) if take.any() else None}
    d = lda.decision_function(h_up)
    post = np.exp(d - d.max(axis=1, keepdims=True))
    post /= post.sum(axis=1, keepdims=True)
    l_lda = lda.classes_[np.argmax(post, axis=1)]
    t_lda = post.max(axis=1) >= params.unsup_posterior
    lda_u = LDAClassifier().fit(np.concatenate([train.features["HTD"], h_up[t_lda]]),
                                np.concatenate([train.label, l_lda[t_lda]])) if t_lda.any() else lda
    acc[BASELINE] = float(np.mean(lda_u.predict(h_te) == y_te))
    info[BASELINE] = {"taken": int(t_lda.sum()), "of": int(len(t_lda)),
                      "precision": float(np.mean(l_lda[t_lda] == y_up[t_lda])) if t_lda.any() else None}
    return acc, info


def summarize_sessions(subjects: Mapping[str, dict], params: CrossSessionParams = CrossSessionParams()) -> dict:
    """Across subjects: the decay curve (per session, strategy and method: mean over subjects), and per strategy
    and method over all later sessions: the mean of subjects, the gap to ``none`` (mean, worst subject), and the
    fraction recovered of what ``none`` loses from the training session (its CV accuracy) to the later ones."""
    names: list[str] = []
    for s in subjects.values():
        names += [n for n in s["sessions"] if n not in names]
    methods = (METHOD, BASELINE)
    curve = {a: {m: {} for m in methods} for a in params.adapt}
    for n in names:
        for a in params.adapt:
            for m in methods:
                vals = [s["sessions"][n]["accuracy"][a][m] for s in subjects.values() if n in s["sessions"]]
                curve[a][m][n] = float(np.mean(vals))
    train_cv = {m: float(np.nanmean([s["train"]["cv"][m] for s in subjects.values()])) for m in methods}
    per_subject = {a: {m: {sid: float(np.mean([v["accuracy"][a][m] for v in s["sessions"].values()]))
                           for sid, s in subjects.items()} for m in methods} for a in params.adapt}
    overall: dict = {}
    for a in params.adapt:
        overall[a] = {}
        for m in methods:
            subj = per_subject[a][m]
            entry = {"mean": float(np.mean(list(subj.values()))), "per_subject": subj}
            if a != "none" and "none" in params.adapt:
                base = per_subject["none"][m]
                gaps = {sid: subj[sid] - base[sid] for sid in subj}
                worst = min(gaps, key=gaps.get)
                lost = train_cv[m] - float(np.mean(list(base.values())))
                entry.update({"gap_mean": float(np.mean(list(gaps.values()))), "gap_worst": gaps[worst],
                              "gap_worst_subject": worst, "static_loss": lost,
                              "recovered_fraction": float(np.mean(list(gaps.values())) / lost) if lost > 0 else None})
            overall[a][m] = entry
    return {"sessions": names, "train_cv": train_cv, "curve": curve, "overall": overall}
