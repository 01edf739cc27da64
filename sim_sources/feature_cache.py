"""Offline visual features of a recording's fixations: frame -> segment -> patch -> CNN, cached on disk.

Training and evaluation need one CNN feature per fixation (paper III-B); computing them is the slow part
(tens to hundreds of ms per patch on CPU, by backbone: ``benchmarks/bench_vision.py``), so
:func:`fixation_features` caches the (K, dim) result under a key made of the recording's identity (subject,
meta, video size and frame times), the fixation points, the backbone, the segmentation and patch parameters
and a format version. A changed input gives a new key, never a stale hit; a broken cache file is recomputed.

Fixations are given as an array (K, 3) of (t seconds, x, y normalized) or as objects with ``t``, ``x``, ``y``
attributes (e.g. :class:`edge.fixations.Fixation`). The frame used is the latest one captured at or before
``t`` (causal, as online). Points slightly outside the frame (tracker noise at the border) are clipped into
it; NaN points are an error.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections import deque
from collections.abc import Iterable, Sequence
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from edge.patches import PatchParams, object_patch
from edge.recording import Recording, RecordingError, frame_index_at
from edge.segmentation import SegmentationParams, segment
from sim_sources.atomic_files import atomic_path

CACHE_VERSION = 3  # 2: CNN features computed with 1 torch thread (cnn_threads); 3: channels-last CNN


def fixation_points(fixations: np.ndarray | Iterable[Any]) -> np.ndarray:
    """(K, 3) float64 (t, x, y) from an array or from objects with ``t``, ``x``, ``y`` attributes."""
    if isinstance(fixations, np.ndarray):
        pts = np.asarray(fixations, dtype=np.float64)
    else:
        pts = np.array([(float(f.t), float(f.x), float(f.y)) for f in fixations], dtype=np.float64)
    if pts.size == 0:
        return np.zeros((0, 3))
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"fixations must be (K, 3) rows of (t, x, y), got shape {pts.shape}")
    if not np.all(np.isfinite(pts)):
        raise ValueError("fixations contain NaN or infinite values")
    return pts


def recording_fingerprint(rec: Recording) -> dict[str, Any]:
    """What identifies a recording's frames for caching (no pixels are read)."""
    if rec.video is None:
        raise RecordingError(f"{rec.subject}: recording has no scene video; visual features need frames")
    ft = np.ascontiguousarray(rec.video.frame_times, dtype=np.float64)
    return {"subject": rec.subject, "meta": json.loads(json.dumps(rec.meta, sort_keys=True, default=str)),
            "video": {"kind": type(rec.video).__name__, "size": list(rec.video.size), "n_frames": int(len(ft)),
                      "frame_times_sha1": hashlib.sha1(ft.tobytes()).hexdigest()}}


def cache_key(rec: Recording, points: np.ndarray, backbone_name: str, seg_params: SegmentationParams,
              patch_params: PatchParams) -> str:
    blob = {"version": CACHE_VERSION, "recording": recording_fingerprint(rec), "backbone": backbone_name,
            "points_sha1": hashlib.sha1(np.ascontiguousarray(points, np.float64).tobytes()).hexdigest(),
            "segmentation": asdict(seg_params), "patch": asdict(patch_params)}
    return hashlib.sha256(json.dumps(blob, sort_keys=True).encode()).hexdigest()


def default_cache_dir() -> Path:
    # imported here, not at the top: keeps start-up fast
    from sim_sources.backbone_weights import cache_dir

    return cache_dir() / "features"


def fixation_patches(rec: Recording, points: np.ndarray, seg_params: SegmentationParams | None = None,
                     patch_params: PatchParams | None = None) -> list[np.ndarray]:
    """The object patch (s, s, 3) uint8 of every fixation point (t, x, y)."""
    seg_params = seg_params or SegmentationParams()
    patch_params = patch_params or PatchParams()
    if rec.video is None:
        raise RecordingError(f"{rec.subject}: recording has no scene video")
    out = []
    for t, x, y in points:
        frame = rec.video.frame(frame_index_at(rec.video.frame_times, float(t)))
        gaze = np.clip([x, y], 0.0, 1.0)
        out.append(object_patch(frame, segment(frame, gaze, seg_params), params=patch_params))
    return out


def fixation_features(rec: Recording, fixations: np.ndarray | Sequence[Any], backbone_name: str | None = None,
                      seg_params: SegmentationParams | None = None, cache_dir: str | os.PathLike | None = None,
                      *, patch_params: PatchParams | None = None, progress: bool = True,
                      batch_size: int = 8, patch_workers: int = 2, cnn_threads: int | None = 1) -> np.ndarray:
    """(K, dim) float32 CNN features of the fixations' object patches, from the disk cache when possible.

    ``backbone_name`` None -> :data:`edge.backbones.DEFAULT_BACKBONE`; ``cache_dir`` None -> the gazegrasp
    cache dir's ``features/``. A tqdm progress bar goes to stderr when ``progress``. The CNN runs on batches
    of ``batch_size`` patches, in order, while ``patch_workers`` threads render, segment and cut the patches
    of the next batches (OpenCV and numpy, mostly outside the GIL). ``cnn_threads``: torch's intra-op threads
    for the CNN during this call (restored after; None leaves torch's setting). Cutting a patch costs more
    than its CNN forward (full-HD frames: ~47 ms against ~16 ms on 2 cores), so the cores are better spent on
    patches: on 2 cores, 2 patch workers beside a 1-thread CNN take 46-48 ms per fixation where 1 worker
    beside a 2-thread CNN took 70 (its spinning threads fight the patch thread). The default of 1 thread
    also makes the features independent of the machine's core count (torch splits its reductions by thread
    count: 1 and 2 threads differ by ~5e-6).
    """
    # imported here, not at the top: keeps start-up fast
    from edge.backbones import DEFAULT_BACKBONE, backbone_dim
    from sim_sources.backbone_weights import load_backbone

    if batch_size < 1 or patch_workers < 1 or (cnn_threads is not None and cnn_threads < 1):
        raise ValueError(f"batch_size, patch_workers and cnn_threads must be >= 1, got {batch_size}, "
                         f"{patch_workers}, {cnn_threads}")
    name = backbone_name or DEFAULT_BACKBONE
    dim = backbone_dim(name)
    seg_params = seg_params or SegmentationParams()
    patch_params = patch_params or PatchParams()
    points = fixation_points(fixations)
    if len(points) == 0:
        return np.zeros((0, dim), np.float32)
    key = cache_key(rec, points, name, seg_params, patch_params)
    directory = Path(cache_dir) if cache_dir is not None else default_cache_dir()
    path = directory / f"{rec.subject}-{name}-{key[:24]}.npz"
    cached = _read_cache(path, key, (len(points), dim))
    if cached is not None:
        return cached

    # imported here, not at the top: keeps start-up fast
    import torch

    backbone = load_backbone(name)
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    feats = np.empty((len(points), dim), np.float32)
    starts = list(range(0, len(points), batch_size))
    threads_before = torch.get_num_threads()
    # The batches are the same as one after the other, so the features are those of the backbone on each batch.
    with tqdm(total=len(points), desc=f"{rec.subject} {name} features", unit="fix", file=sys.stderr,
              disable=None if progress else True) as bar, \
            ThreadPoolExecutor(max_workers=patch_workers, thread_name_prefix="fixation-patches") as pool:
        def patches(start: int) -> Future:
            return pool.submit(fixation_patches, rec, points[start:start + batch_size], seg_params, patch_params)

        pending = deque(patches(s) for s in starts[:patch_workers])  # in flight, in order
        try:
            if cnn_threads is not None:
                torch.set_num_threads(cnn_threads)
            for i, start in enumerate(starts):
                batch = pending.popleft().result()
                if i + patch_workers < len(starts):
                    pending.append(patches(starts[i + patch_workers]))
                feats[start:start + len(batch)] = backbone.features(batch)
                bar.update(len(batch))
        finally:
            for f in pending:
                f.cancel()
            torch.set_num_threads(threads_before)
    _write_cache(path, key, feats, points)
    return feats


def _read_cache(path: Path, key: str, shape: tuple[int, int]) -> np.ndarray | None:
    if not path.is_file():
        return None
    try:
        with np.load(path, allow_pickle=False) as z:
            if str(z["key"]) != key or z["features"].shape != shape:
                return None
            return np.asarray(z["features"], dtype=np.float32)
    except Exception:  # unreadable/truncated cache: recompute
        return None


def _write_cache(path: Path, key: str, feats: np.ndarray, points: np.ndarray) -> None:
    try:
        with atomic_path(path, suffix=".tmp.npz") as tmp:
            np.savez(tmp, key=np.array(key), features=feats, points=points)
    except OSError as exc:  # read-only cache dir: results are still returned, just not cached
        print(f"feature cache: cannot write {path}: {exc}", file=sys.stderr)
