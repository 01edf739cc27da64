"""``gazegrasp train``: train the multi-cue KRLS model of one subject and write the model file.

    gazegrasp train --data DIR --subject S001 --out S001.model.npz [--grid paper|small] [--backbone NAME]
                    [--no-vision] [--repetitions 1 2 3] [--cache DIR] [--json]

The visual cue: fixations detected online-style by the front end (:func:`edge.frontend.process_recording`:
Bollinger onsets + gaze volatility, causal), the CNN feature of each detected fixation
(:func:`sim_sources.feature_cache.fixation_features`, segmented object patch through the backbone, cached on
disk), held from the fixation's detection time until the next one. ``--no-vision`` (or a recording without
video/gaze) trains the EMG-only model (main = fallback).

A session recorded with ``gazegrasp record`` while ``gazegrasp protocol`` ran trains directly
(``--data SESSION_DIR``): its labels come from the cues (:mod:`edge.cue_labels`), relabeled to the EMG
activity as the paper does (subjects react late to cues: :mod:`edge.relabel`), and the samples whose
200 ms window overlaps an excluded span (missing cues, interruptions, clock steps, ...) are left out and counted
(``excluded_samples`` in the model's info and the summary).

The training itself: :func:`peers.runtime.training.train_recording`.
"""

from __future__ import annotations

import argparse
import json
import time

from peers.runtime.arguments import (
    add_backbone_argument,
    add_data_argument,
    add_grid_argument,
    add_list_argument,
    check_subject,
)
from peers.runtime.errors import UsageError
from peers.runtime.training import DEFAULT_TICK_ROWS, format_choice, grid_by_name, tick_budget_rows, train_recording


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_argument(parser, "recording directory, directory of subjects, or MDS1 .mat")
    parser.add_argument("--subject", default=None, help="subject id inside --data (e.g. S001)")
    parser.add_argument("--out", required=True, help="model file to write (npz)")
    add_grid_argument(parser, "paper")
    add_backbone_argument(parser)
    parser.add_argument("--no-vision", action="store_true", help="EMG only (no fixations / CNN features)")
    add_list_argument(parser, "--repetitions", item=int, what="repetition numbers", example="1,2,3", default=None,
                      help="train on these repetitions (default: all)")
    parser.add_argument("--cache", default=None, help="feature cache directory")
    parser.add_argument("--tick-budget", type=tick_budget_rows, default=DEFAULT_TICK_ROWS, metavar="ROWS|all",
                        help="most training rows the fusion peer's per-tick EMG term runs over (a reduced set "
                             f"fitted to the full model, edge.reduced_set; default {DEFAULT_TICK_ROWS}; 'all': the "
                             "paper's full model)")
    parser.add_argument("--json", action="store_true", help="print a JSON summary on stdout")
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation import (
        segment_training as train_segments,  # real datasets of one file per repetition x class (issue 25)
    )

    train_segments.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    import resource

    from peers.evaluation.segments import uses_segments

    if uses_segments(args):
        # imported here, not at the top: keeps start-up fast
        from peers.evaluation.segment_training import main as segments_main

        return segments_main(args)

    # imported here, not at the top: keeps start-up fast
    from edge.model_io import model_card
    from edge.recording import RecordingError
    from peers.runtime.model_files import save_model
    from sim_sources import load_recording

    t0 = time.perf_counter()
    check_subject(args.data, args.subject)
    try:
        grid_by_name(args.grid)
        rec = load_recording(args.data, args.subject)
        if rec.labels is None:
            raise RecordingError(f"{args.data}: no labels (a recorded session needs the protocol's cues in "
                                 "events.log: run gazegrasp protocol while recording)")
    except (RecordingError, ValueError, OSError) as exc:
        raise UsageError(str(exc)) from None
    model = train_recording(rec, args.grid, args.backbone, not args.no_vision, args.cache, args.repetitions,
                            progress=True, tick_budget_rows=args.tick_budget)
    path = save_model(model, args.out)
    summary = {"model": str(path), "model_id": model.info["model_id"], "subject": rec.subject,
               "cv_accuracy": model_card(model)["cv_accuracy"], "excluded_samples": model.info["excluded_samples"],
               "classes": model.class_names,
               "cues": {k: v for k, v in model.cue_dims.items()}, "backbone": model.backbone,
               "chosen": model.info.get("chosen"), "n_train": model.info.get("n_train"),
               "n_fixations": model.info.get("n_fixations"), "tick_budget": model.info.get("tick_budget"),
               "total_s": time.perf_counter() - t0,
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if args.json:
        print(json.dumps(summary))
    else:
        print(f"wrote {path} (model_id {summary['model_id']}): {rec.subject}, {summary['n_train']} training samples, "
              f"{summary['n_fixations']} fixations, {summary['total_s']:.1f} s, peak {summary['peak_rss_mb']:.0f} MB")
        for name, c in (summary["chosen"] or {}).items():
            print("  " + format_choice(name, c))
    return 0
