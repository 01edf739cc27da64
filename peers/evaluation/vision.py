"""Segmentation IoU and CNN feature quality on a synthetic recording (:func:`evaluate`; ``gazegrasp vision-eval``).

For every ground-truth fixation on an object (the generator's truth), the gaze is the mean of the valid
tracker samples during the fixation (so it carries the generator's tracker error: 0.5 deg accuracy offset,
drift, 0.3 deg precision), the frame is the one at the fixation's midpoint, and the reference is the fixated
object's exact mask from the renderer. Reported:

- ``iou_mean`` (active segmentation) and ``iou_crop_mean`` (baseline: fixed square crop around the gaze,
  side ``--crop-frac`` x frame width);
- ``iou_noise_2x`` / ``iou_noise_4x``: the same with the tracker error scaled 2x / 4x — the recording's
  gaze is regenerated from its meta with scaled accuracy, drift and precision (same seed, same plan);
- ``nn_object_accuracy``: nearest-neighbour (cosine) object identification from patch features, leave one
  repetition out (each fixation's neighbour is searched among fixations of the other repetitions), with
  ``nn_chance`` the expected accuracy of a random neighbour;
- ``segment_ms_median`` (1920x1080 frame) and ``feature_ms_median`` (one patch per forward pass).
"""

from __future__ import annotations

import sys
import time
from dataclasses import replace
from typing import Any

import numpy as np

from edge.patches import PatchParams, object_patch
from edge.recording import Recording, RecordingError, frame_index_at
from edge.segmentation import SegmentationParams, fixed_crop, iou, segment


def truth_fixations(rec: Recording, min_samples: int = 3) -> dict[str, np.ndarray]:
    """Ground-truth fixations on objects: ``points`` (K, 3) (t mid, mean gaze x, y), ``objects`` (K,),
    ``repetitions`` (K,) (of the movement each fixation precedes or falls in), ``windows`` (K, 2) start/end s."""
    if rec.truth is None or rec.video is None:
        raise RecordingError(f"{rec.subject}: vision-eval needs a synthetic recording with ground truth and video")
    fx = np.asarray(rec.truth.fixations, dtype=np.float64)
    ends = np.array([m.stimulus_end for m in rec.movements]) if rec.movements else np.zeros(0)
    reps = np.array([m.repetition for m in rec.movements], dtype=np.int64) if rec.movements else np.zeros(0, int)
    rows, objs, rp, win = [], [], [], []
    for s, e, o in fx:
        if o <= 0:
            continue
        a, b = np.searchsorted(rec.gaze_t, [s, e])
        sel = rec.gaze_valid[a:b]
        if sel.sum() < min_samples:
            continue
        g = rec.gaze_xy[a:b][sel].astype(np.float64).mean(axis=0)
        rows.append((0.5 * (s + e), g[0], g[1]))
        objs.append(int(o))
        k = min(int(np.searchsorted(ends, s)), len(ends) - 1) if len(ends) else -1
        rp.append(int(reps[k]) if k >= 0 else 0)
        win.append((s, e))
    return {"points": np.array(rows, float).reshape(-1, 3), "objects": np.array(objs, np.int64),
            "repetitions": np.array(rp, np.int64), "windows": np.array(win, float).reshape(-1, 2)}


def regenerate_with_gaze_error(rec: Recording, factor: float) -> Recording:
    """The same synthetic subject with the tracker error (accuracy, drift, precision) scaled by ``factor``.

    Only the gaze is of interest: EMG is regenerated with one channel at 1 kHz (it does not affect the gaze
    plan or the scene, which use their own random streams). The gaze rate is the nominal (integer) one: a
    saved recording's meta holds the measured rate (e.g. 99.98 Hz).
    """
    # imported here, not at the top: keeps start-up fast
    from edge.taxonomy import protocol_tasks
    from sim_sources import is_synthetic
    from sim_sources.synthetic import generate_subject
    from sim_sources.synthetic_plan import Physiology, Protocol

    meta = rec.meta
    if not is_synthetic(meta):
        raise RecordingError(f"{rec.subject}: gaze-noise scaling needs a synthetic recording (meta.generator)")
    phys = Physiology(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta["physiology"].items()})
    phys = replace(phys, accuracy_deg=phys.accuracy_deg * factor, drift_deg=phys.drift_deg * factor,
                   precision_deg=phys.precision_deg * factor)
    proto = Protocol(**{k: tuple(v) if isinstance(v, list) else v for k, v in meta["protocol"].items()})
    all_tasks = protocol_tasks()
    keys = [(t.grasp, t.object, t.dynamic, t.position) for t in all_tasks]
    tasks = [keys.index(tuple(int(v) for v in row)) for row in meta["tasks"]]
    out = generate_subject(rec.subject, seed=int(meta["seed"]), emg_fs=1000.0, tasks=tasks,
                           repetitions=int(meta["repetitions"]), physiology=phys, protocol=proto,
                           gaze_fs=float(round(float(meta["gaze_fs"]))), n_channels=1)
    if len(out.gaze_t) != len(rec.gaze_t) or not np.allclose(out.gaze_t, rec.gaze_t):
        raise RecordingError(f"{rec.subject}: regenerating from meta does not reproduce the gaze timeline")
    return out


def _mean_gaze(rec: Recording, windows: np.ndarray, fallback: np.ndarray) -> np.ndarray:
    out = fallback.copy()
    for i, (s, e) in enumerate(windows):
        a, b = np.searchsorted(rec.gaze_t, [s, e])
        sel = rec.gaze_valid[a:b]
        if sel.any():
            out[i] = rec.gaze_xy[a:b][sel].astype(np.float64).mean(axis=0)
    return np.clip(out, 0.0, 1.0)


def nn_identification(features: np.ndarray, objects: np.ndarray, groups: np.ndarray) -> tuple[float, float]:
    """Leave-one-group-out 1-NN (cosine) accuracy and the random-neighbour chance level."""
    f = features / np.maximum(np.linalg.norm(features, axis=1, keepdims=True), 1e-12)
    sim = f @ f.T
    hits, chance, n = 0, 0.0, 0
    for i in range(len(f)):
        other = groups != groups[i]
        if not other.any():
            continue
        cand = np.flatnonzero(other)
        j = cand[int(np.argmax(sim[i, cand]))]
        hits += int(objects[j] == objects[i])
        chance += float(np.mean(objects[cand] == objects[i]))
        n += 1
    return (hits / n, chance / n) if n else (float("nan"), float("nan"))


def evaluate(rec: Recording, backbone_name: str | None = None, seg_params: SegmentationParams | None = None,
             patch_params: PatchParams | None = None, crop_frac: float = 0.15, max_fixations: int | None = None,
             noise_factors: tuple[float, ...] = (2.0, 4.0), features: bool = True,
             progress: bool = True) -> dict[str, Any]:
    """All vision figures for one synthetic recording (see the module docstring)."""
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    seg_params = seg_params or SegmentationParams()
    patch_params = patch_params or PatchParams()
    tf = truth_fixations(rec)
    idx = np.arange(len(tf["objects"]))
    if max_fixations is not None and len(idx) > max_fixations:
        idx = np.unique(np.linspace(0, len(idx) - 1, max_fixations).round().astype(int))
    points, objects, reps, windows = tf["points"][idx], tf["objects"][idx], tf["repetitions"][idx], tf["windows"][idx]
    assert rec.video is not None and rec.truth is not None and rec.truth.masks is not None
    frames_idx = [frame_index_at(rec.video.frame_times, float(t)) for t in points[:, 0]]

    noisy = {}
    for k in noise_factors:
        noisy[k] = _mean_gaze(regenerate_with_gaze_error(rec, k), windows, points[:, 1:])

    ious, crops, seg_ms, patches = [], [], [], []
    noise_ious: dict[float, list[float]] = {k: [] for k in noise_factors}
    for i in tqdm(range(len(points)), desc="segmenting", unit="fix", file=sys.stderr,
                  disable=None if progress else True):
        frame = rec.video.frame(frames_idx[i])
        mask = rec.truth.masks(frames_idx[i], int(objects[i]), None)
        gaze = np.clip(points[i, 1:], 0.0, 1.0)
        t0 = time.perf_counter()
        seg = segment(frame, gaze, seg_params)
        seg_ms.append(1000.0 * (time.perf_counter() - t0))
        ious.append(iou(seg.mask, mask))
        crops.append(iou(fixed_crop(frame.shape, gaze, crop_frac).mask, mask))
        if features:
            patches.append(object_patch(frame, seg, params=patch_params))
        for k in noise_factors:
            noise_ious[k].append(iou(segment(frame, noisy[k][i], seg_params).mask, mask))

    result: dict[str, Any] = {
        "subject": rec.subject, "n_fixations": int(len(points)), "n_objects": int(len(np.unique(objects))),
        "iou_mean": float(np.mean(ious)), "iou_median": float(np.median(ious)),
        "iou_crop_mean": float(np.mean(crops)), "crop_frac": crop_frac,
        "segment_ms_median": float(np.median(seg_ms)), "segment_ms_p95": float(np.percentile(seg_ms, 95)),
        "background": patch_params.background, "frame_size": list(rec.video.size),
    }
    # imported here, not at the top: keeps start-up fast
    from edge.taxonomy import OBJECTS

    result["iou_per_object"] = {OBJECTS[o]: float(np.mean(np.asarray(ious)[objects == o])) for o in np.unique(objects)}
    for k in noise_factors:
        result[f"iou_noise_{k:g}x"] = float(np.mean(noise_ious[k]))
    if features:
        # imported here, not at the top: keeps start-up fast
        from edge.backbones import DEFAULT_BACKBONE
        from sim_sources.backbone_weights import load_backbone

        t0 = time.perf_counter()
        bb = load_backbone(backbone_name or DEFAULT_BACKBONE)
        result["backbone_load_s"] = time.perf_counter() - t0
        bb.features(patches[:1])  # warm-up
        n_timed = min(10, len(patches))
        one_ms = []
        for p in patches[:n_timed]:
            t0 = time.perf_counter()
            bb.features([p])
            one_ms.append(1000.0 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        feats = bb.features(patches)
        result["feature_batch_ms_per_patch"] = 1000.0 * (time.perf_counter() - t0) / max(len(patches), 1)
        acc, chance = nn_identification(feats, objects, reps)
        result.update({"backbone": bb.name, "dim": bb.dim, "feature_ms_median": float(np.median(one_ms)),
                       "nn_object_accuracy": acc, "nn_chance": chance})
    else:
        result.update({"backbone": None, "feature_ms_median": None, "nn_object_accuracy": None})
    return result
