"""``gazegrasp inspect --data PATH [--subject ID] [--json]``: summarize a recording (directory or MDS1 .mat
file); ``gazegrasp inspect --model FILE [--json]``: a model file (``.npz`` of ``gazegrasp train``);
``gazegrasp inspect --data DIR --preset NAME | --layout PATTERN --fs HZ`` (or an imported folder): a real dataset
of one file per repetition x class (:mod:`peers.commands.segment_summary`). The older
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
from pathlib import Path
from typing import Any

import numpy as np

from peers.arguments import add_data_argument, data_path
from peers.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_argument(parser, "recording directory, directory of subjects, S<NNN>_ex1.mat or .xdf", type=Path,
                      positional_alias=True)
    parser.add_argument("--model", type=Path, default=None, metavar="FILE",
                        help="a model file (.npz of gazegrasp train) to summarize instead of a recording")
    parser.add_argument("--subject", default=None, help="subject to inspect in a directory of subjects")
    parser.add_argument("--json", action="store_true", help="print one JSON object")
    from sim_sources.segments import add_layout_arguments

    add_layout_arguments(parser)  # a real dataset of one file per repetition x class (peers.commands.segment_summary)


def summarize(path: Path, subject: str | None = None) -> dict[str, Any]:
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
    from edge.model_io import model_card
    from peers.model_files import load_model

    card = model_card(load_model(path))  # a ModelError: one line, exit 1 (peers.cli)
    if args.json:
        print(json.dumps(card))
        return 0
    cv = card["cv_accuracy"]
    print(f"model        {card['model_id']}")
    print(f"subject      {card['subject']}   created {card['created']}")
    print(f"grid         {card['grid'] if isinstance(card['grid'], str) else json.dumps(card['grid'])}")
    print(f"cv accuracy  {'n/a' if cv is None else f'{cv:.3f}'}   cues {', '.join(card['cues'])}")
    print(f"classes      {', '.join(card['classes'])}")
    return 0


def _inspect_segments(path: Path, layout, args: argparse.Namespace) -> int:
    from peers.commands.segment_summary import print_summary, summarize_segments
    from sim_sources.segments import open_segments

    ds = open_segments(path, layout)
    if args.subject is not None and args.subject not in ds.subjects():
        raise UsageError(f"--subject {args.subject}: not in {path} (subjects: {', '.join(ds.subjects())})")
    info = summarize_segments(ds, args.subject)
    if args.json:
        print(json.dumps(info))
    else:
        print_summary(info)
    return 0


def main(args: argparse.Namespace) -> int:
    from edge.taxonomy import GRASPS

    if args.model is not None:
        if args.data is not None:
            raise UsageError("give --data (a recording) or --model (a model file), not both")
        return _inspect_model(args.model, args)
    from sim_sources.segments import is_imported, layout_from_args

    layout = layout_from_args(args)
    path = data_path(args)
    if layout is not None or is_imported(path):
        return _inspect_segments(path, layout, args)
    if path.is_file() and path.suffix == ".npz":  # the older `inspect MODEL.npz`
        return _inspect_model(path, args)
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
