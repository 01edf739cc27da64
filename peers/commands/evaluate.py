"""``gazegrasp evaluate``: the paper's offline protocol over subjects; writes report.json and PNG figures.

    gazegrasp evaluate --data DIR [--subjects S001 S002 ...] --out DIR [--grid paper|small] [--backbone NAME]
                       [--no-vision] [--no-relabel] [--cache DIR] [--json]

Per subject: relabeled labels (:func:`edge.relabel.relabel`), detected fixations and their CNN features
(:mod:`peers.commands.train`), all 10 ms samples (:mod:`edge.datasets`), then 4 splits x {Baseline, CNN, EMG,
EMG+CNN} (:func:`edge.evaluation.evaluate_samples`). ``OUT/report.json`` is rewritten after every subject, so
an interrupted run keeps what it finished. ``--json`` prints the report object on stdout (progress on stderr).

report.json: {"format": "gazegrasp-report", "version": 1, "data", "synthetic", "note", "settings", "backbone",
"subjects": {ID: {"classifiers": {name: {"accuracy", "accuracy_per_split", "mer": {k}, "delay_s": {k},
"normalized_error", "confusion"}}, "chosen": {name: {"w_emg", "w_cnn", "per_split", "grid_edges"}},
"confusion_difference", "classes", "class_names", "splits": [...], "timing_s", "n_fixations"}},
"summary": {"accuracy": {name}, "w_emg", "w_cnn", "mer": {name: {k}}, "delay_s": {name: {k}}, "grid_edges"},
"timing_s", "peak_rss_mb", "figures"}.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

from peers.arguments import add_backbone_argument, add_grid_argument, check_subject, existing_path
from peers.commands.train import grid_by_name, visual_cue

FORMAT = "gazegrasp-report"
VERSION = 1


def _peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def summarize(subjects: dict) -> dict:
    """Means over subjects of accuracy, weights, MER and delay per k."""
    out: dict = {"accuracy": {}, "mer": {}, "delay_s": {}}
    names = list(subjects)
    if not names:
        return out
    for clf in ("Baseline", "CNN", "EMG", "EMG+CNN"):
        per = [subjects[s]["classifiers"][clf] for s in names if clf in subjects[s]["classifiers"]]
        if not per:
            continue
        out["accuracy"][clf] = float(np.mean([p["accuracy"] for p in per]))
        for key in ("mer", "delay_s"):
            ks = per[0][key]
            vals = {k: [p[key][k] for p in per if p[key][k] is not None] for k in ks}
            out[key][clf] = {k: (float(np.mean(v)) if v else None) for k, v in vals.items()}
    w = [subjects[s]["chosen"]["EMG+CNN"]["w_emg"] for s in names if "EMG+CNN" in subjects[s].get("chosen", {})]
    if w:
        out["w_emg"], out["w_cnn"] = float(np.mean(w)), float(1 - np.mean(w))
    out["grid_edges"] = {s: {c: v["grid_edges"] for c, v in subjects[s].get("chosen", {}).items()} for s in names}
    return out


def evaluate_subject(rec, params, backbone: str | None, vision: bool, relabel: bool, cache_dir, progress: bool):
    """One subject's report entry."""
    from edge.datasets import recording_samples
    from edge.evaluation import evaluate_samples
    from edge.frontend import process_recording

    t0 = time.perf_counter()
    front = process_recording(rec, params.dataset.frontend)
    times = feats = None
    name = None
    t_front = time.perf_counter() - t0
    if vision:
        times, feats, name = visual_cue(rec, front, backbone, cache_dir)
    t1 = time.perf_counter()
    samples = recording_samples(rec, params.dataset, relabel, times, feats, front)
    t2 = time.perf_counter()
    entry = evaluate_samples(samples, params, progress=progress)
    entry["n_fixations"] = 0 if times is None else len(times)
    entry["backbone"] = name
    entry["timing_s"] = {"frontend": t_front, "vision": t1 - t0 - t_front, "samples": t2 - t1,
                         "protocol": time.perf_counter() - t2, "total": time.perf_counter() - t0}
    entry["n_samples"] = len(samples)
    entry["has_visual_fraction"] = float(np.mean(samples.has_visual))
    return entry


def _write_json(obj: dict, path: Path) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, allow_nan=False, default=_json_default))
    os.replace(tmp, path)


def _json_default(o):
    if isinstance(o, np.integer):
        return int(o)
    if isinstance(o, np.floating):
        return float(o)
    if isinstance(o, np.ndarray):
        return o.tolist()
    raise TypeError(f"not JSON serializable: {type(o).__name__}")


def _clean(o):
    """NaN/inf -> None so the report is strict JSON."""
    if isinstance(o, dict):
        return {k: _clean(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_clean(v) for v in o]
    if isinstance(o, (float, np.floating)):
        return float(o) if np.isfinite(o) else None
    return o


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--data", required=True, type=existing_path,
                        help="directory of subject recordings (or one recording / .mat)")
    parser.add_argument("--subjects", nargs="+", default=None, help="subject ids (default: all in --data)")
    parser.add_argument("--out", required=True, help="output directory for report.json and figures")
    add_grid_argument(parser, "paper")
    add_backbone_argument(parser)
    parser.add_argument("--no-vision", action="store_true", help="EMG only: no fixations / CNN features")
    parser.add_argument("--no-relabel", action="store_true", help="use the stimulus labels as they are")
    parser.add_argument("--cache", default=None, help="feature cache directory (default: OUT/feature_cache)")
    parser.add_argument("--json", action="store_true", help="print the report object on stdout")
    # causal evaluation through the online fusion pipeline (peers.commands.evaluate_online, issue 7)
    parser.add_argument("--online", action="store_true",
                        help="replay held-out repetitions through the online pipeline (measured vision latency)")
    parser.add_argument("--test-repetition", type=int, default=None, help="--online: only this held-out repetition")
    parser.add_argument("--vote-k", type=int, default=None, help="--online: majority vote length (fusion default)")


def main(args: argparse.Namespace) -> int:
    if getattr(args, "online", False):
        from peers.commands.evaluate_online import main as online_main

        return online_main(args)
    from tqdm import tqdm

    from edge.evaluation import TrainParams
    from peers.commands.report_plots import write_figures
    from sim_sources import list_subjects, load_recording

    t0 = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.cache) if args.cache else out / "feature_cache"
    params = TrainParams(grid=grid_by_name(args.grid))
    for subject in args.subjects or ():
        check_subject(args.data, subject)
    subjects = args.subjects or list_subjects(args.data)
    if not subjects:
        print(f"gazegrasp evaluate: no subjects found in {args.data}", file=sys.stderr)
        return 2
    report: dict = {"format": FORMAT, "version": VERSION, "data": str(args.data), "synthetic": None,
                    "note": "", "settings": {**params.to_json(), "vision": not args.no_vision,
                                             "relabel": not args.no_relabel, "grid_name": args.grid},
                    "backbone": None, "subjects": {}, "summary": {}, "timing_s": {}}
    for subject in tqdm(subjects, desc="subjects", unit="subject", file=sys.stderr):
        rec = load_recording(args.data, subject)
        synthetic = str(rec.meta.get("generator", "")).startswith("sim_sources")
        report["synthetic"] = synthetic if report["synthetic"] is None else (report["synthetic"] and synthetic)
        entry = evaluate_subject(rec, params, args.backbone, not args.no_vision, not args.no_relabel, cache, True)
        report["backbone"] = report["backbone"] or entry.get("backbone")
        report["subjects"][rec.subject] = entry
        report["summary"] = summarize(report["subjects"])
        report["timing_s"] = {"total": time.perf_counter() - t0}
        report["peak_rss_mb"] = _peak_rss_mb()
        report["note"] = ("synthetic-data figures (sim_sources generator), not a reproduction of the paper's results"
                          if report["synthetic"] else "")
        _write_json(_clean(report), out / "report.json")
        del rec
    report["figures"] = [p.name for p in write_figures(_clean(report), out)]
    report["timing_s"] = {"total": time.perf_counter() - t0}
    report["peak_rss_mb"] = _peak_rss_mb()
    report = _clean(report)
    _write_json(report, out / "report.json")
    if args.json:
        print(json.dumps(report, allow_nan=False))
    else:
        s = report["summary"]
        print(f"wrote {out / 'report.json'} and {len(report['figures'])} figures ({report['timing_s']['total']:.0f} s,"
              f" peak {report['peak_rss_mb']:.0f} MB)")
        for clf, acc in s["accuracy"].items():
            mer = s["mer"].get(clf, {})
            delay = s["delay_s"].get(clf, {})
            print(f"  {clf:8s} accuracy {100 * acc:5.1f} %   MER k=1 {_fmt(mer.get('1'))} k=25 {_fmt(mer.get('25'))}"
                  f"   delay k=1 {_fmt(delay.get('1'), 1000)} ms k=25 {_fmt(delay.get('25'), 1000)} ms")
        if "w_emg" in s:
            print(f"  weights: w_emg {s['w_emg']:.2f}, w_cnn {s['w_cnn']:.2f}")
        for subject, per in s.get("grid_edges", {}).items():
            flagged = {c: e for c, e in per.items() if e}
            if flagged:
                print(f"  {subject}: chosen at a grid edge (widen the grid?): {flagged}")
    return 0


def _fmt(v, scale: float = 1.0) -> str:
    return "  n/a" if v is None else f"{v * scale:.3g}"
