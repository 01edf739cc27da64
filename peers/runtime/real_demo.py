"""``gazegrasp demo --data DIR --preset NAME|--layout ... --subject S``: the whole loop live on a REAL subject.

    gazegrasp demo --data DIR --preset contraction-intensity --subject 1 [--train Ramp --test 20P,50P]
                   [--speed 4] [--grid paper] [--gap-ms 100] [--json]

1. Trains the method's EMG-only model on the subject's training files (:func:`edge.real_evaluation.
   train_method_model`, what ``gazegrasp train --preset`` writes), cached by dataset, subject, split and method
   settings (``--cache``, as the synthetic demo).
2. Offline reference: the same model on the test files' windows (``--window-ms`` every ``--step-ms``, inside
   each file: :func:`edge.real_evaluation.window_ends`), features by :func:`edge.real_evaluation.method_features`.
3. Starts a router, the fusion peer (EMG-only, vote over 1: each command is the window's own prediction), the
   actuator, then the armband peer replaying the test files (:mod:`sim_sources.segment_replay`: each file a
   segment at the dataset's rate, ``--gap-ms`` between files) on loopback.
4. Live window accuracy: every command whose EMG window (its ``source_t["emg"]``, the device time of the window's
   last sample) ends where an offline window ends is scored against its file's class; the summary gives it
   beside the offline accuracy on all windows and on the same windows, the share of windows that got a live
   command, files and samples published, the front end's restarts at gaps, commands whose window straddled the
   start of a file (must be 0: files are never glued), latency. ``--json``: the same as one object.

Exit 0 only if every peer exited normally, every sample of every test file was published and commands arrived.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import logging
import os
import subprocess
import time
from pathlib import Path
from typing import Any

import numpy as np

from peers.evaluation.segments import (
    _labelled,
    _split_field,
    add_mdwt_arguments,
    check_plan,
    params_from_args,
    selections,
)
from peers.runtime.arguments import add_list_argument, positive_float
from peers.runtime.demo_subject import cache_root
from peers.runtime.errors import UsageError
from sim_sources.segment_replay import DEFAULT_GAP_S, PlacedSegment, locate, segment_starts, select_replay
from sim_sources.segments import add_layout_arguments, open_from_args

LOG = logging.getLogger(__name__)

#: layout options handed on to the armband peer as given (dest -> flag)
LAYOUT_FLAGS = {"layout": "--layout", "preset": "--preset", "fs": "--fs", "units": "--units", "scale": "--scale",
                "classes": "--classes", "rest_class": "--rest-class", "variable": "--variable",
                "label_variable": "--label-variable", "fs_variable": "--fs-variable", "delimiter": "--delimiter",
                "channels": "--channels"}
#: the armband's replay starts this long after it is spawned, s (its interpreter starts meanwhile)
REPLAY_START_DELAY_S = 3.0


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The real-data options of ``gazegrasp demo`` (the synthetic demo's own options stay as they are)."""
    add_layout_arguments(parser)
    g = parser.add_argument_group("real datasets (with --preset/--layout)")
    g.add_argument("--data", default=None, metavar="DIR", help="the dataset's root folder")
    add_list_argument(g, "--train", what="split values", example="Ramp", default=None,
                      help="training files: values of the split/session field (default: the preset's)")
    add_list_argument(g, "--test", what="split values", example="20P,50P", default=None,
                      help="files replayed live: values of the split/session field (default: the preset's)")
    g.add_argument("--window-ms", type=float, default=200.0, help="analysis window, ms (default 200)")
    g.add_argument("--step-ms", type=float, default=50.0, help="scored window step, ms (default 50)")
    add_mdwt_arguments(g)
    g.add_argument("--mains-hz", type=float, default=None, help="powerline frequency (default: the dataset's)")
    g.add_argument("--gap-ms", type=positive_float, default=DEFAULT_GAP_S * 1e3,
                   help=f"pause between two replayed files, ms (default {DEFAULT_GAP_S * 1e3:g})")


def uses_segments(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "layout", None) or getattr(args, "preset", None))


def _log(msg: str) -> None:
    LOG.info(f"demo: {msg}")


def plan(args: argparse.Namespace):
    """(dataset, subject, training infos, test infos, RealEvalParams) of the command line; UsageError (one line)
    on any bad name, before any work."""
    # imported here, not at the top: keeps start-up fast
    from edge.real_evaluation import RealEvalError, check_raw

    if not args.data:
        raise UsageError("--data DIR is required with --preset/--layout")
    ds = open_from_args(os.path.abspath(args.data), args)
    try:
        check_raw(ds.kind)
    except RealEvalError as exc:
        raise UsageError(str(exc)) from exc
    subject = str(args.subject)
    train, test = selections(args, ds, getattr(args, "preset", None))
    split = _split_field(ds)
    if set(test) != {split}:
        raise UsageError(f"the live replay selects test files by the {split or 'split/session'} field: give --test")
    check_plan(ds, [subject], train, test)
    args.methods = None
    params = params_from_args(args)
    try:
        params.windows.lengths(ds.fs)
    except RealEvalError as exc:
        raise UsageError(str(exc)) from exc
    return ds, subject, ds.select(subject, **train), select_replay(ds, subject, test), train, test, params


def prepare_model(root: Path, args, ds, subject: str, train_infos, train: dict, params) -> Path:
    """The model trained on ``train_infos`` (trained once, then reused; the key covers everything it depends on)."""
    # imported here, not at the top: keeps start-up fast
    from edge.real_evaluation import train_method_model
    from peers.runtime.model_files import save_model

    files = [(i.relpath, os.path.getsize(i.path)) for i in train_infos]
    spec = [str(ds.root), ds.layout.pattern, ds.fs, subject, train, params.to_json(), files]
    key = hashlib.sha1(json.dumps(spec, sort_keys=True, default=str).encode()).hexdigest()[:12]
    path = root / f"real-S{subject}-{key}.npz"
    if path.exists():
        return path
    t0 = time.perf_counter()
    _log(f"training on {len(train_infos)} files of subject {subject} ({train})...")
    classes = ds.classes()
    segments = _labelled(ds, train_infos, list(classes))
    model = train_method_model(segments, ds.fs, ds.n_channels, list(classes.values()), params,
                               {"subject": subject, "dataset": getattr(args, "preset", None) or ds.layout.pattern,
                                "train": train, "class_labels": list(classes), "grid_name": args.grid},
                               progress=True)
    tmp = path.with_suffix(".tmp.npz")
    save_model(model, tmp)
    tmp.rename(path)
    _log(f"model saved to {path} ({time.perf_counter() - t0:.1f} s): {model.info.get('chosen')}")
    return path


def offline_reference(model, ds, test_infos, params, gap_s: float):
    """The test files on the replay timeline and the model's prediction of each of their windows:
    (placed segments, [(window ends (K,), class index, predictions (K,))] per file)."""
    # imported here, not at the top: keeps start-up fast
    from edge.frontend import config_from_json
    from edge.online_predictor import OnlinePredictor
    from edge.real_evaluation import method_features, window_ends

    predictor = OnlinePredictor(model)
    frontend = config_from_json((model.feature_settings or {}).get("frontend"))
    labels = list(ds.classes())
    lengths, per_file = [], []
    for info, seg in zip(test_infos, ds.iter_segments(test_infos), strict=True):
        ends = window_ends(len(seg.emg), ds.fs, params.windows)
        pred = predictor.predict_many(method_features(seg.emg, ds.fs, ends, frontend))[0] if len(ends) else \
            np.zeros(0, np.int64)
        lengths.append(len(seg.emg))
        per_file.append((ends, labels.index(info.label), np.asarray(pred, np.int64)))
    starts = segment_starts(lengths, ds.fs, gap_s)
    placed = [PlacedSegment(i.relpath, i.label, float(s), n) for i, s, n in zip(test_infos, starts, lengths,
                                                                                 strict=True)]
    return placed, per_file


def score(commands, placed, per_file, fs: float, window: int) -> dict[str, Any]:
    """Live vs offline on the windows (module doc). ``commands``: [(receipt time, wire.GraspCommand)]."""
    live = [c for _, c in commands if c.source_t]
    t = np.array([c.source_t["emg"] for c in live], np.float64)
    k, end = locate(placed, fs, t) if len(live) else (np.zeros(0, np.int64), np.zeros(0, np.int64))
    straddling = int(np.sum((k >= 0) & (end < window)))  # a window reaching back into the gap / previous file
    outside = int(np.sum(k < 0))
    n_total = sum(len(e) for e, _, _ in per_file)
    correct_off = sum(int(np.sum(p == lab)) for _, lab, p in per_file)
    hits = live_ok = off_same = agree = 0
    seen: set[tuple[int, int]] = set()
    per_file_hits = [0] * len(per_file)
    for c, kk, ee in zip(live, k.tolist(), end.tolist(), strict=True):
        if kk < 0 or (kk, ee) in seen:
            continue
        ends, lab, pred = per_file[kk]
        j = int(np.searchsorted(ends, ee))
        if j >= len(ends) or ends[j] != ee:
            continue  # a 10 ms command between two scored windows
        seen.add((kk, ee))
        hits += 1
        per_file_hits[kk] += 1
        live_ok += int(c.grasp == lab)
        off_same += int(pred[j] == lab)
        agree += int(c.grasp == pred[j])
    return {"windows": n_total, "windows_live": hits, "coverage": hits / n_total if n_total else None,
            "accuracy_live": live_ok / hits if hits else None,
            "accuracy_offline": correct_off / n_total if n_total else None,
            "accuracy_offline_same_windows": off_same / hits if hits else None,
            "live_equals_offline": agree / hits if hits else None,
            "commands": len(commands), "commands_scored_windows": hits, "commands_outside_files": outside,
            "commands_straddling_file_start": straddling,
            "windows_live_per_file": [f"{h}/{len(e)}" for h, (e, _, _) in zip(per_file_hits, per_file, strict=True)]}


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from peers.runtime.fleet import DEVICE_EXIT_WAIT_S, IN_FLIGHT_S, REPLAY_OVERRUN_S, LoopbackFleet
    from peers.runtime.model_files import load_model

    t0 = time.perf_counter()
    ds, subject, train_infos, test_infos, train, test, params = plan(args)
    timings: dict[str, float] = {}
    root = cache_root(args.cache) / "real"
    root.mkdir(parents=True, exist_ok=True)
    model_path = prepare_model(root, args, ds, subject, train_infos, train, params)
    timings["train_s"] = time.perf_counter() - t0
    model = load_model(model_path)
    t1 = time.perf_counter()
    gap_s = args.gap_ms / 1e3
    placed, per_file = offline_reference(model, ds, test_infos, params, gap_s)
    timings["offline_s"] = time.perf_counter() - t1
    n_samples = sum(p.n_samples for p in placed)
    duration = placed[-1].start_t + placed[-1].n_samples / ds.fs
    run_dir = root / "run"
    run_dir.mkdir(exist_ok=True)

    commands: list = []
    with LoopbackFleet(run_dir, args.port or None, device_wait_s=DEVICE_EXIT_WAIT_S) as fleet:
        flags = fleet.flags
        # a replay faster than real time runs the armband's clock at --speed x: the fusion's clock map (a rate-1
        # offset fit) would step at every probe, so it then takes the replay's device times as they are
        sync = [] if args.speed == 1 else ["--no-clock-sync"]
        fleet.start("fusion", ["fusion", *flags, "--model", str(model_path), "--no-vision", "--vote-k", "1", *sync,
                               "--json"])
        fleet.start("actuator", ["actuator", *flags, "--json"])
        _log(f"waiting for the fusion peer (model {model_path.name})...")
        fleet.wait_present({"fusion", "actuator"})
        layout_argv = [a for dest, flag in LAYOUT_FLAGS.items() if getattr(args, dest, None) is not None
                       for a in (flag, str(getattr(args, dest)))]
        layout_argv += [a for g in (getattr(args, "exclude", None) or []) for a in ("--exclude", g)]
        start = time.monotonic() + REPLAY_START_DELAY_S
        split = next(iter(test))
        armband = fleet.start("armband", ["armband", *flags, "--data", str(ds.root), *layout_argv,
                                          "--subject", subject, "--split", ",".join(test[split]),
                                          "--speed", str(args.speed), "--gap-ms", str(args.gap_ms),
                                          "--start-at", repr(start), "--linger", "1", "--json"])
        _log(f"replaying {len(placed)} test files of subject {subject} ({test}): {duration:.0f} s at "
             f"{args.speed:g}x, {ds.fs:g} Hz x {ds.n_channels} channels")
        t2 = time.perf_counter()
        try:  # the armband ends by itself after the last file (+ linger)
            armband.proc.wait(max(start + duration / args.speed + REPLAY_OVERRUN_S - time.monotonic(), 0.0))
        except subprocess.TimeoutExpired:
            pass
        time.sleep(IN_FLIGHT_S)  # the last commands in flight reach the observer
        timings["live_s"] = time.perf_counter() - t2
        fleet.stop()
        with fleet.observer.lock:
            commands = list(fleet.observer.commands)
    peers, codes = fleet.peers, fleet.codes
    if "armband" not in peers:
        for p in peers.values():
            LOG.error(f"--- {p.name} ---\n{p.tail()}")
        return 1
    arm, fus, act = peers["armband"].json(), peers["fusion"].json(), peers["actuator"].json()
    window, _ = params.windows.lengths(ds.fs)
    summary: dict[str, Any] = {"real": True, "dataset": getattr(args, "preset", None) or ds.layout.pattern,
                               "subject": subject, "train": train, "test": test, "fs": ds.fs,
                               "n_channels": ds.n_channels, "speed": args.speed, "gap_ms": args.gap_ms,
                               "window_ms": params.windows.window_s * 1e3, "step_ms": params.windows.step_s * 1e3,
                               **score(commands, placed, per_file, ds.fs, window),
                               "files": len(placed), "files_published": arm.get("segments.published"),
                               "samples": n_samples, "samples_published": arm.get("samples.published"),
                               "emg_gaps": (fus.get("counters") or {}).get("emg_gaps"),
                               "fusion_rejected": fus.get("rejected"), "fusion_rejected_by": fus.get("rejected_by"),
                               "fusion_counters": fus.get("counters"),
                               "fusion_dropped_unsynced": fus.get("dropped_unsynced"),
                               "tick_to_command_ms_p50": fus.get("tick_to_command_ms_p50"),
                               "armband_late_ms": {k: arm.get(f"late_{k}_ms") for k in ("p50", "p99", "max")},
                               "clock_offsets_ms": fus.get("clock_offsets_ms"), "actuator": act,
                               "exit_codes": codes, "model": str(model_path), "timings_s": timings}
    live, off = summary["accuracy_live"], summary["accuracy_offline"]
    summary["live_minus_offline_points"] = None if live is None or off is None else 100 * (live - off)
    summary["clean"] = (all(c == 0 for c in codes.values()) and summary["samples_published"] == n_samples
                        and summary["files_published"] == len(placed) and summary["commands_scored_windows"] > 0)
    if args.json:
        print(json.dumps(summary), flush=True)
    else:
        _print_summary(summary)
    if not summary["clean"]:
        for p in peers.values():
            if p.proc.returncode not in (0, None):
                LOG.error(f"--- {p.name} (exit {p.proc.returncode}) ---\n{p.tail()}")
    return 0 if summary["clean"] else 1


def _print_summary(s: dict) -> None:
    def pct(x):
        return "-" if x is None else f"{100 * x:.1f} %"

    print(f"REAL data ({s['dataset']}), subject {s['subject']}: train {s['train']}, test {s['test']}; "
          f"{s['fs']:g} Hz x {s['n_channels']} channels, {s['speed']:g}x")
    print(f"  live window accuracy     {pct(s['accuracy_live'])}  ({s['windows_live']} of {s['windows']} windows "
          f"of {s['window_ms']:g} ms every {s['step_ms']:g} ms got a live command: {pct(s['coverage'])})")
    print(f"  offline accuracy         {pct(s['accuracy_offline'])}  (same model, all windows; "
          f"{pct(s['accuracy_offline_same_windows'])} on the live ones; live = offline on "
          f"{pct(s['live_equals_offline'])}); live - offline "
          f"{'-' if s['live_minus_offline_points'] is None else format(s['live_minus_offline_points'], '+.2f')} points")
    print(f"  files {s['files_published']}/{s['files']}, samples {s['samples_published']}/{s['samples']}, "
          f"front-end restarts at gaps {s['emg_gaps']}, commands straddling a file start "
          f"{s['commands_straddling_file_start']}, fusion rejected {s['fusion_rejected']}")
