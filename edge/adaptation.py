"""Unsupervised adaptation during use: pseudo-labels from the running model, a bounded update, an accuracy guard.

Pure and deterministic (no threads, no clocks of its own: times are the ticks' ``t``, seconds). The fusion peer's
``--adapt`` runs it on a worker thread (:mod:`peers.runtime.adaptation`); ``benchmarks/bench_adaptation.py`` runs
the same objects offline.

**The pseudo-label rule** (:func:`pseudo_label`). Of every tick on the training grid (one per ``step_s``, 100 ms,
the step training rows are taken at), the EMG-only opinion is the fallback classifier's scores (``emg_scores``),
its decision ``e`` their argmax and its margin the top-1 minus the top-2 score (KRLS targets are +-1, so a margin
lies in [0, ~2]).

- ``e`` is rest (``rest_class``): a rest row when the margin is at least ``margin``, for both sources. Vision has
  no opinion about rest: the fixation's feature is held through the rest that follows the grasp, so the object
  in view says which grasp, not whether the hand is moving.
- ``source="confidence"``: a grasp row when the margin is at least ``margin`` (EMG confidence alone).
- ``source="vision"``: a grasp row when a fixation's feature is held and the visual cue's opinion agrees with
  ``e``. The visual opinion is the best *grasp* (rest excluded) of the visual term of the main classifier's
  scores, ``w_cnn k_rbf(v, V) @ alpha`` (``cnn_scores``: :attr:`edge.online_predictor.OnlinePredictor.
  visual_scores`, computed once per fixation): "the fixation's object implies this grasp". A caller without it
  may pass the main (EMG+CNN) scores instead (``main_scores``), whose best grasp is then the visual opinion
  (weaker: it contains the EMG opinion). The EMG margin must be at least ``vision_margin`` (default 0.5,
  half the confidence source's 1.0: on the synthetic stream of ``benchmarks/bench_adaptation.py`` agreement alone,
  0, accepted onset and offset ticks whose true label is rest: 79 % precision against 98 % at 0.5).

A row holds the tick's raw mDWT vector, the held visual feature (if any: the EMG+CNN main learns only rows that
hold one, as in training; the EMG-only fallback learns all) and the pseudo-label.

**Bounds** (:class:`Adapter`). At most one row per ``step_s``; at most ``max_rows_per_min`` accepted rows in any
60 s of ``t`` (beyond: ``refused_rate``, counted); at most ``max_pending`` rows waiting for an update (beyond:
``refused_flood``, counted: an updater that cannot keep up is never handed an unbounded batch). An update is due
(:meth:`Adapter.ready`) from ``min_rows`` pending rows; :meth:`Adapter.take` hands them over as a
:class:`edge.datasets.SampleSet` for :class:`edge.recalibration.ModelRecalibrator` (the exact block-Cholesky
update; ``budget`` bounds the stored rows per classifier by its eviction rule).

**The guard** (:func:`guard`). An update is kept only if its accuracy on a held-back set of calibration windows
is not below the running model's by more than ``guard_tolerance`` points. The set is the model file's
``holdout`` (:func:`edge.evaluation.held_back`: windows half a training step after the training rows, never
trained on); a model without one (trained before it was kept) is guarded by at most 400 of its own stored
EMG-only training rows with their training labels, evenly spaced (:func:`guard_set`; reported as
``"training_rows"``: a weaker check, training accuracy, but it catches an update that breaks what the model
knew). Both are scored as the fusion peer predicts (:class:`edge.online_predictor.OnlinePredictor`: EMG+CNN with
the window's held feature, else EMG-only). A refused update leaves the running model and the update state as
they were (:meth:`ModelUpdater.update`).
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass, field, fields, replace

import numpy as np

from edge.datasets import SampleSet
from edge.factorization import NotPositiveDefinite
from edge.model_io import GraspModel, HeldBack
from edge.online_predictor import OnlinePredictor
from edge.recalibration import ModelRecalibrator, RecalibrationError

SOURCES = ("vision", "confidence")
#: the rate bound's window, s
RATE_WINDOW_S = 60.0
#: rows of a guard set taken from the model's own training rows (a model without a held-back set)
GUARD_TRAINING_ROWS = 400
#: tick times are sums of float steps: a tick this close to the next due time is due
_TIME_SLACK_S = 1e-6


class AdaptationError(ValueError):
    """Adaptation parameters or a model that cannot be adapted as asked."""


@dataclass(frozen=True)
class AdaptationParams:
    """``source``: "vision" | "confidence" (module doc); ``margin``: EMG-only top-1 minus top-2 score for a
    confident row (KRLS score units, [0, ~2]); ``vision_margin``: the same for a vision-confirmed grasp row;
    ``step_s``: at most one row per step (s; the training step); ``min_rows``: rows per update;
    ``max_rows_per_min``: rate bound (accepted rows in any 60 s); ``max_pending``: flood bound (rows waiting);
    ``budget``: stored rows per classifier (None: unbounded; :class:`edge.recalibration.IncrementalKRLS`);
    ``guard_tolerance``: points of held-back accuracy an update may lose; ``rest_class``: the rest class id."""

    source: str = "vision"
    margin: float = 1.0
    vision_margin: float = 0.5
    step_s: float = 0.1
    min_rows: int = 100
    max_rows_per_min: int = 300
    max_pending: int = 600
    budget: int | None = None
    guard_tolerance: float = 1.0
    rest_class: int = 0

    def __post_init__(self) -> None:
        if self.source not in SOURCES:
            raise AdaptationError(f"source must be one of {SOURCES}, got {self.source!r}")
        for name in ("margin", "vision_margin", "guard_tolerance"):
            if not (math.isfinite(getattr(self, name)) and getattr(self, name) >= 0):
                raise AdaptationError(f"{name} must be finite and >= 0, got {getattr(self, name)}")
        if not self.step_s > 0:
            raise AdaptationError(f"step_s must be > 0, got {self.step_s}")
        for name in ("min_rows", "max_rows_per_min", "max_pending"):
            if int(getattr(self, name)) < 1:
                raise AdaptationError(f"{name} must be >= 1, got {getattr(self, name)}")
        if self.max_pending < self.min_rows:
            raise AdaptationError(f"max_pending ({self.max_pending}) must be >= min_rows ({self.min_rows})")
        if self.budget is not None and int(self.budget) < 1:
            raise AdaptationError(f"budget must be >= 1 row, got {self.budget}")

    def with_options(self, options: Mapping[str, str]) -> AdaptationParams:
        """These parameters with ``key=value`` strings applied (``--adapt-opt``); AdaptationError names a bad one."""
        kinds = {f.name: f.type for f in fields(self)}
        changes: dict = {}
        for key, text in options.items():
            if key not in kinds or key == "source":
                raise AdaptationError(f"unknown adaptation option {key!r} (have "
                                      f"{', '.join(k for k in kinds if k != 'source')})")
            try:
                if key == "budget":
                    changes[key] = None if text.lower() in ("none", "") else int(text)
                elif key in ("min_rows", "max_rows_per_min", "max_pending", "rest_class"):
                    changes[key] = int(text)
                else:
                    changes[key] = float(text)
            except ValueError:
                raise AdaptationError(f"adaptation option {key}={text!r}: not a number") from None
        return replace(self, **changes)


def _margin(scores: np.ndarray) -> float:
    if len(scores) < 2:
        return math.inf
    top2 = np.partition(np.asarray(scores, np.float64), -2)[-2:]
    return float(top2[1] - top2[0])


def _best_grasp(scores: np.ndarray, class_ids: np.ndarray, rest_class: int) -> int | None:
    grasp = class_ids != rest_class
    if not grasp.any():
        return None
    s = np.where(grasp, np.asarray(scores, np.float64), -np.inf)
    return int(class_ids[int(np.argmax(s))])


def pseudo_label(params: AdaptationParams, class_ids: np.ndarray, emg_scores: np.ndarray, has_visual: bool,
                 cnn_scores: np.ndarray | None = None, main_scores: np.ndarray | None = None) -> tuple[int | None, str]:
    """(label or None, reason) of one tick by the module doc's rule. ``class_ids`` (C,): the score columns'
    classes; ``emg_scores`` (C,): the EMG-only fallback's; ``has_visual``: a fixation's feature is held;
    ``cnn_scores`` (C,) the visual term, or None; ``main_scores`` (C,) the EMG+CNN scores (vision's stand-in
    when ``cnn_scores`` is None). Reasons: "rest", "confident", "vision" (a label), "low_margin", "no_fixation",
    "disagree" (none)."""
    class_ids = np.asarray(class_ids, np.int64)
    emg_scores = np.asarray(emg_scores, np.float64)
    e = int(class_ids[int(np.argmax(emg_scores))])
    margin = _margin(emg_scores)
    if e == params.rest_class:
        return (e, "rest") if margin >= params.margin else (None, "low_margin")
    if params.source == "confidence":
        return (e, "confident") if margin >= params.margin else (None, "low_margin")
    opinion = cnn_scores if cnn_scores is not None else main_scores
    if not has_visual or opinion is None:
        return None, "no_fixation"
    if _best_grasp(opinion, class_ids, params.rest_class) != e:
        return None, "disagree"
    return (e, "vision") if margin >= params.vision_margin else (None, "low_margin")


@dataclass
class _Row:
    t: float
    emg: np.ndarray
    visual: np.ndarray | None
    label: int


@dataclass
class AdapterCounters:
    """Ticks ``offered`` (on the ``step_s`` grid), ``accepted`` rows, refusals by reason (``no_label``: the rule
    gave none; ``refused_rate``; ``refused_flood``), rows ``taken`` by updates, and accepted rows per class."""

    offered: int = 0
    accepted: int = 0
    no_label: int = 0
    refused_rate: int = 0
    refused_flood: int = 0
    taken: int = 0
    by_class: dict[int, int] = field(default_factory=dict)
    by_reason: dict[str, int] = field(default_factory=dict)


class Adapter:
    """Pseudo-labelled rows of one stream of ticks, bounded (module doc). ``class_ids`` (C,): score columns."""

    def __init__(self, params: AdaptationParams, class_ids: np.ndarray) -> None:
        self.params = params
        self.class_ids = np.asarray(class_ids, np.int64)
        self.counters = AdapterCounters()
        self._pending: list[_Row] = []
        self._recent: deque[float] = deque()  # accepted times within the rate window (<= max_rows_per_min)
        self._next_t = -math.inf
        self._last_t = -math.inf

    @property
    def pending(self) -> int:
        return len(self._pending)

    def due(self, t: float) -> bool:
        """Whether a tick at ``t`` would be considered (one per ``step_s``): check it before computing the
        EMG-only scores, which then cost one fallback row per step, not per tick. A clock that went back (a
        replay restarted) starts the grid again."""
        return t >= self._next_t - _TIME_SLACK_S or t < self._last_t

    def offer(self, t: float, emg_feature: np.ndarray, visual_feature: np.ndarray | None, emg_scores: np.ndarray,
              cnn_scores: np.ndarray | None = None, main_scores: np.ndarray | None = None) -> tuple[str, int | None]:
        """Consider one tick (shapes as :func:`pseudo_label`; ``emg_feature`` (4C,) raw mDWT, ``visual_feature``
        the held feature or None). Returns (outcome, label): outcome "not_due", "accepted", "no_label:<reason>",
        "refused_rate" or "refused_flood"; label the pseudo-label (None unless accepted)."""
        t = float(t)
        if not self.due(t):
            return "not_due", None
        self._last_t = t
        self._next_t = t + self.params.step_s
        c = self.counters
        c.offered += 1
        label, reason = pseudo_label(self.params, self.class_ids, emg_scores, visual_feature is not None,
                                     cnn_scores, main_scores)
        if label is None:
            c.no_label += 1
            c.by_reason[reason] = c.by_reason.get(reason, 0) + 1
            return f"no_label:{reason}", None
        if len(self._pending) >= self.params.max_pending:
            c.refused_flood += 1
            return "refused_flood", None
        while self._recent and (self._recent[0] <= t - RATE_WINDOW_S or self._recent[0] > t):
            self._recent.popleft()
        if len(self._recent) >= self.params.max_rows_per_min:
            c.refused_rate += 1
            return "refused_rate", None
        self._recent.append(t)
        visual = None if visual_feature is None else np.asarray(visual_feature, np.float32).reshape(-1)
        self._pending.append(_Row(t, np.asarray(emg_feature, np.float32).reshape(-1).copy(), visual, label))
        c.accepted += 1
        c.by_class[label] = c.by_class.get(label, 0) + 1
        c.by_reason[reason] = c.by_reason.get(reason, 0) + 1
        return "accepted", label

    def ready(self) -> bool:
        """An update is due: at least ``min_rows`` rows pending."""
        return len(self._pending) >= self.params.min_rows

    def take(self, tick_s: float = 0.01) -> SampleSet:
        """The pending rows as a :class:`edge.datasets.SampleSet` (labels in ``grasp``; ``tick`` = round(t /
        ``tick_s``)), and none pending after."""
        rows, self._pending = self._pending, []
        self.counters.taken += len(rows)
        return rows_to_samples(rows, tick_s)

    def snapshot(self) -> dict:
        """Counters and pending rows (JSON-ready)."""
        c = self.counters
        return {"offered": c.offered, "accepted": c.accepted, "no_label": c.no_label, "refused_rate": c.refused_rate,
                "refused_flood": c.refused_flood, "taken": c.taken, "pending": len(self._pending),
                "by_class": {str(k): v for k, v in sorted(c.by_class.items())}, "by_reason": dict(c.by_reason)}


def rows_to_samples(rows: list[_Row], tick_s: float = 0.01) -> SampleSet:
    """Rows -> :class:`edge.datasets.SampleSet` (one visual table row per row that holds a feature)."""
    n = len(rows)
    visual = [r.visual for r in rows if r.visual is not None]
    dims = {len(v) for v in visual}
    if len(dims) > 1:
        raise AdaptationError(f"visual features of several sizes {sorted(dims)} in one batch")
    vidx = np.full(n, -1, np.int64)
    vidx[[i for i, r in enumerate(rows) if r.visual is not None]] = np.arange(len(visual))
    table = np.stack(visual) if visual else np.zeros((0, 0), np.float32)
    t = np.array([r.t for r in rows], np.float64)
    emg = np.stack([r.emg for r in rows]) if rows else np.zeros((0, 0), np.float32)
    zeros = np.zeros(n, np.int64)
    return SampleSet(t=t, tick=np.rint(t / tick_s).astype(np.int64), emg=emg,
                     grasp=np.array([r.label for r in rows], np.int64), repetition=zeros, segment=zeros.copy(),
                     visual_index=vidx, visual_table=table)


# -- the guard --------------------------------------------------------------------------------------------------
def guard_set(model: GraspModel, recalibrator: ModelRecalibrator | None = None) -> tuple[HeldBack, str]:
    """(guard rows, kind): the model's held-back calibration windows ("held_back"), else at most
    :data:`GUARD_TRAINING_ROWS` of its EMG-only training rows, evenly spaced, with the training labels a
    :class:`edge.recalibration.ModelRecalibrator` recovered ("training_rows"; needs ``recalibrator``)."""
    if model.holdout is not None and len(model.holdout):
        return model.holdout, "held_back"
    if recalibrator is None:
        raise AdaptationError("the model carries no held-back calibration rows and no update state was given")
    state = recalibrator.states.get("fallback") or recalibrator.states["main"]
    n = len(state.y_fit_)
    k = min(n, GUARD_TRAINING_ROWS)
    pick = np.floor((np.arange(k) + 0.5) * n / k).astype(np.int64)
    raw = np.asarray(state.X_fit_["emg"][pick], np.float32) / np.float32(model.cue_scales.get("emg", 1.0))
    return HeldBack(raw, state.y_fit_[pick], np.full(k, -1), np.zeros((0, 0), np.float32)), "training_rows"


def holdout_accuracy(model: GraspModel, held: HeldBack) -> float:
    """Accuracy (%) of ``model`` on ``held`` as the fusion peer predicts: EMG+CNN with each window's held
    feature, EMG-only without one (:class:`edge.online_predictor.OnlinePredictor`, the tick path itself)."""
    if len(held) == 0:
        return math.nan
    predictor = OnlinePredictor(model)
    correct = 0
    for k in np.unique(held.visual_index):
        rows = np.flatnonzero(held.visual_index == k)
        predictor.set_visual(None if k < 0 else held.visual_table[k])
        pred, _ = predictor.predict_many(held.emg[rows])
        correct += int(np.sum(pred == held.grasp[rows]))
    return 100.0 * correct / len(held)


@dataclass(frozen=True)
class GuardResult:
    """``accepted``; ``old``/``new``: held-back accuracy (%) of the running and the updated model; ``reason``."""

    accepted: bool
    old: float
    new: float
    reason: str


def guard(model_old: GraspModel, model_new: GraspModel, held: HeldBack, tolerance: float = 1.0,
          old_accuracy: float | None = None) -> GuardResult:
    """Refuse ``model_new`` if its accuracy on ``held`` is below ``model_old``'s by more than ``tolerance``
    points (``old_accuracy``: the old model's, if already known)."""
    old = holdout_accuracy(model_old, held) if old_accuracy is None else float(old_accuracy)
    new = holdout_accuracy(model_new, held)
    if not math.isfinite(new) or new < old - tolerance:
        return GuardResult(False, old, new, f"held-back accuracy {new:.1f} % < {old:.1f} % - {tolerance:g} points")
    return GuardResult(True, old, new, "ok")


# -- the update ---------------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class UpdateOutcome:
    """One update attempt: ``accepted``; ``model`` the updated model (None if refused; its ``model_id`` is set
    when it is saved); ``rows`` added; ``guard`` (None if the update itself failed); ``reason``; ``seconds``."""

    accepted: bool
    model: GraspModel | None
    rows: int
    guard: GuardResult | None
    reason: str
    seconds: float
    report: dict = field(default_factory=dict)


@dataclass
class UpdaterCounters:
    updates: int = 0
    refused_by_guard: int = 0
    update_errors: int = 0
    rows_added: int = 0
    last_update_s: float | None = None
    last_reason: str = ""
    last_guard: dict = field(default_factory=dict)


class ModelUpdater:
    """The running model's update state, the guard set and the update rule (module doc).

    ``ModelUpdater(model, params)`` builds the :class:`edge.recalibration.ModelRecalibrator` (one factorization
    per classifier: seconds for thousands of rows; do it off the tick path) and the guard set. :meth:`update`
    tries one batch; :meth:`rebase` starts again from another model (a pushed model or a roll back)."""

    def __init__(self, model: GraspModel, params: AdaptationParams) -> None:
        self.params = params
        self.counters = UpdaterCounters()
        self.rebase(model)

    def rebase(self, model: GraspModel) -> None:
        """Adapt ``model`` from now on (its own update state; the guard set is the new model's)."""
        self.model = model
        self.recalibrator = ModelRecalibrator(model, self.params.budget)
        self.held, self.guard_kind = guard_set(model, self.recalibrator)
        self.accuracy = holdout_accuracy(model, self.held)

    def update(self, batch: SampleSet) -> UpdateOutcome:
        """Add ``batch`` (:meth:`Adapter.take`) to the running model and guard the result. Kept: the outcome's
        model becomes the running one here (the caller swaps it in). Refused (guard, or an update that fails:
        a class the model lacks, a non-positive-definite system): the running model and state stay."""
        t0 = time.perf_counter()
        c = self.counters
        checkpoint = self.recalibrator.checkpoint()
        try:
            new, report = self.recalibrator.update(batch)
        except (RecalibrationError, NotPositiveDefinite, ValueError) as exc:
            self.recalibrator.restore(checkpoint)
            c.update_errors += 1
            c.last_reason = f"update failed: {exc}"
            return UpdateOutcome(False, None, len(batch), None, c.last_reason, time.perf_counter() - t0)
        verdict = guard(self.model, new, self.held, self.params.guard_tolerance, self.accuracy)
        c.last_guard = {"old": verdict.old, "new": verdict.new, "set": self.guard_kind, "rows": len(self.held)}
        seconds = time.perf_counter() - t0
        c.last_update_s = seconds
        if not verdict.accepted:
            self.recalibrator.restore(checkpoint)
            c.refused_by_guard += 1
            c.last_reason = f"refused by the guard: {verdict.reason}"
            return UpdateOutcome(False, None, len(batch), verdict, c.last_reason, seconds, report)
        self.model, self.accuracy = new, verdict.new
        c.updates += 1
        c.rows_added += len(batch)
        c.last_reason = "ok"
        new.info.setdefault("adaptation", [])
        new.info["adaptation"] = [*new.info["adaptation"],
                                  {"source": self.params.source, "rows": len(batch),
                                   "labels": {str(k): int(v) for k, v in zip(*np.unique(batch.grasp,
                                                                                         return_counts=True),
                                                                             strict=True)},
                                   "guard": {"set": self.guard_kind, "old": verdict.old, "new": verdict.new},
                                   "seconds": seconds}]
        return UpdateOutcome(True, new, len(batch), verdict, "ok", seconds, report)

    def snapshot(self) -> dict:
        c = self.counters
        return {"updates": c.updates, "refused_by_guard": c.refused_by_guard, "update_errors": c.update_errors,
                "rows_added": c.rows_added, "last_update_s": c.last_update_s, "last_reason": c.last_reason,
                "guard": {"set": self.guard_kind, "rows": len(self.held), "accuracy": self.accuracy,
                          **({"last": c.last_guard} if c.last_guard else {})}}
