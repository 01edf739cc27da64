"""``gazegrasp recalibrate``: update a trained model with the first repetitions of a new session (no retraining).

    gazegrasp recalibrate --model OLD.npz --data SESSION_DIR --out NEW.npz [--reps 1] [--budget ROWS]
                          [--subject S] [--no-vision] [--cache DIR] [--json]

``SESSION_DIR``: a recording (``gazegrasp record`` during ``gazegrasp protocol``, a synthetic or MDS1 recording).
Its labels and visual cue are built as ``gazegrasp train`` builds them (:func:`peers.commands.train.
session_samples`), its first ``--reps`` repetitions sub-sampled at the model's training step are added to both
classifiers by the incremental KRLS update of :mod:`edge.recalibration` (same hyper-parameters, same ridge, same
cue scales), and the new model is written to ``--out``: a new ``model_id``, its parent's id in
``parent_model_id`` and every earlier id in ``lineage`` (``push-model`` of any earlier file rolls back).
``--budget`` bounds the stored training rows per classifier (oldest session's rows dropped first, evenly).
A session with another channel count or EMG rate than the model is refused (one line, exit 1). The remaining
repetitions of the session are scored with the old and the new model (accuracy per 100 ms sample, printed).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

from peers.runtime.arguments import add_data_argument, check_subject, positive_int
from peers.runtime.errors import RuntimeFailure, UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--model", required=True, type=Path, help="the model to update (.npz, gazegrasp train)")
    add_data_argument(parser, "the new session: a recording directory (gazegrasp record during gazegrasp protocol)")
    parser.add_argument("--out", required=True, type=Path, help="the recalibrated model file to write (npz)")
    parser.add_argument("--reps", type=positive_int, default=1,
                        help="update with the first REPS repetitions of the session (default 1)")
    parser.add_argument("--budget", type=positive_int, default=None,
                        help="maximum stored training rows per classifier (default: no bound)")
    parser.add_argument("--subject", default=None, help="subject id inside --data (e.g. S001)")
    parser.add_argument("--no-vision", action="store_true", help="ignore the session's video (EMG rows only)")
    parser.add_argument("--cache", default=None, help="feature cache directory")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")


def _accuracy(model, samples) -> float | None:
    """Accuracy of ``model`` on ``samples`` (EMG+visual main where a visual feature is held, else the fallback)."""
    # imported here, not at the top: keeps start-up fast
    import numpy as np

    if len(samples) == 0:
        return None
    scaled = model.scale({"emg": samples.emg})
    pred = model.fallback.predict(scaled)
    vis = np.flatnonzero(samples.has_visual)
    if model.visual_cues and len(vis):
        sub = samples.take(vis)
        cues = model.scale({"emg": sub.emg, **{c: sub.visual_table[sub.visual_index] for c in model.visual_cues}})
        pred[vis] = model.main.predict(cues)
    return float(np.mean(pred == samples.grasp))


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    import numpy as np

    from edge.evaluation import TrainParams
    from edge.recalibration import (
        ModelRecalibrator,
        RecalibrationError,
        check_session,
        first_repetitions,
        sample_stride,
    )
    from edge.recording import RecordingError
    from peers.runtime.model_files import load_model, save_model
    from peers.runtime.training import session_samples
    from sim_sources import load_recording

    t0 = time.perf_counter()
    if not args.model.is_file():
        raise UsageError(f"--model {args.model}: no such model file")
    if args.out.resolve() == args.model.resolve():
        raise UsageError("--out must differ from --model (the parent model is kept for rollback)")
    if args.out.parent != Path("") and not args.out.parent.is_dir():
        raise UsageError(f"--out {args.out}: directory {args.out.parent} does not exist")
    check_subject(args.data, args.subject)
    old = load_model(args.model)  # ModelError: one line, exit 1
    try:
        rec = load_recording(args.data, args.subject)
        if rec.labels is None:
            raise RecordingError(f"{args.data}: no labels (a recorded session needs the protocol's cues in "
                                 "events.log: run gazegrasp protocol while recording)")
        present = np.unique(rec.labels.best_repetition[rec.labels.best_repetition > 0])
        if len(present) < args.reps:  # known from the labels: refuse before the front end runs
            raise RecordingError(f"{args.data}: the session has {len(present)} repetition(s), fewer than the "
                                 f"{args.reps} asked for (--reps)")
    except (RecordingError, OSError) as exc:
        raise UsageError(str(exc)) from None
    why = check_session(old, rec.n_channels, rec.emg_fs)
    if why:
        raise RuntimeFailure(f"{args.data}: refused: {why}")
    try:
        samples, excluded, _, _, _ = session_samples(rec, TrainParams().dataset, bool(old.visual_cues)
                                                     and not args.no_vision, old.backbone, args.cache)
        first, rest = first_repetitions(samples, args.reps)
        stride = sample_stride(old, None)
        first, rest = first.every(stride), rest.every(stride)
        recal = ModelRecalibrator(old, args.budget)
        new, report = recal.update(first)
    except (RecalibrationError, RecordingError) as exc:
        raise RuntimeFailure(f"{args.data}: {exc}") from None
    path = save_model(new, args.out)
    summary = {"model": str(path), "model_id": new.info["model_id"], "parent_model_id": new.info["parent_model_id"],
               "lineage": new.info["lineage"], "subject": rec.subject, "reps": args.reps,
               "excluded_samples": excluded, "n_update": len(first), "n_scored": len(rest),
               "accuracy_before": _accuracy(old, rest), "accuracy_after": _accuracy(new, rest),
               "missing_classes": [new.class_names[list(new.class_ids).index(c)] for c in report["missing_classes"]],
               "classifiers": report["classifiers"], "budget": args.budget, "build_s": report["build_s"],
               "update_s": report["update_s"], "total_s": time.perf_counter() - t0}
    if args.json:
        print(json.dumps(summary))
        return 0
    print(f"wrote {path} (model_id {summary['model_id']}, parent {summary['parent_model_id']}): {rec.subject}, "
          f"{len(first)} rows of the first {args.reps} repetition(s); state {summary['build_s']:.2f} s, update "
          f"{summary['update_s']:.2f} s")
    for name, c in report["classifiers"].items():
        dropped = f", dropped {c['dropped']} old rows (budget {args.budget})" if c.get("dropped") else ""
        print(f"  {name:<8} +{c.get('added', 0)} rows -> {c.get('n_rows', '-')}{dropped}")
    if summary["accuracy_before"] is not None:
        print(f"  remaining repetitions ({len(rest)} samples): accuracy {100 * summary['accuracy_before']:.1f} % "
              f"before, {100 * summary['accuracy_after']:.1f} % after")
    if summary["missing_classes"]:
        print(f"gazegrasp recalibrate: warning: classes not in the update rows (their old rows kept): "
              f"{', '.join(summary['missing_classes'])}", file=sys.stderr)
    return 0
