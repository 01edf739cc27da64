"""Trained grasp models and their file format (npz + JSON, no pickle).

A :class:`GraspModel` holds everything the online fusion needs:
- ``main``: the multi-cue KRLS classifier (EMG+CNN; its weights may make it single-cue if the search chose so);
- ``fallback``: an EMG-only KRLS classifier, used while there is no visual feature (no fixation yet, glasses
  missing);
- ``cue_scales``: the scalar each raw cue vector is multiplied by before the kernel (feature normalization:
  raw mDWT features are in volts, see :mod:`edge.evaluation`); ``cue_dims``: expected raw dimensions;
- class ids and names, feature settings (mDWT window/step, EMG rate, channels), the CNN backbone id, and
  free-form ``info`` (chosen hyper-parameters, grid, timings).

File layout (one ``.npz``, loaded with ``allow_pickle=False``):
- ``meta``: uint8 UTF-8 JSON: {"format": "gazegrasp-model", "version": 1, "class_ids", "class_names",
  "cue_dims", "cue_scales", "feature_settings", "backbone", "info",
  "classifiers": {"main"|"fallback": {"lam", "scale_lambda_by_n", "dtype", "n", "classes",
  "cues": [{"name", "kind", "gamma", "weight"}]}}};
- per classifier ``<clf>/dual`` (n, n_classes) float32 and, per cue, ``<clf>/<cue>/rows`` (U, d) float32 (the
  unique training vectors: held CNN features repeat) and ``<clf>/<cue>/index`` (n,) int32 into them;
- optionally, per classifier, the bounded per-tick EMG term (:mod:`edge.reduced_set`): ``<clf>/tick/basis``
  (m, d) and ``<clf>/tick/coef`` (m, n_classes) float32, with ``"tick": {"gamma", "weight", "source_rows",
  "fit_rel_rmse"}`` in that classifier's meta (a reader without it uses the full rows: same file version);
- optionally, a small held-back set of calibration windows (:class:`HeldBack`, the accuracy guard of unsupervised
  adaptation, :mod:`edge.adaptation`): ``holdout/emg`` (h, d) float32 raw mDWT, ``holdout/grasp`` (h,) int64,
  ``holdout/visual_index`` (h,) int32 (-1: no visual feature held) into ``holdout/visual_table`` (K, dv) float32
  (a file without them loads with ``holdout`` None: same file version).
Loading checks format, version, presence, shapes, index ranges and finiteness; problems raise
:class:`ModelError` naming the file and the field.

Identity: ``meta.model_id`` is a content hash (first 16 hex digits of SHA-256 over every array's name, dtype,
shape and bytes, in name order, and the canonical JSON of ``meta`` without ``model_id``), written by
:func:`model_bytes` and re-checked by :func:`load_model_bytes` (a mismatch is a corrupt or edited file). ``meta`` also
carries ``subject``, ``created`` (UTC, ISO 8601), ``grid``, ``cv_accuracy`` and ``cues`` (:func:`model_card`);
``model.info["model_id"]`` holds the id once saved or loaded. This module only turns models into bytes and
back (a model sent over the network is read the same way); :mod:`peers.runtime.model_files` reads and writes files.
"""

from __future__ import annotations

import datetime
import hashlib
import io
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from edge.kernels import CueKernel
from edge.krls import KRLSClassifier
from edge.reduced_set import ReducedEmgTerm

FORMAT = "gazegrasp-model"
VERSION = 1
CLASSIFIERS = ("main", "fallback")


class ModelError(ValueError):
    """A model file or object is missing, malformed or inconsistent."""


@dataclass
class HeldBack:
    """Calibration windows kept out of training (the guard set of :mod:`edge.adaptation`): raw (unscaled) cues.

    ``emg`` (h, d) float32 mDWT vectors; ``grasp`` (h,) int64 true labels; ``visual_index`` (h,) int64 row of
    ``visual_table`` (K, dv) float32 held at that window, -1 = none (scored EMG-only, as the fusion peer would).
    """

    emg: np.ndarray
    grasp: np.ndarray
    visual_index: np.ndarray
    visual_table: np.ndarray

    def __post_init__(self) -> None:
        self.emg = np.asarray(self.emg, np.float32)
        self.grasp = np.asarray(self.grasp, np.int64)
        self.visual_index = np.asarray(self.visual_index, np.int64)
        self.visual_table = np.asarray(self.visual_table, np.float32)
        if self.visual_table.ndim != 2:
            self.visual_table = self.visual_table.reshape(len(self.visual_table), -1)

    def __len__(self) -> int:
        return len(self.grasp)


@dataclass
class GraspModel:
    main: KRLSClassifier
    fallback: KRLSClassifier
    class_ids: np.ndarray  # (n_classes,) grasp ids, the order of the score columns
    class_names: list[str]
    cue_dims: dict[str, int]
    cue_scales: dict[str, float] = field(default_factory=dict)
    feature_settings: dict[str, Any] = field(default_factory=dict)
    backbone: str | None = None
    info: dict[str, Any] = field(default_factory=dict)
    #: classifier name -> its EMG term on a reduced set of rows for the tick path (:mod:`edge.reduced_set`)
    tick_terms: dict[str, ReducedEmgTerm] = field(default_factory=dict)
    #: calibration windows not trained on (None: a model trained before they were kept, or without any)
    holdout: HeldBack | None = None

    def __post_init__(self) -> None:
        self.class_ids = np.asarray(self.class_ids, np.int64)
        validate(self)

    def scale(self, cues: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
        """Raw cue arrays -> the normalized ones the classifiers take (multiplied by ``cue_scales``)."""
        return {k: np.asarray(v, np.float32) * np.float32(self.cue_scales.get(k, 1.0)) for k, v in cues.items()}

    @property
    def visual_cues(self) -> list[str]:
        """Cues of the main classifier other than "emg" with a positive weight."""
        return [c.name for c in self.main.cues if c.name != "emg" and c.weight > 0]


def validate(model: GraspModel, where: str = "model") -> None:
    n_classes = len(model.class_ids)
    if len(model.class_names) != n_classes:
        raise ModelError(f"{where}: {len(model.class_names)} class names for {n_classes} class ids")
    if model.fallback is not None and [c.name for c in model.fallback.cues if c.weight > 0] != ["emg"]:
        raise ModelError(f"{where}: the fallback classifier must use the 'emg' cue only")
    for name, clf in (("main", model.main), ("fallback", model.fallback)):
        if not hasattr(clf, "dual_coef_"):
            raise ModelError(f"{where}: classifier {name!r} is not fitted")
        if not np.array_equal(np.asarray(clf.classes_), model.class_ids):
            raise ModelError(f"{where}: classifier {name!r} classes {list(clf.classes_)} != "
                             f"model class ids {model.class_ids.tolist()}")
        n = clf.dual_coef_.shape[0]
        if clf.dual_coef_.shape != (n, n_classes) or not np.all(np.isfinite(clf.dual_coef_)):
            raise ModelError(f"{where}: {name}/dual has shape {clf.dual_coef_.shape} or non-finite values")
        for cue in clf.cues:
            if cue.weight <= 0:
                continue
            x = clf.X_fit_.get(cue.name)
            dim = model.cue_dims.get(cue.name)
            if x is None or dim is None or x.shape != (n, dim):
                raise ModelError(f"{where}: {name}/{cue.name} training vectors have shape "
                                 f"{None if x is None else x.shape}, expected ({n}, {dim})")
            if not np.all(np.isfinite(x)):
                raise ModelError(f"{where}: {name}/{cue.name} training vectors are not finite")
    for k, s in model.cue_scales.items():
        if not (np.isfinite(s) and s > 0):
            raise ModelError(f"{where}: cue scale {k!r} must be finite and > 0, got {s}")
    h = model.holdout
    if h is not None:
        n_h, dim = len(h.grasp), model.cue_dims.get("emg")
        if h.emg.shape != (n_h, dim) or h.visual_index.shape != (n_h,) or not np.all(np.isfinite(h.emg)):
            raise ModelError(f"{where}: holdout has emg {h.emg.shape}, index {h.visual_index.shape} for {n_h} "
                             f"labels (expected ({n_h}, {dim}) finite)")
        if not np.all(np.isin(h.grasp, model.class_ids)):
            raise ModelError(f"{where}: holdout labels {sorted(set(h.grasp.tolist()))} are not all model classes")
        if n_h and (h.visual_index.min() < -1 or h.visual_index.max() >= len(h.visual_table)):
            raise ModelError(f"{where}: holdout visual_index out of range for {len(h.visual_table)} features")
        if not np.all(np.isfinite(h.visual_table)):
            raise ModelError(f"{where}: holdout visual features are not finite")
    for name, term in model.tick_terms.items():
        if name not in CLASSIFIERS:
            raise ModelError(f"{where}: tick term for unknown classifier {name!r}")
        if term.basis.shape[1] != model.cue_dims.get("emg") or term.coef.shape[1] != n_classes:
            raise ModelError(f"{where}: {name}/tick has basis {term.basis.shape} and coef {term.coef.shape}, "
                             f"expected (m, {model.cue_dims.get('emg')}) and (m, {n_classes})")


def _classifier_meta(clf: KRLSClassifier) -> dict:
    return {"lam": float(clf.lam), "scale_lambda_by_n": bool(clf.scale_lambda_by_n), "dtype": clf.dtype,
            "n": int(clf.dual_coef_.shape[0]), "classes": np.asarray(clf.classes_).tolist(),
            "cues": [{"name": c.name, "kind": c.kind, "gamma": float(c.gamma), "weight": float(c.weight)}
                     for c in clf.cues if c.weight > 0]}


def model_bytes(model: GraspModel) -> bytes:
    """The file bytes of ``model`` (npz, no pickle); sets ``model.info["model_id"]`` to their content hash.
    Writing them to disk is the shell's part (:func:`peers.runtime.model_files.save_model`)."""
    validate(model)
    arrays: dict[str, np.ndarray] = {}
    classifiers = {}
    for name, clf in (("main", model.main), ("fallback", model.fallback)):
        classifiers[name] = _classifier_meta(clf)
        arrays[f"{name}/dual"] = np.asarray(clf.dual_coef_, np.float32)
        for cue in clf.cues:
            if cue.weight <= 0:
                continue
            rows, index = np.unique(np.asarray(clf.X_fit_[cue.name], np.float32), axis=0, return_inverse=True)
            arrays[f"{name}/{cue.name}/rows"] = rows
            arrays[f"{name}/{cue.name}/index"] = index.reshape(-1).astype(np.int32)
        term = model.tick_terms.get(name)
        if term is not None:
            arrays[f"{name}/tick/basis"] = np.asarray(term.basis, np.float32)
            arrays[f"{name}/tick/coef"] = np.asarray(term.coef, np.float32)
            classifiers[name]["tick"] = {"gamma": term.gamma, "weight": term.weight, "source_rows": term.source_rows,
                                         "fit_rel_rmse": term.fit_rel_rmse}
    if model.holdout is not None:
        arrays["holdout/emg"] = model.holdout.emg
        arrays["holdout/grasp"] = model.holdout.grasp
        arrays["holdout/visual_index"] = model.holdout.visual_index.astype(np.int32)
        arrays["holdout/visual_table"] = model.holdout.visual_table
    info = {k: v for k, v in model.info.items() if k != "model_id"}
    info.setdefault("created", datetime.datetime.now(datetime.timezone.utc).isoformat(timespec="seconds"))
    meta = {"format": FORMAT, "version": VERSION, "class_ids": model.class_ids.tolist(),
            "class_names": list(model.class_names), "cue_dims": {k: int(v) for k, v in model.cue_dims.items()},
            "cue_scales": {k: float(v) for k, v in model.cue_scales.items()},
            "feature_settings": model.feature_settings, "backbone": model.backbone, "info": info,
            "classifiers": classifiers}
    meta.update(_card_fields(model, info))
    meta["model_id"] = content_hash(arrays, meta)
    model.info = {**info, "model_id": meta["model_id"]}
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    buffer = io.BytesIO()
    np.savez(buffer, **arrays)
    return buffer.getvalue()


def content_hash(arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any]) -> str:
    """The model id: SHA-256 (16 hex digits) of the arrays (name, dtype, shape, bytes) and meta w/o model_id."""
    h = hashlib.sha256()
    for name in sorted(k for k in arrays if k != "meta"):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
        h.update(a.tobytes())
    h.update(json.dumps({k: v for k, v in meta.items() if k != "model_id"}, sort_keys=True).encode())
    return h.hexdigest()[:16]


def _card_fields(model: GraspModel, info: Mapping[str, Any]) -> dict[str, Any]:
    chosen = info.get("chosen") or {}
    main = chosen.get("EMG+CNN") or chosen.get("EMG") or {}
    return {"subject": info.get("subject"), "created": info.get("created"),
            "grid": info.get("grid_name", info.get("grid")),
            "cv_accuracy": main.get("cv_accuracy"),
            "cues": [c.name for c in model.main.cues if c.weight > 0]}


def model_card(model: GraspModel) -> dict[str, Any]:
    """``model_id``, ``subject``, ``created``, ``grid``, ``cv_accuracy``, ``cues`` (plus classes, backbone)."""
    return {"model_id": model.info.get("model_id"), **_card_fields(model, model.info),
            "classes": list(model.class_names), "backbone": model.backbone,
            "excluded_samples": model.info.get("excluded_samples"), "n_train": model.info.get("n_train")}


def load_model_bytes(data: bytes, where: str = "model") -> GraspModel:
    """Read and validate a model file's bytes (``where`` names it in errors)."""
    path = where
    if not data.startswith(b"PK"):  # np.load would try it as a pickle and advise allowing pickles
        raise ModelError(f"{path}: not a readable npz model file (not a zip archive)")
    try:
        npz = np.load(io.BytesIO(data), allow_pickle=False)
        arrays = {k: npz[k] for k in npz.files}
    except ValueError as exc:
        if "pickle" in str(exc):  # numpy's advice to allow pickles would be wrong here: never load code
            raise ModelError(f"{path}: holds Python objects (pickled arrays); a model file holds only plain "
                             "arrays and JSON, so this is not one (or it was tampered with)") from None
        raise ModelError(f"{path}: not a readable npz model file ({exc})") from None
    except (OSError, EOFError) as exc:  # zip errors are OSError/ValueError subclasses
        raise ModelError(f"{path}: not a readable npz model file ({exc})") from None
    except Exception as exc:  # zipfile.BadZipFile and friends
        raise ModelError(f"{path}: not a readable npz model file ({type(exc).__name__}: {exc})") from None
    if "meta" not in arrays:
        raise ModelError(f"{path}: missing 'meta'")
    try:
        meta = json.loads(arrays["meta"].tobytes().decode())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ModelError(f"{path}: 'meta' is not valid JSON ({exc})") from None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        found = meta.get("format") if isinstance(meta, dict) else meta
        raise ModelError(f"{path}: not a {FORMAT} file (format {found!r})")
    if meta.get("version") != VERSION:
        raise ModelError(f"{path}: unsupported model version {meta.get('version')!r} (this code reads {VERSION})")
    model_id = meta.get("model_id")
    try:
        classifiers, tick_terms = {}, {}
        for name in CLASSIFIERS:
            cm = meta["classifiers"][name]
            cues = [CueKernel(c["name"], c["kind"], float(c["gamma"]), float(c["weight"])) for c in cm["cues"]]
            clf = KRLSClassifier(cues, lam=float(cm["lam"]), scale_lambda_by_n=bool(cm["scale_lambda_by_n"]),
                                 dtype=str(cm["dtype"]))
            clf.classes_ = np.asarray(cm["classes"], np.int64)
            clf.dual_coef_ = _array(arrays, f"{name}/dual", path, np.float32, ndim=2)
            n = clf.dual_coef_.shape[0]
            if n != int(cm["n"]):
                raise ModelError(f"{path}: {name}/dual has {n} rows, meta says {cm['n']}")
            clf.X_fit_ = {}
            for cue in cues:
                rows = _array(arrays, f"{name}/{cue.name}/rows", path, np.float32, ndim=2)
                index = _array(arrays, f"{name}/{cue.name}/index", path, np.int64, ndim=1)
                if len(index) != n or (n and (index.min() < 0 or index.max() >= len(rows))):
                    raise ModelError(f"{path}: {name}/{cue.name}/index has {len(index)} entries or is out of "
                                     f"range for {len(rows)} rows (need {n})")
                clf.X_fit_[cue.name] = rows[index]
            classifiers[name] = clf
            if "tick" in cm:
                tm = cm["tick"]
                tick_terms[name] = ReducedEmgTerm(_array(arrays, f"{name}/tick/basis", path, np.float32, ndim=2),
                                                  _array(arrays, f"{name}/tick/coef", path, np.float32, ndim=2),
                                                  float(tm["gamma"]), float(tm["weight"]), int(tm["source_rows"]),
                                                  float(tm["fit_rel_rmse"]))
        holdout = None
        if "holdout/grasp" in arrays:
            holdout = HeldBack(_array(arrays, "holdout/emg", path, np.float32, ndim=2),
                               _array(arrays, "holdout/grasp", path, np.int64, ndim=1),
                               _array(arrays, "holdout/visual_index", path, np.int64, ndim=1),
                               _array(arrays, "holdout/visual_table", path, np.float32, ndim=2))
        model = GraspModel(classifiers["main"], classifiers["fallback"], np.asarray(meta["class_ids"]),
                           list(meta["class_names"]), {k: int(v) for k, v in meta["cue_dims"].items()},
                           {k: float(v) for k, v in meta["cue_scales"].items()}, dict(meta["feature_settings"]),
                           meta.get("backbone"), dict(meta.get("info", {})), tick_terms, holdout)
        # checked after the structure, so a broken field is reported by name rather than as a hash mismatch
        if model_id is not None and model_id != content_hash(arrays, meta):
            raise ModelError(f"{path}: content does not match its model_id {model_id!r} (corrupt or edited file)")
        if model_id is not None:
            model.info["model_id"] = str(model_id)
    except ModelError:
        raise
    except (KeyError, TypeError, ValueError) as exc:
        raise ModelError(f"{path}: malformed model ({type(exc).__name__}: {exc})") from None
    return model


def _array(arrays: Mapping[str, np.ndarray], key: str, path: Any, dtype, ndim: int) -> np.ndarray:
    if key not in arrays:
        raise ModelError(f"{path}: missing array {key!r}")
    a = arrays[key]
    if a.ndim != ndim:
        raise ModelError(f"{path}: {key!r} must be {ndim}-D, got shape {a.shape}")
    if a.dtype.kind not in "fiu":
        raise ModelError(f"{path}: {key!r} has non-numeric dtype {a.dtype}")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise ModelError(f"{path}: {key!r} contains NaN or infinite values")
    return a.astype(dtype, copy=False)
