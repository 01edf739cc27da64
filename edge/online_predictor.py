"""Per-tick grasp prediction from a trained :class:`edge.model_io.GraspModel`.

Scores of the multi-cue KRLS are ``s = sum_j alpha_j (w_emg k_chi2(x, x_j) + w_cnn k_rbf(v, v_j))``
``= w_emg k_chi2(x, X) @ alpha + w_cnn k_rbf(v, V) @ alpha``. The visual feature ``v`` only changes at
fixations, so :meth:`OnlinePredictor.set_visual` computes the second term once (a (n_classes,) vector, the RBF
row over the unique training features gathered to all n) and every tick only pays for the EMG part:
one exp-chi2 row of n training vectors (O(n d)) and one (n,) x (n, n_classes) product. A model with a
bounded tick term (:mod:`edge.reduced_set`, ``GraspModel.tick_terms``) pays for its m basis rows instead.

Without a visual feature (``set_visual(None)``, the initial state) the EMG-only fallback classifier is used.
Inputs are raw (unnormalized) cue vectors; the model's cue scales are applied here. The chi2 row uses the
identity ``sum (x-y)^2/(x+y) = sum x + sum y - 4 sum 1/(1/x + 1/y)`` with precomputed ``1/y`` (numpy, float32,
single-threaded; no torch on the tick path).
"""

from __future__ import annotations

import numpy as np

from edge.krls import KRLSClassifier
from edge.model_io import GraspModel
from edge.reduced_set import ReducedEmgTerm

#: elements of the (rows, d, n) float32 temporary of one block of :meth:`_EmgRow.scores_many` (256 kB: stays in L2)
_BLOCK_ELEMENTS = 1 << 16


class _EmgRow:
    """exp-chi2 scores part of one classifier: ``weight * k_chi2(x, X) @ alpha``, in numpy.

    Single-threaded on purpose: elementwise passes over a (d, n) transposed table (cache friendly) and an einsum
    without BLAS. On a busy 2-core machine torch's/OpenBLAS's thread pools made a 1 ms tick take 20-50 ms.
    """

    def __init__(self, clf: KRLSClassifier, term: ReducedEmgTerm | None = None):
        cue = {c.name: c for c in clf.cues if c.weight > 0}.get("emg")
        self.active = cue is not None
        self.alpha = np.ascontiguousarray(clf.dual_coef_ if term is None else term.coef, np.float32)  # (n, C)
        if not self.active:
            return
        x = np.asarray(clf.X_fit_["emg"] if term is None else term.basis, np.float32)
        gamma, weight = (cue.gamma, cue.weight) if term is None else (term.gamma, term.weight)
        self.gamma, self.weight = np.float32(gamma), np.float32(weight)
        with np.errstate(divide="ignore"):
            self.inv_t = np.ascontiguousarray((1.0 / x).T)  # (d, n), inf where 0
        self.sum = x.sum(1)
        self.tmp = np.empty_like(self.inv_t)

    def scores(self, x: np.ndarray) -> np.ndarray:
        if not self.active:
            return np.zeros(self.alpha.shape[1], np.float32)
        with np.errstate(divide="ignore"):
            np.add(self.inv_t, (1.0 / x)[:, None], out=self.tmp)
            np.reciprocal(self.tmp, out=self.tmp)
        d = self.sum + np.float32(x.sum()) - np.float32(4.0) * self.tmp.sum(0)
        return self._row_scores(d)

    def _row_scores(self, d: np.ndarray) -> np.ndarray:
        np.maximum(d, 0.0, out=d)
        d *= -self.gamma
        np.exp(d, out=d)
        d *= self.weight
        return np.einsum("n,nc->c", d, self.alpha)

    def scores_many(self, x: np.ndarray) -> np.ndarray:
        """:meth:`scores` of each row of ``x`` (m, d) -> (m, n_classes), bit for bit (tested): the elementwise
        passes run on blocks of rows (at most 256 kB of temporaries), the per-row reductions in the same order."""
        m = len(x)
        if not self.active:
            return np.zeros((m, self.alpha.shape[1]), np.float32)
        out = np.empty((m, self.alpha.shape[1]), np.float32)
        block = _BLOCK_ELEMENTS // self.inv_t.size
        if block < 2:  # a large training set: a row's passes fill the cache alone, batching gains nothing
            for i, row in enumerate(x):
                out[i] = self.scores(row)
            return out
        for r0 in range(0, m, block):
            xb = x[r0:r0 + block]
            with np.errstate(divide="ignore"):
                tmp = np.add(self.inv_t[None], (1.0 / xb)[:, :, None])  # (b, d, n)
                np.reciprocal(tmp, out=tmp)
            dist = self.sum[None] + xb.sum(axis=1)[:, None] - np.float32(4.0) * tmp.sum(axis=1)
            for i, d in enumerate(dist):
                out[r0 + i] = self._row_scores(d)
        return out


class OnlinePredictor:
    """Predict one tick: ``set_visual(feature | None)`` at fixations, ``predict(emg_feature)`` every tick."""

    def __init__(self, model: GraspModel):
        self.model = model
        self.class_ids = model.class_ids
        self._main = _EmgRow(model.main, model.tick_terms.get("main"))
        self._fallback = _EmgRow(model.fallback, model.tick_terms.get("fallback"))
        self._emg_dim = model.cue_dims["emg"]
        self._emg_scale = np.float32(model.cue_scales.get("emg", 1.0))
        self._visual_cues = {c.name: c for c in model.main.cues if c.name != "emg" and c.weight > 0}
        # unique training vectors per visual cue and their index, for the cached visual row
        self._visual_rows = {}
        for name in self._visual_cues:
            rows, index = np.unique(np.asarray(model.main.X_fit_[name], np.float64), axis=0, return_inverse=True)
            self._visual_rows[name] = (rows, index.reshape(-1))
        self._visual_scores: np.ndarray | None = None
        self.visual_updates = 0

    @property
    def tick_rows(self) -> dict[str, int]:
        """Training rows each classifier's per-tick EMG term runs over (its cost is O(rows x EMG dim))."""
        return {"main": int(self._main.alpha.shape[0]) if self._main.active else 0,
                "fallback": int(self._fallback.alpha.shape[0]) if self._fallback.active else 0}

    @property
    def visual_active(self) -> bool:
        """True when the multi-cue model is in use (a visual feature is held)."""
        return self._visual_scores is not None

    @property
    def visual_scores(self) -> np.ndarray | None:
        """The held visual feature's part of the main scores, (n_classes,) float32 (``w_cnn k_rbf(v, V) @ alpha``:
        the visual cue's own opinion, computed once per fixation), or None while EMG-only. Do not modify."""
        return self._visual_scores

    def emg_only_scores(self, emg_features: np.ndarray) -> np.ndarray:
        """The EMG-only fallback's scores (m, n_classes) of raw mDWT rows (m, 4C), whatever visual feature is
        held (the EMG cue's own opinion). Not for the tick path: its temporaries are this object's, so call it
        on a predictor of your own."""
        x = np.asarray(emg_features, np.float32).reshape(-1, self._emg_dim)
        if not np.all(np.isfinite(x)) or (x.size and x.min() < 0):
            raise ValueError("emg feature must be finite and non-negative (mDWT)")
        return self._fallback.scores_many(x * self._emg_scale)

    def set_visual(self, feature: np.ndarray | dict[str, np.ndarray] | None) -> None:
        """Hold a new visual feature (raw, (dim,)), or None to fall back to EMG-only.

        A plain array is the model's single visual cue (e.g. "cnn"); a dict gives one vector per visual cue.
        """
        if feature is None:
            self._visual_scores = None
            return
        if not self._visual_cues:  # the chosen main model uses EMG only: nothing to cache
            self._visual_scores = np.zeros(self._main.alpha.shape[1], np.float32)
            self.visual_updates += 1
            return
        if not isinstance(feature, dict):
            if len(self._visual_cues) != 1:
                raise ValueError(f"model has visual cues {sorted(self._visual_cues)}: pass a dict")
            feature = {next(iter(self._visual_cues)): feature}
        alpha = np.asarray(self.model.main.dual_coef_, np.float64)  # all rows: the tick term may be reduced
        total = np.zeros(alpha.shape[1])
        for name, cue in self._visual_cues.items():
            if name not in feature:
                raise ValueError(f"visual cue {name!r} missing (got {sorted(feature)})")
            v = np.asarray(feature[name], np.float64).reshape(-1)
            dim = self.model.cue_dims[name]
            if v.shape != (dim,) or not np.all(np.isfinite(v)):
                raise ValueError(f"visual cue {name!r} must be a finite ({dim},) vector, got shape {v.shape}")
            v = v * self.model.cue_scales.get(name, 1.0)
            rows, index = self._visual_rows[name]
            k_unique = np.exp(-cue.gamma * ((rows - v) ** 2).sum(1))
            total += cue.weight * (k_unique[index] @ alpha)
        self._visual_scores = total.astype(np.float32)
        self.visual_updates += 1

    def predict(self, emg_feature: np.ndarray) -> tuple[int, np.ndarray]:
        """(grasp class id, (n_classes,) scores) for one raw mDWT vector (4C,), volts-scale, non-negative."""
        x = np.asarray(emg_feature, np.float32).reshape(-1)
        if x.shape != (self._emg_dim,):
            raise ValueError(f"emg feature must have shape ({self._emg_dim},), got {np.shape(emg_feature)}")
        s = self._scores(x, many=False)
        return int(self.class_ids[int(np.argmax(s))]), s

    def predict_many(self, emg_features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`predict` of each row of ``emg_features`` (m, 4C): (class ids (m,), scores (m, n_classes)), equal
        to m calls bit for bit and cheaper from a few rows on (a chunk of many ticks: a delayed burst, an
        accelerated replay). ValueError if any row is bad (the caller then predicts row by row to count them)."""
        x = np.asarray(emg_features, np.float32)
        if x.ndim != 2 or x.shape[1] != self._emg_dim:
            raise ValueError(f"emg features must have shape (m, {self._emg_dim}), got {np.shape(emg_features)}")
        s = self._scores(x, many=True)
        return self.class_ids[np.argmax(s, axis=1)].astype(np.int64), s

    def _scores(self, x: np.ndarray, many: bool) -> np.ndarray:
        """Scores of a checked-shape vector (4C,) or rows (m, 4C), float32: EMG-only, or with the held visual part."""
        if not np.all(np.isfinite(x)) or (x.size and x.min() < 0):
            raise ValueError("emg feature must be finite and non-negative (mDWT)")
        x = x * self._emg_scale
        if self._visual_scores is None:
            return self._fallback.scores_many(x) if many else self._fallback.scores(x)
        return (self._main.scores_many(x) if many else self._main.scores(x)) + self._visual_scores


def swap_compatible(running: GraspModel, new: GraspModel) -> str | None:
    """Why ``new`` cannot replace ``running`` in a live pipeline (None if it can).

    The front end stays (same EMG rate, channels and feature settings, same EMG feature size) and the visual
    cue keeps its meaning (same backbone and dimension when both models use one), so the swap needs no restart.
    """
    if new.cue_dims.get("emg") != running.cue_dims.get("emg"):
        return f"EMG feature size {new.cue_dims.get('emg')} != running model's {running.cue_dims.get('emg')}"
    a, b = running.feature_settings or {}, new.feature_settings or {}
    for key in ("emg_fs", "n_channels"):
        if key in a and key in b and float(a[key]) != float(b[key]):
            return f"feature setting {key} is {b[key]}, the running model's is {a[key]}"
    if (a.get("frontend") or {}).get("mdwt") != (b.get("frontend") or {}).get("mdwt"):
        return "mDWT settings differ from the running model's (window/step): the front end would change"
    if new.visual_cues and running.visual_cues:
        if new.backbone != running.backbone:
            return f"backbone {new.backbone!r} differs from the running {running.backbone!r}"
        for cue in new.visual_cues:
            if new.cue_dims.get(cue) != running.cue_dims.get(cue):
                return f"visual cue {cue!r} has size {new.cue_dims.get(cue)}, running {running.cue_dims.get(cue)}"
    return None


class SwappablePredictor:
    """An :class:`OnlinePredictor` that can be replaced between two ticks (live model swap).

    It remembers the last visual feature it was given, so the new predictor starts with the same held feature
    (the vision stage is not re-run); :meth:`swap` is one reference assignment, done under the caller's lock.
    """

    def __init__(self, predictor: OnlinePredictor) -> None:
        self.current = predictor
        self._feature = None

    @property
    def model(self) -> GraspModel:
        return self.current.model

    @property
    def class_ids(self) -> np.ndarray:
        return self.current.class_ids

    @property
    def visual_active(self) -> bool:
        return self.current.visual_active

    @property
    def held_feature(self):
        """The visual feature last given to :meth:`set_visual` (None: EMG-only)."""
        return self._feature

    @property
    def visual_scores(self) -> np.ndarray | None:
        return self.current.visual_scores

    def set_visual(self, feature) -> None:
        self.current.set_visual(feature)
        self._feature = feature

    def predict(self, emg_feature: np.ndarray) -> tuple[int, np.ndarray]:
        return self.current.predict(emg_feature)

    def predict_many(self, emg_features: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        return self.current.predict_many(emg_features)

    def prepare(self, model: GraspModel) -> tuple[OnlinePredictor, object]:
        """A ready predictor for ``model`` holding the current visual feature (the slow part: call it off the
        tick path), and the feature it holds (pass both to :meth:`swap`)."""
        new = OnlinePredictor(model)
        feature = self._feature
        new.set_visual(feature)
        if model.cue_dims.get("emg"):  # first call allocates: pay it here, not on the first live tick
            new.predict(np.full(model.cue_dims["emg"], 1e-6, np.float32))
        return new, feature

    def swap(self, prepared: tuple[OnlinePredictor, object]) -> None:
        """Use the prepared predictor from now on; a feature that arrived since :meth:`prepare` is applied."""
        new, feature = prepared
        if feature is not self._feature:
            new.set_visual(self._feature)
        self.current = new
