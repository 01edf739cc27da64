"""The demo's synthetic subject and its model, made once and cached (``gazegrasp demo``, ``gazegrasp bench``,
the benchmarks that run the live system).

The cache directory: ``--cache DIR``, else ``$GAZEGRASP_CACHE_DIR/demo``, else ``~/.cache/gazegrasp/demo``. A
subject's key holds the generator's version and a model's the visual features' parameters, so a change never
reuses an old file.
"""

from __future__ import annotations

import hashlib
import json
import logging
import os
import time
from dataclasses import asdict
from pathlib import Path

LOG = logging.getLogger(__name__)

#: repetitions per task of the demo subject (the paper's protocol); training uses all but :data:`HELD_OUT`
REPETITIONS = 4
HELD_OUT = 4  # the repetition replayed live: never seen in training
#: EMG rate of the demo subject, Hz (the paper's armband)
EMG_FS = 2000.0
#: the tasks of ``gazegrasp bench``'s subject (and the tick benchmark's)
BENCH_TASKS = (0, 3, 6)


def cache_root(arg: str | None) -> Path:
    if arg:
        return Path(arg)
    base = os.environ.get("GAZEGRASP_CACHE_DIR")
    return (Path(base) if base else Path.home() / ".cache" / "gazegrasp") / "demo"


def log_step(msg: str) -> None:
    LOG.info(f"demo: {msg}")


def prepare_subject(root: Path, subject: str, seed: int, tasks: tuple[int, ...], emg_fs: float = EMG_FS) -> Path:
    """The subject's recording directory (generated once, then reused)."""
    # imported here, not at the top: keeps start-up fast
    from sim_sources import generate_subject, save_recording
    from sim_sources.synthetic import GENERATOR_VERSION

    # the generator's version is part of the key: a newer generator never reuses an older one's subject
    spec = [subject, seed, list(tasks)] + ([] if emg_fs == EMG_FS else [emg_fs]) + [f"gen{GENERATOR_VERSION}"]
    key = hashlib.sha1(json.dumps(spec).encode()).hexdigest()[:10]
    path = root / f"{subject}-{key}"
    if (path / "meta.json").exists():
        return path
    t0 = time.perf_counter()
    log_step(f"generating synthetic subject {subject} ({len(tasks)} tasks x {REPETITIONS} repetitions)...")
    rec = generate_subject(subject, seed=seed, tasks=tasks, repetitions=REPETITIONS, emg_fs=emg_fs)
    tmp = path.with_name(path.name + ".tmp")
    save_recording(rec, tmp)
    tmp.rename(path)
    log_step(f"subject saved to {path} ({time.perf_counter() - t0:.1f} s)")
    return path


def prepare_model(root: Path, rec_dir: Path, grid: str, backbone: str | None, vision: bool) -> Path:
    """Model trained on repetitions 1-3 (trained once, then reused)."""
    # imported here, not at the top: keeps start-up fast
    from edge.patches import PatchParams
    from edge.segmentation import SegmentationParams
    from peers.runtime.model_files import save_model
    from peers.runtime.training import train_recording
    from sim_sources import load_recording

    # the visual features' parameters are part of the key: a changed segmentation never reuses an old model
    feature_params = json.dumps([asdict(SegmentationParams()), asdict(PatchParams())], sort_keys=True, default=str)
    tag = hashlib.sha1(feature_params.encode()).hexdigest()[:8] if vision else "emg"
    path = root / f"{rec_dir.name}-model-{grid}-{backbone or 'default'}-{'vision' if vision else 'emg'}-{tag}.npz"
    if path.exists():
        return path
    t0 = time.perf_counter()
    log_step(f"training on repetitions 1-3 ({grid} grid{', with vision' if vision else ''})...")
    rec = load_recording(rec_dir)
    training = [r for r in range(1, REPETITIONS + 1) if r != HELD_OUT]
    model = train_recording(rec, grid, backbone, vision, root / "features", repetitions=training, progress=True)
    save_model(model, path)  # atomic: a crash never leaves a partial model to reuse
    log_step(f"model saved to {path} ({time.perf_counter() - t0:.1f} s): {model.info.get('chosen')}")
    return path
