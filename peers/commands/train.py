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

Python entry point for the demo: :func:`train_recording`.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from edge.reduced_set import DEFAULT_TICK_BUDGET
from peers.arguments import (
    add_backbone_argument,
    add_data_argument,
    add_grid_argument,
    add_list_argument,
    check_subject,
)

GRIDS = ("paper", "small")


def grid_by_name(name: str):
    """"paper" (IV-B), "small" (demo), or a JSON file of :meth:`edge.model_selection.GridSpec.to_json` fields."""
    from edge.model_selection import GridSpec

    if name == "paper":
        return GridSpec()
    if name == "small":
        return GridSpec.small()
    if name.endswith(".json"):
        return GridSpec.from_json({**GridSpec().to_json(), **json.loads(Path(name).read_text())})
    raise ValueError(f"unknown grid {name!r}; expected one of {GRIDS} or a .json file")


def visual_cue(rec, frontend_output, backbone: str | None = None, cache_dir: str | Path | None = None,
               progress: bool = True) -> tuple[np.ndarray | None, np.ndarray | None, str | None]:
    """(fixation detection times (K,) s, features (K, dim), backbone name) of a recording; Nones without video.

    ``frontend_output``: :func:`edge.frontend.process_recording` of ``rec`` (its fixation start events).
    """
    if rec.video is None or len(rec.gaze_t) == 0:
        return None, None, None
    from edge.backbones import DEFAULT_BACKBONE
    from sim_sources.feature_cache import fixation_features

    name = backbone or DEFAULT_BACKBONE
    fixations = [f for f in frontend_output.fixations if not f.ended]
    if not fixations:
        return None, None, name
    feats = np.asarray(fixation_features(rec, fixations, name, None, cache_dir, progress=progress), np.float32)
    times = np.array([f.t for f in fixations], np.float64)
    keep = np.r_[True, np.diff(times) > 0]  # one feature per detection time (hold needs increasing times)
    return times[keep], feats[keep], name


DEFAULT_TICK_ROWS = DEFAULT_TICK_BUDGET.rows


def tick_budget_rows(text: str) -> int | None:
    """``--tick-budget``: a positive row count, or "all" (None: the full model on the tick path)."""
    if text.strip().lower() == "all":
        return None
    try:
        rows = int(text)
    except ValueError:
        rows = 0
    if rows < 1:
        raise argparse.ArgumentTypeError(f"expected a row count >= 1 or 'all', got {text!r}")
    return rows


def train_recording(rec, grid: str = "paper", backbone: str | None = None, vision: bool = True,
                    cache_dir: str | Path | None = None, repetitions=None, progress: bool = False,
                    tick_budget_rows: int | None = DEFAULT_TICK_ROWS):
    """Train a :class:`edge.model_io.GraspModel` for ``rec`` (the demo calls this). ``grid``: "paper" | "small".
    ``tick_budget_rows``: the most training rows on the per-tick path (:mod:`edge.reduced_set`; None: all)."""
    from edge.datasets import recording_samples
    from edge.evaluation import TrainParams, train_model
    from edge.frontend import process_recording
    from edge.reduced_set import TickBudgetParams

    params = TrainParams(grid=grid_by_name(grid))
    times = feats = name = None
    t0 = time.perf_counter()
    front = process_recording(rec, params.dataset.frontend)
    t1 = time.perf_counter()
    if vision:
        times, feats, name = visual_cue(rec, front, backbone, cache_dir)
    t2 = time.perf_counter()
    samples = recording_samples(rec, params.dataset, True, times, feats, front)
    excluded = 0
    spans = rec.meta.get("excluded_spans") or []
    if spans:
        from edge.cue_labels import excluded_mask

        drop = excluded_mask(samples.t, spans, params.dataset.frontend.mdwt.window_s)
        excluded = int(drop.sum())
        samples = samples.take(np.flatnonzero(~drop))
    model = train_model(rec, params, backbone=name, repetitions=repetitions, progress=progress, samples=samples,
                        tick_budget=TickBudgetParams(tick_budget_rows))
    model.info.update({"frontend_s": t1 - t0, "vision_s": t2 - t1, "total_s": time.perf_counter() - t0,
                       "grid_name": grid if grid in GRIDS else Path(grid).name, "excluded_samples": excluded,
                       "cue_labels": rec.meta.get("cue_labels")})
    model.info["n_fixations"] = 0 if times is None else len(times)
    return model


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
    from peers.commands import train_segments  # real datasets of one file per repetition x class (issue 25)

    train_segments.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    import resource

    from peers.commands.evaluate_segments import uses_segments

    if uses_segments(args):
        from peers.commands.train_segments import main as segments_main

        return segments_main(args)

    from edge.model_io import model_card
    from edge.recording import RecordingError
    from peers.errors import UsageError
    from peers.model_files import save_model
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


def format_choice(name: str, c: dict) -> str:
    """One line per classifier: CV accuracy, weights, lambda and gammas as powers of two, grid edges."""
    def power(v):
        return "-" if v is None else f"2^{np.log2(v):.0f}"

    parts = [f"{name:<8} cv accuracy {100 * c.get('cv_accuracy', float('nan')):5.1f} %",
             f"w_emg {c.get('w_emg', 1.0):.2f}", f"lambda {power(c.get('lambda'))}"]
    if c.get("gamma_emg") is not None:
        parts.append(f"gamma_emg {power(c['gamma_emg'])}")
    if c.get("gamma_cnn") is not None:
        parts.append(f"gamma_cnn {power(c['gamma_cnn'])}")
    edges = c.get("grid_edges") or []
    line = ", ".join(parts)
    return line + (f"  (at a grid edge: {', '.join(edges)}; widen the grid?)" if edges else "")
