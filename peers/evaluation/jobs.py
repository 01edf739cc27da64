"""The jobs of ``gazegrasp evaluate`` and their result store (one file per finished job, atomic writes).

Grain: **subject x split**, after one **prepare** job per subject. The paper's protocol per subject is the front
end (powerline filter, onsets, fixations, mDWT), the CNN feature of every detected fixation, the 10 ms sample set,
then 4 independent splits; one split's grid search serves three classifiers (EMG, CNN, EMG+CNN: see
:mod:`edge.evaluation`), so splitting further by classifier would repeat the search. So:

- :class:`PrepareJob` (one per subject and front-end setting): recording -> :class:`edge.datasets.SampleSet`,
  stored as ``STORE/prepare/<subject>-<key>.npz``. Minutes for a full subject (the CNN features dominate; they
  are also cached by :mod:`sim_sources.feature_cache`). Several variants with the same front end share it.
- :class:`SplitJob` (one per subject, setting and test repetition): reads the stored samples, runs
  :func:`edge.evaluation.evaluate_split`, stores ``STORE/split/<subject>-<key>-r<rep>.json``. The big ones: a
  full subject's split holds a ~18,000^2 kernel (:func:`split_memory_bytes`).

Keys are hashes of everything that changes a job's result (data path, subject, settings, :data:`JOB_VERSION`),
so a changed setting never reuses a stale file and a rerun with the same settings skips what is stored. Files
are written to a temporary name and renamed (``os.replace``), so a job killed mid-write leaves no partial
result: the job is simply run again.

Jobs run in worker processes (a local spawn pool or Dask workers): they take and return small picklable
objects, read the data and the store by path (on a cluster both must be visible at the same path on every
worker), and report a data problem as ``{"ok": False, "error": ...}`` rather than raising, so the driver can
tell a broken subject (reported, not retried) from a lost worker (retried).
"""

from __future__ import annotations

import hashlib
import io
import json
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from edge.json_values import json_safe
from peers.runtime.training import visual_cue
from sim_sources.atomic_files import atomic_write_bytes

JOB_VERSION = 1
_SAMPLE_FIELDS = ("t", "tick", "emg", "grasp", "repetition", "segment", "visual_index", "visual_table")


def _digest(obj) -> str:
    return hashlib.sha256(json.dumps(obj, sort_keys=True, default=str).encode()).hexdigest()[:16]


@dataclass(frozen=True)
class PrepareJob:
    """One subject's samples. ``params``: :class:`edge.evaluation.TrainParams` (only ``dataset`` is used)."""

    data: str
    subject: str
    params: object
    vision: bool
    relabel: bool
    backbone: str | None
    cache: str
    store: str
    threads: int = 1

    @property
    def key(self) -> str:
        return _digest({"v": JOB_VERSION, "data": self.data, "subject": self.subject, "vision": self.vision,
                        "relabel": self.relabel, "backbone": self.backbone,
                        "dataset": self.params.dataset.to_json()})

    @property
    def path(self) -> Path:
        return Path(self.store) / "prepare" / f"{self.subject}-{self.key}.npz"

    @property
    def name(self) -> str:
        return f"prepare {self.subject}"


@dataclass(frozen=True)
class SplitJob:
    """One split (test repetition) of one subject's stored samples under ``params`` (TrainParams)."""

    prepare: PrepareJob
    test_repetition: int
    params: object
    threads: int = 1

    @property
    def key(self) -> str:
        return _digest({"v": JOB_VERSION, "prepare": self.prepare.key, "test_repetition": self.test_repetition,
                        "params": self.params.to_json()})

    @property
    def path(self) -> Path:
        return Path(self.prepare.store) / "split" / f"{self.prepare.subject}-r{self.test_repetition}-{self.key}.json"

    @property
    def name(self) -> str:
        return f"split {self.prepare.subject} r{self.test_repetition}"


def write_json(path: Path, obj, indent: int | None = None) -> None:
    atomic_write_bytes(path, json.dumps(obj, indent=indent, allow_nan=False, default=json_default).encode())


def json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def save_samples(path: Path, samples, meta: dict) -> None:
    buf = io.BytesIO()
    np.savez(buf, meta=np.array(json.dumps(json_safe(meta), default=json_default)),
             **{k: getattr(samples, k) for k in _SAMPLE_FIELDS})
    atomic_write_bytes(path, buf.getvalue())


def load_samples(path: Path):
    """(SampleSet, meta dict) of a stored prepare job."""
    # imported here, not at the top: keeps start-up fast
    from edge.datasets import SampleSet

    with np.load(path, allow_pickle=False) as z:
        return SampleSet(**{k: z[k] for k in _SAMPLE_FIELDS}), json.loads(str(z["meta"]))


def load_prepare_meta(path: Path) -> dict | None:
    """The meta of a stored prepare job, None if absent or unreadable (then the job is run again)."""
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            z["emg"]  # noqa: B018  (a truncated file fails here, not in the split jobs)
            return meta
    except (OSError, ValueError, KeyError, EOFError):
        return None


def load_split(path: Path) -> dict | None:
    """A stored split result, None if absent or unreadable."""
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    return obj.get("split") if isinstance(obj, dict) and obj.get("format") == "gazegrasp-eval-split" else None


def split_memory_bytes(n_train: int, n_hyper: int, n_folds: int, grid) -> int:
    """Peak memory estimate of a split job (bytes), float32 kernels.

    Fit: the kernel matrix plus one cue's kernel being added (2 n_train^2). Grid search: one N^2 distance per cue,
    then per fold exp(-gamma D) of every (cue, gamma) for training and validation rows and the weighted sum and
    its copy (n_t = N (F-1)/F). Plus 0.6 GB for the interpreter, torch and the samples.
    """
    n_t = n_hyper * max(n_folds - 1, 1) // max(n_folds, 1)
    n_v = n_hyper - n_t
    n_gammas = sum(len(g) for g in grid.gammas)
    search = len(grid.cues) * n_hyper**2 + n_gammas * (n_t**2 + n_v * n_t) + 2 * n_t**2
    return int(4 * max(2 * n_train**2, search) + 0.6e9)


def prepare_memory_bytes(data: str, subject: str) -> int:
    """Peak memory estimate of a prepare job (bytes): 1 GB + 8x the subject's data files (video excluded);
    4 GB when the data are not visible from here (a cluster whose client does not mount the data)."""
    p = Path(data)
    for cand in (p / subject, p / f"{subject}_ex1.mat", p):
        if cand.is_dir() and (cand / "meta.json").is_file():
            size = sum(f.stat().st_size for f in cand.rglob("*") if f.is_file() and "frames" not in f.name)
            return int(1e9 + 8 * size)
        if cand.is_file():
            return int(1e9 + 8 * cand.stat().st_size)
    return int(4e9)


def _set_threads(n: int) -> None:
    # imported here, not at the top: keeps start-up fast
    import torch

    if n >= 1 and torch.get_num_threads() != n:
        torch.set_num_threads(n)


def _failure(exc: BaseException, t0: float) -> dict:
    where = traceback.extract_tb(exc.__traceback__)[-1] if exc.__traceback__ else None
    at = f" (at {Path(where.filename).name}:{where.lineno})" if where else ""
    return {"ok": False, "error": f"{type(exc).__name__}: {exc}{at}", "seconds": time.perf_counter() - t0}


def run_prepare(job: PrepareJob) -> dict:
    """Run (or find stored) one prepare job. Returns {"ok", "path", "seconds", "meta" | "error", "reused"}."""
    t0 = time.perf_counter()
    meta = load_prepare_meta(job.path)
    if meta is not None:
        return {"ok": True, "path": str(job.path), "seconds": 0.0, "meta": meta, "reused": True}
    try:
        _set_threads(job.threads)
        # imported here, not at the top: keeps start-up fast
        from edge.datasets import recording_samples
        from edge.frontend import process_recording
        from sim_sources import is_synthetic, load_recording

        rec = load_recording(job.data, job.subject)
        t_load = time.perf_counter() - t0
        front = process_recording(rec, job.params.dataset.frontend)
        t1 = time.perf_counter()
        times = feats = name = None
        if job.vision:
            times, feats, name = visual_cue(rec, front, job.backbone, job.cache, progress=False)
        t2 = time.perf_counter()
        samples = recording_samples(rec, job.params.dataset, job.relabel, times, feats, front)
        t3 = time.perf_counter()
        sampling = job.params.dataset.sampling
        reps = [int(r) for r in np.unique(samples.repetition)]
        sizes = {}
        for r in reps:
            train_all = samples.repetitions([x for x in reps if x != r])
            sizes[str(r)] = {"n_train": len(train_all.every(sampling.stride(sampling.train_step_s))),
                             "n_hyper": len(train_all.every(sampling.stride(sampling.hyper_step_s)))}
        meta = {"subject": rec.subject, "requested_subject": job.subject,
                "synthetic": is_synthetic(rec.meta),
                "backbone": name, "n_fixations": 0 if times is None else len(times), "n_samples": len(samples),
                "has_visual_fraction": float(np.mean(samples.has_visual)) if len(samples) else 0.0,
                "classes": [int(c) for c in np.unique(samples.grasp)], "repetitions": reps, "split_sizes": sizes,
                "timing_s": {"load": t_load, "frontend": t1 - t0 - t_load, "vision": t2 - t1, "samples": t3 - t2}}
        save_samples(job.path, samples, meta)
        return {"ok": True, "path": str(job.path), "seconds": time.perf_counter() - t0, "meta": meta,
                "reused": False}
    except Exception as exc:  # a broken or missing subject: reported with its reason, the others go on
        return _failure(exc, t0)


def run_split(job: SplitJob) -> dict:
    """Run (or find stored) one split job. Returns {"ok", "path", "seconds" | "error", "reused"}."""
    t0 = time.perf_counter()
    if load_split(job.path) is not None:
        return {"ok": True, "path": str(job.path), "seconds": 0.0, "reused": True}
    try:
        _set_threads(job.threads)
        # imported here, not at the top: keeps start-up fast
        from edge.evaluation import evaluate_split

        samples, _ = load_samples(job.prepare.path)
        split = evaluate_split(samples, job.test_repetition, job.params)
        write_json(job.path, {"format": "gazegrasp-eval-split", "version": JOB_VERSION, "key": job.key,
                              "subject": job.prepare.subject, "split": json_safe(split)})
        return {"ok": True, "path": str(job.path), "seconds": time.perf_counter() - t0, "reused": False}
    except Exception as exc:
        return _failure(exc, t0)


def run_job(job: PrepareJob | SplitJob) -> dict:
    """The one entry point executors call (picklable by reference: ``peers.evaluation.jobs.run_job``)."""
    return run_prepare(job) if isinstance(job, PrepareJob) else run_split(job)
