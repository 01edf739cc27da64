"""``gazegrasp inspect --data PATH [--subject ID] [--json]``: summarize a recording (directory or MDS1 .mat
file); ``gazegrasp inspect --model FILE [--json]``: a model file (``.npz`` of ``gazegrasp train``);
``gazegrasp inspect --data DIR --preset NAME | --layout PATTERN --fs HZ`` (or an imported folder): a real dataset
of one file per repetition x class (:mod:`sim_sources.segment_summary`). The older
``gazegrasp inspect PATH`` (either kind) still works.

A model: ``--json`` prints ``model_id``, ``subject``, ``created``, ``grid``, ``cv_accuracy``, ``cues`` (and
``classes``, ``backbone``, ``n_train``, ``excluded_samples``); a file that fails validation exits 1 with the reason.
A recorded session labelled from protocol cues adds ``cue_labels`` (runs, movements, clock steps, excluded
spans per reason, excluded seconds).

Reports subject, duration (s), EMG rate and channels, gaze rate and valid fraction, video fps and size,
number of movements, EMG samples per grasp label, repetitions present. ``--json`` prints one JSON object
with the keys ``subject``, ``subjects``, ``format``, ``duration_s``, ``emg_fs``, ``emg_channels``, ``emg_samples``,
``gaze_fs``, ``gaze_samples``, ``gaze_valid_fraction``, ``video_fps``, ``video_size``, ``video_frames``,
``movements``, ``grasps`` (grasp id as a string -> sample count), ``repetitions`` (ids > 0 present).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path
from typing import Any

import numpy as np

from peers.runtime.arguments import add_data_argument, check_subject, data_path, positive_int
from peers.runtime.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_argument(parser, "recording directory, directory of subjects, S<NNN>_ex1.mat or .xdf", type=Path,
                      positional_alias=True)
    parser.add_argument("--model", type=Path, default=None, metavar="FILE",
                        help="a model file (.npz of gazegrasp train) to summarize instead of a recording")
    parser.add_argument("--subject", default=None, help="subject to inspect in a directory of subjects")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    # imported here, not at the top: keeps start-up fast
    from sim_sources.segments import add_layout_arguments

    add_layout_arguments(parser)  # a real dataset of one file per repetition x class (sim_sources.segment_summary)
    parser.add_argument("--workers", type=positive_int, default=1, metavar="N",
                        help="processes parsing a real dataset's files (default 1)")


def summarize(path: Path, subject: str | None = None) -> dict[str, Any]:
    # imported here, not at the top: keeps start-up fast
    from sim_sources import list_subjects, load_recording

    subjects = list_subjects(path)
    rec = load_recording(path, subject)
    grasps: dict[str, int] = {}
    repetitions: list[int] = []
    if rec.labels is not None and len(rec.labels):
        counts = np.bincount(np.asarray(rec.labels.grasp, np.int64).clip(0))
        grasps = {str(i): int(c) for i, c in enumerate(counts) if c}
        repetitions = sorted(int(r) for r in np.unique(rec.labels.repetition) if r > 0)
    video = rec.video
    return {
        "subject": rec.subject,
        "subjects": subjects,
        "format": str(rec.meta.get("format", "gazegrasp-recording")),
        "duration_s": round(rec.duration_s, 6),
        "emg_fs": rec.emg_fs,
        "emg_channels": rec.n_channels,
        "emg_samples": int(len(rec.emg)),
        "gaze_fs": round(rec.gaze_fs, 3),
        "gaze_samples": int(len(rec.gaze_t)),
        "gaze_valid_fraction": round(float(np.mean(rec.gaze_valid)), 4) if len(rec.gaze_valid) else 0.0,
        "video_fps": None if video is None else float(video.fps),
        "video_size": None if video is None else [int(video.size[0]), int(video.size[1])],
        "video_frames": None if video is None else int(len(video.frame_times)),
        "movements": len(rec.movements),
        "grasps": grasps,
        "repetitions": repetitions,
        **({"cue_labels": rec.meta["cue_labels"]} if "cue_labels" in rec.meta else {}),
    }


def _inspect_model(path: Path, args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from edge.model_io import model_card
    from peers.runtime.model_files import load_model

    model = load_model(path)  # a ModelError: one line, exit 1 (peers.cli)
    card = {**model_card(model), "tick_cost": tick_cost(model)}
    if args.json:
        print(json.dumps(card))
        return 0
    cv = card["cv_accuracy"]
    print(f"model        {card['model_id']}")
    print(f"subject      {card['subject']}   created {card['created']}")
    print(f"grid         {card['grid'] if isinstance(card['grid'], str) else json.dumps(card['grid'])}")
    print(f"cv accuracy  {'n/a' if cv is None else f'{cv:.3f}'}   cues {', '.join(card['cues'])}")
    print(f"classes      {', '.join(card['classes'])}")
    cost = card["tick_cost"]
    rows = ", ".join(f"{k} {v}" + (f" of {cost['source_rows'][k]}" if k in cost["source_rows"] else "")
                     for k, v in cost["rows"].items())
    print(f"per tick     rows {rows}; EMG term {cost['us_p50']:.0f} us p50 here "
          f"({cost['ticks_measured']} ticks, one thread)")
    return 0


def tick_cost(model, ticks: int = 300) -> dict:
    """The per-tick cost of the fusion peer's prediction with ``model``: the training rows each classifier's EMG
    term runs over (a reduced tick term's basis when the model has one) and the time of one EMG-only tick
    measured here (microseconds, p50 and p99 of ``ticks`` predictions of training vectors)."""
    # imported here, not at the top: keeps start-up fast
    from edge.online_predictor import OnlinePredictor

    predictor = OnlinePredictor(model)
    x = np.asarray(model.fallback.X_fit_["emg"], np.float32) / np.float32(model.cue_scales.get("emg", 1.0))
    rows = x[np.linspace(0, len(x) - 1, min(ticks, len(x))).astype(int)]
    times = []
    for row in rows:
        t0 = time.perf_counter()
        predictor.predict(row)
        times.append(time.perf_counter() - t0)
    us = np.asarray(times) * 1e6
    return {"rows": predictor.tick_rows,
            "source_rows": {k: t.source_rows for k, t in model.tick_terms.items()},
            "fit_rel_rmse": {k: t.fit_rel_rmse for k, t in model.tick_terms.items()},
            "us_p50": float(np.percentile(us, 50)), "us_p99": float(np.percentile(us, 99)),
            "ticks_measured": len(us)}


def _inspect_segments(path: Path, ds, args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from sim_sources.segment_summary import print_summary, summarize_segments

    if args.subject is not None and args.subject not in ds.subjects():
        raise UsageError(f"--subject {args.subject}: not in {path} (subjects: {', '.join(ds.subjects())})")
    info = summarize_segments(ds, args.subject, workers=args.workers)
    if args.json:
        print(json.dumps(info))
    else:
        print_summary(info)
    return 0


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from edge.taxonomy import GRASPS

    if args.model is not None:
        if args.data is not None:
            raise UsageError("give --data (a recording) or --model (a model file), not both")
        return _inspect_model(args.model, args)
    # imported here, not at the top: keeps start-up fast
    from sim_sources.segments import open_from_args

    path = data_path(args)
    ds = open_from_args(path, args)  # a real dataset (a layout given, or an imported folder)
    if ds is not None:
        return _inspect_segments(path, ds, args)
    if path.is_file() and path.suffix == ".npz":  # the older `inspect MODEL.npz`
        return _inspect_model(path, args)
    check_subject(str(path), args.subject)
    info = summarize(path, args.subject)  # a RecordingError: one line, exit 1 (peers.cli)
    if args.json:
        print(json.dumps(info))
        return 0
    vs = info["video_size"]
    print(f"subject      {info['subject']}  ({info['format']}; subjects here: {', '.join(info['subjects'])})")
    print(f"duration     {info['duration_s']:.1f} s")
    print(f"EMG          {info['emg_channels']} channels at {info['emg_fs']:.3f} Hz, {info['emg_samples']} samples")
    print(f"gaze         {info['gaze_fs']:.1f} Hz, {info['gaze_samples']} samples, "
          f"{100 * info['gaze_valid_fraction']:.1f} % valid")
    print("video        " + ("none" if vs is None else
                             f"{info['video_fps']:.1f} fps, {vs[0]}x{vs[1]}, {info['video_frames']} frames"))
    print(f"movements    {info['movements']}   repetitions {info['repetitions']}")
    if "cue_labels" in info:
        c = info["cue_labels"]
        print(f"cues         {len(c['runs'])} run(s), {c['clock_steps']} clock step(s), excluded "
              f"{c['excluded_s']:.1f} s: {json.dumps(c['excluded_spans'])}")
    print("samples per grasp label:")
    for gid, count in info["grasps"].items():
        name = GRASPS[int(gid)] if 0 <= int(gid) < len(GRASPS) else "?"
        print(f"  {int(gid):3d} {name:<24} {count:9d}  ({count / max(info['emg_fs'], 1e-9):7.1f} s)")
    return 0
