"""``gazegrasp evaluate --online``: causal evaluation through the online fusion pipeline.

    gazegrasp evaluate --online --data DIR [--subjects ...] --out DIR [--grid small|paper] [--backbone NAME]
                       [--test-repetition R] [--vote-k K] [--no-vision] [--cache DIR] [--json]

Per subject and split (each repetition tested once, or only ``--test-repetition``): a model is trained on the
other three repetitions (:func:`peers.runtime.training.train_recording`: grid search with one fold per training
repetition, as the offline protocol), then the held-out repetition's stretches (each movement with the rest
before it, played back to back, as the demo replays them) go through :class:`edge.pipeline.FusionPipeline`
three times (:func:`edge.online_evaluation.evaluate_online`):

- ``online``: the CNN feature of each fixation is usable only after the time the CNN really took on this
  machine (segmentation + patch + backbone, measured per fixation), majority vote as in the fusion peer;
- ``offline_zero_latency``: the same features available at the fixation itself (the paper's offline setting;
  ``tests/test_pipeline_replay.py`` shows this equals the vectorized offline predictions);
- ``emg_only``: the model's EMG-only fallback throughout.

Reported per run: accuracy (raw and after the peer's majority vote), baseline (always rest), MER and
prediction delay per majority-vote k (paper's k set), share of commands with the visual cue; per split the
vision latency (p50/p99/max) and the replay speed. ``OUT/online_report.json`` holds everything.
"""

from __future__ import annotations

import logging
import time

import numpy as np

from edge.majority_vote import MajorityVoteParams
from edge.online_evaluation import RunParams, evaluate_online
from edge.pipeline import PipelineParams
from peers.runtime.training import train_recording
from sim_sources.replay_plan import repetition_segments

LOG = logging.getLogger(__name__)

RUNS = ("online", "offline_zero_latency", "emg_only")


def _mean(values):
    v = [x for x in values if x is not None and np.isfinite(x)]
    return float(np.mean(v)) if v else None


def evaluate_subject_online(rec, grid: str, backbone: str | None, vision: bool, cache, reps, vote_k: int | None,
                            progress: bool = True) -> dict:
    # imported here, not at the top: keeps start-up fast
    from edge.backbones import describe as describe_fn
    from edge.frontend import FrontEnd, FrontEndParams
    from sim_sources.backbone_weights import load_backbone

    all_reps = sorted(int(r) for r in np.unique(rec.labels.repetition) if r > 0)
    splits = []
    for test_rep in reps or all_reps:
        t0 = time.perf_counter()
        model = train_recording(rec, grid, backbone, vision, cache, [r for r in all_reps if r != test_rep])
        t_train = time.perf_counter() - t0
        describe = None
        if model.visual_cues:
            bb = load_backbone(model.backbone, num_threads=1)

            def describe(frame, xy, bb=bb):
                return describe_fn(frame, xy, bb)

        pipeline = PipelineParams() if vote_k is None else PipelineParams(vote=MajorityVoteParams(vote_k))
        segments = repetition_segments(rec.labels.repetition, rec.emg_t, test_rep)
        result = evaluate_online(rec, model, describe, test_rep,
                                 lambda: FrontEnd(rec.emg_fs, rec.n_channels, FrontEndParams()),
                                 RunParams(pipeline=pipeline), segments=segments)
        result.update({"train_s": t_train, "total_s": time.perf_counter() - t0,
                       "chosen": model.info.get("chosen"), "vote_k": pipeline.vote.k})
        splits.append(result)
        if progress:
            LOG.info(f"{rec.subject} repetition {test_rep}: " + ", ".join(
                f"{name} {100 * result[name]['accuracy']:.1f} %" for name in RUNS)
                     + f" (vision latency p50 {result['vision_latency_ms']['p50'] or 0:.0f} ms)")
    summary = {name: {"accuracy": _mean([s[name]["accuracy"] for s in splits]),
                      "accuracy_voted": _mean([s[name]["accuracy_voted"] for s in splits]),
                      "baseline_accuracy": _mean([s[name]["baseline_accuracy"] for s in splits]),
                      "mer": {k: _mean([s[name]["mer"][k] for s in splits]) for k in splits[0][name]["mer"]},
                      "delay_s": {k: _mean([s[name]["delay_s"][k] for s in splits])
                                  for k in splits[0][name]["delay_s"]}}
               for name in RUNS}
    summary["vision_latency_ms_p50"] = _mean([s["vision_latency_ms"]["p50"] for s in splits])
    summary["vision_latency_ms_p99"] = _mean([s["vision_latency_ms"]["p99"] for s in splits])
    summary["offline_realtime_factor_cached"] = _mean([s["offline_realtime_factor_cached"] for s in splits])
    return {"splits": splits, "summary": summary}
