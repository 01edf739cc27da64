"""Causal evaluation: a recording replayed through the online :class:`edge.pipeline.FusionPipeline`.

:func:`run_recording` pushes a recording's EMG (10 ms chunks), gaze (one sample per message) and, through a
frame-fetch callback, its scene frames into the same pipeline object the fusion peer runs, in arrival order
(capture time + a transport delay), with the compute unit's clock = the recording's clock. The vision work is
a :class:`edge.vision_jobs.VirtualLatencyWorker`: each fixation's CNN feature becomes usable only after the
time the CNN really took on this machine (``vision_latency_s=None``) or after a fixed latency (0 = the
paper's offline setting, where the feature is there at the fixation). Everything else is what runs live:
causal front end, held features, EMG-only fallback before the first fixation, majority vote.

:func:`score_run` compares the commands with the labels at the window end of each command: accuracy of the
raw and of the voted predictions, and, on the raw predictions, the paper's MER and prediction delay after a
majority vote of every k (:mod:`edge.metrics`, restarted per repetition segment like the offline protocol).
Only commands of the test repetition are scored (``repetition``; rest belongs to the next movement, as in
:mod:`edge.datasets`). :func:`evaluate_online` runs a model over a recording with measured latency, with zero
latency and EMG-only, and reports the three side by side with the vision latency and the replay speed.

Timing of a run: ``wall_s`` is the wall time of the replay; ``realtime_factor`` = recording seconds / wall
seconds (vision included unless features are cached: pass ``feature_cache`` from a previous run).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from edge.cue_names import CNN
from edge.metrics import MAJORITY_VOTE_KS, accuracy, majority_vote, movement_error_rate, prediction_delay
from edge.pipeline import FusionPipeline, PipelineEvents, PipelineParams
from edge.recording import Labels, Recording
from edge.vision_jobs import DescribeFn, VirtualLatencyWorker


@dataclass(frozen=True)
class RunParams:
    """``chunk_s``: EMG push size; ``delay_s``: transport delay of every message (s); ``vision_latency_s``: None =
    measured CNN time, a number = fixed; ``pipeline``: scheduling/vote. The pipeline runs on the data clock
    (``PipelineParams.data_clock_delay_s = delay_s``): vision results are used from data time + delay + latency,
    as by a live peer receiving 10 ms chunks, so the push size changes the speed, never the result."""

    chunk_s: float = 0.1
    delay_s: float = 0.001
    vision_latency_s: float | None = None
    frame_size: tuple[int, int] | None = None  # (width, height) of fetched frames; None = native
    pipeline: PipelineParams = field(default_factory=PipelineParams)


@dataclass
class RunResult:
    """Commands of one replay (non-safe ones), in order: times ``t`` (s, window end), voted ``grasp``, ``raw``
    prediction, ``visual`` (the multi-cue model decided). Plus events, timings and the pipeline health."""

    t: np.ndarray
    grasp: np.ndarray
    raw: np.ndarray
    visual: np.ndarray
    fixations: list
    features: list
    vision_latency_s: np.ndarray
    duration_s: float
    wall_s: float
    rejected: int
    health: dict[str, Any]

    @property
    def realtime_factor(self) -> float:
        return self.duration_s / self.wall_s if self.wall_s > 0 else float("inf")


def _schedule(rec: Recording, segments: tuple[tuple[float, float], ...], chunk: int, delay: float):
    """Arrival-ordered events over the segments played back to back: rows (arrival, kind 0 EMG / 1 gaze,
    index, shift) where shift = compute-unit time − recording time of that segment."""
    rows = []
    c = segments[0][0]
    for r0, r1 in segments:
        shift = c - r0
        i0, i1 = int(np.searchsorted(rec.emg_t, r0)), int(np.searchsorted(rec.emg_t, r1))
        g0, g1 = int(np.searchsorted(rec.gaze_t, r0)), int(np.searchsorted(rec.gaze_t, r1))
        starts = np.arange(i0, i1, chunk)
        ends = np.minimum(starts + chunk, i1)
        rows.append(np.column_stack([rec.emg_t[ends - 1] + shift + delay, np.zeros(len(starts)), starts,
                                     ends, np.full(len(starts), shift)]))
        gi = np.arange(g0, g1)
        rows.append(np.column_stack([rec.gaze_t[gi] + shift + delay, np.ones(len(gi)), gi, gi + 1,
                                     np.full(len(gi), shift)]))
        c += r1 - r0
    ev = np.vstack(rows)
    return ev[np.lexsort((ev[:, 1], ev[:, 0]))]


def _unshift(segments: tuple[tuple[float, float], ...], t: np.ndarray) -> np.ndarray:
    """Recording time of compute-unit times ``t`` of a back-to-back replay of ``segments``."""
    lengths = np.array([r1 - r0 for r0, r1 in segments])
    c = segments[0][0] + np.concatenate([[0.0], np.cumsum(lengths)[:-1]])
    i = np.clip(np.searchsorted(c, t, side="right") - 1, 0, len(c) - 1)
    return t - c[i] + np.array([s[0] for s in segments])[i]


def run_recording(rec: Recording, predictor: Any, front_end: Any, describe: DescribeFn | None = None,
                  params: RunParams | None = None, segments: tuple[tuple[float, float], ...] | None = None,
                  feature_cache: dict | None = None, progress: Callable[[float], None] | None = None) -> RunResult:
    """Replay ``rec`` (or only ``segments`` = ((r0, r1), ...) recording seconds, played back to back as one
    session, like :mod:`sim_sources.replay_plan`) through a fresh pipeline around the given stages.

    ``describe=None`` and no cache → fixations are detected but never described (EMG-only run).
    Command times in the result are recording times.
    """
    # imported here, not at the top: keeps start-up fast
    import torch

    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # per-tick tensors are small: thread hand-offs cost more than they save (and
    try:  # spin badly on a loaded machine); restored afterwards for whoever trains in this process
        return _run(rec, predictor, front_end, describe, params, segments, feature_cache, progress)
    finally:
        torch.set_num_threads(threads)


def _run(rec, predictor, front_end, describe, params, segments, feature_cache, progress) -> RunResult:
    params = params or RunParams()
    if params.pipeline.data_clock_delay_s is None:
        params = replace(params, pipeline=replace(params.pipeline, data_clock_delay_s=params.delay_s))
    segments = ((float(rec.emg_t[0]), float(rec.emg_t[-1]) + 1.0),) if segments is None else tuple(segments)
    worker = None
    if describe is not None or feature_cache:
        worker = VirtualLatencyWorker(describe, params.vision_latency_s, cache=feature_cache)
    def fetch(t: float) -> np.ndarray:
        return rec.frame_at(float(_unshift(segments, np.array([t]))[0]), params.frame_size)

    pipe = FusionPipeline(front_end, predictor, worker, rec.emg_fs, rec.n_channels, params.pipeline,
                          frame_fetch=fetch if rec.video is not None else None, start=segments[0][0])
    chunk = max(1, int(round(params.chunk_s * rec.emg_fs)))
    ev = PipelineEvents()
    cmds: list = []
    w0 = time.perf_counter()
    sched = _schedule(rec, segments, chunk, params.delay_s)
    emg_t, emg, gaze_t, gaze_xy, gaze_valid = rec.emg_t, rec.emg, rec.gaze_t, rec.gaze_xy, rec.gaze_valid
    for n, (now, kind, i, j, shift) in enumerate(sched):
        i, j = int(i), int(j)
        if kind == 0:
            out = pipe.push_emg(float(emg_t[i]) + shift, np.asarray(emg[i:j]), float(now))
        else:
            out = pipe.push_gaze(gaze_t[i:j] + shift, gaze_xy[i:j], gaze_valid[i:j], float(now))
        cmds += out.commands
        ev.fixations += out.fixations
        ev.features += out.features
        if progress is not None and n % 2000 == 0:
            progress(float(now))
    t_last = float(sched[-1, 0]) if len(sched) else 0.0
    end = pipe.poll(t_last + 2 * params.pipeline.max_wait_s)
    cmds += end.commands
    ev.fixations += end.fixations
    wall = time.perf_counter() - w0
    cmds = [c for c in cmds if not c.safe]
    lat = np.array([f.latency_s for f in ev.features if f.applied], np.float64)
    t = _unshift(segments, np.array([c.t for c in cmds], np.float64))
    duration = float(sum(min(r1, emg_t[-1]) - r0 for r0, r1 in segments))
    return RunResult(t, np.array([c.grasp for c in cmds], np.int64),
                     np.array([c.raw_grasp for c in cmds], np.int64), np.array([CNN in c.cues for c in cmds]),
                     ev.fixations, ev.features + end.features, lat, duration, wall, pipe.rejected_total(),
                     pipe.health(t_last))


def command_labels(rec: Recording, t: np.ndarray, labels: Labels | None = None) -> tuple[np.ndarray, ...]:
    """(true grasp, assigned repetition, segment) at the EMG sample each command's window ends on."""
    # imported here, not at the top: keeps start-up fast
    from edge.datasets import assign_repetitions

    labels = labels if labels is not None else rec.labels
    if labels is None:
        raise ValueError(f"{rec.subject}: no labels to score against")
    idx = np.clip(np.searchsorted(rec.emg_t, np.asarray(t) - 0.25 / rec.emg_fs), 0, len(rec.emg_t) - 1)
    assigned, segment = assign_repetitions(labels.best_repetition)
    return np.asarray(labels.best_grasp)[idx].astype(np.int64), assigned[idx], segment[idx]


def score_run(rec: Recording, run: RunResult, repetition: int | None = None, labels: Labels | None = None,
              ks: tuple[int, ...] = MAJORITY_VOTE_KS) -> dict[str, Any]:
    """Accuracy (raw and voted), baseline (rest) accuracy, MER and delay per k, on the test repetition."""
    true, rep, seg = command_labels(rec, run.t, labels)
    keep = np.ones(len(true), bool) if repetition is None else rep == int(repetition)
    if not keep.any():
        raise ValueError(f"no command falls in repetition {repetition}")
    true, seg, raw, voted, t = true[keep], seg[keep], run.raw[keep], run.grasp[keep], run.t[keep]
    mer, delay = {}, {}
    for k in ks:
        v = majority_vote(raw, k, seg)
        mer[str(k)] = movement_error_rate(true, v, seg)
        delay[str(k)] = prediction_delay(true, v, t, seg)["delay_s"]
    return {"n": int(keep.sum()), "accuracy": accuracy(true, raw), "accuracy_voted": accuracy(true, voted),
            "baseline_accuracy": accuracy(true, np.zeros_like(true)),
            "visual_share": float(run.visual[keep].mean()), "mer": mer, "delay_s": delay}


def evaluate_online(rec: Recording, model: Any, describe: DescribeFn | None, repetition: int | None,
                    make_front_end: Callable[[], Any], params: RunParams | None = None,
                    labels: Labels | None = None, progress: bool = False,
                    segments: tuple[tuple[float, float], ...] | None = None) -> dict[str, Any]:
    """Measured-latency (online), zero-latency (paper-style offline) and EMG-only runs of ``model`` side by side.

    The CNN runs once (first run, timed); the zero-latency run reuses its features from the cache, so the
    two differ only in when the feature becomes usable.
    """
    # imported here, not at the top: keeps start-up fast
    from edge.online_predictor import OnlinePredictor

    params = params or RunParams()
    cache: dict = {}
    out: dict[str, Any] = {}
    runs = {"online": replace(params, vision_latency_s=None), "offline_zero_latency": replace(params,
                                                                                             vision_latency_s=0.0)}
    for name, p in runs.items():
        run = run_recording(rec, OnlinePredictor(model), make_front_end(), describe if name == "online" else None,
                            p, segments, feature_cache=cache if describe is not None else None)
        out[name] = score_run(rec, run, repetition, labels)
        out[name].update({"fixations": len(run.fixations), "rejected": run.rejected, "wall_s": run.wall_s,
                          "realtime_factor": run.realtime_factor})
        if name == "online":
            lat = run.vision_latency_s * 1e3
            out["vision_latency_ms"] = {"n": int(lat.size),
                                        "p50": float(np.percentile(lat, 50)) if lat.size else None,
                                        "p99": float(np.percentile(lat, 99)) if lat.size else None,
                                        "max": float(lat.max()) if lat.size else None}
        if progress:
            print(f"{name}: accuracy {out[name]['accuracy']:.3f} ({run.wall_s:.1f} s, "
                  f"{run.realtime_factor:.0f}x real time)", flush=True)
    run = run_recording(rec, OnlinePredictor(model), make_front_end(), None, params, segments)
    out["emg_only"] = score_run(rec, run, repetition, labels)
    out["emg_only"].update({"wall_s": run.wall_s, "realtime_factor": run.realtime_factor})
    out["offline_realtime_factor_cached"] = out["offline_zero_latency"]["realtime_factor"]
    out["repetition"] = repetition
    return out
