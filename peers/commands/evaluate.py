"""``gazegrasp evaluate``: the paper's offline protocol over subjects, as jobs on an executor; report.json + PNGs.

The protocol, its options and report.json: :mod:`peers.evaluation.protocol`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from edge.json_values import json_safe
from peers.evaluation.jobs import PrepareJob, write_json
from peers.evaluation.protocol import add_pipeline_arguments, assemble, parse_variants, peak_rss_mb
from peers.runtime.arguments import add_data_argument, add_list_argument, check_subjects
from peers.runtime.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_argument(parser, "directory of subject recordings (or one recording / .mat); on a cluster, the path"
                              " every worker sees")
    add_list_argument(parser, "--subjects", what="subject ids", example="S001,S002", default=None,
                      help="subject ids (default: all in --data)")
    parser.add_argument("--out", required=True,
                        help="output directory: report.json, figures, the job store OUT/jobs (on a cluster: a"
                             " filesystem shared by the workers and this client)")
    add_pipeline_arguments(parser, None)
    parser.add_argument("--cache", default=None, help="feature cache directory (default: OUT/feature_cache)")
    parser.add_argument("--workers", type=int, default=None,
                        help="local worker processes (default: half the CPU count, 2 threads each; memory limits how "
                             "many run at once)")
    parser.add_argument("--scheduler", default=None, metavar="ADDRESS",
                        help="Dask scheduler, e.g. tcp://HOST:8786 (default: $DASK_SCHEDULER_ADDRESS, else local)")
    parser.add_argument("--threads", type=int, default=None,
                        help="torch/BLAS threads per job (default: CPUs / workers locally, 1 on Dask)")
    parser.add_argument("--variant", action="append", default=None, metavar="NAME=OPTIONS",
                        help="evaluate a named pipeline setting (repeatable; OPTIONS: pipeline flags, e.g."
                             " 'paper=--min-relative-std 0'); the first is the reference")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar (shown on a terminal only)")
    parser.add_argument("--json", action="store_true", help="print the report object on stdout")
    # causal evaluation through the online fusion pipeline (peers.evaluation.online, issue 7)
    parser.add_argument("--online", action="store_true",
                        help="replay held-out repetitions through the online pipeline (measured vision latency)")
    parser.add_argument("--test-repetition", type=int, default=None, help="--online: only this held-out repetition")
    parser.add_argument("--vote-k", type=int, default=None, help="--online: majority vote length (fusion default)")
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation import (
        segments as evaluate_segments,  # real datasets of one file per repetition x class (issue 25)
    )

    evaluate_segments.add_arguments(parser)
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation import sessions as evaluate_sessions  # cross-session decay and recalibration (issue 27)

    evaluate_sessions.add_arguments(parser)


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation import segments as evaluate_segments

    if evaluate_segments.uses_segments(args):
        # imported here, not at the top: keeps start-up fast
        from peers.evaluation import sessions as evaluate_sessions

        if evaluate_sessions.uses_sessions(args):
            return evaluate_sessions.main(args)
        return evaluate_segments.main(args)
    check_subjects(args.data, args.subjects)  # before the job pool starts or anything is written
    if getattr(args, "online", False):
        return _main_online(args)
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation.exec import make_executor
    from peers.evaluation.plots import write_figures, write_variant_figures
    from peers.evaluation.run import Unit, run_jobs
    from sim_sources import list_subjects
    from sim_sources.storage import RecordingError

    t0 = time.perf_counter()
    for flag in ("workers", "threads"):
        if getattr(args, flag) is not None and getattr(args, flag) < 1:
            raise UsageError(f"--{flag} must be >= 1, got {getattr(args, flag)}")
    if args.workers is not None and (args.scheduler or os.environ.get("DASK_SCHEDULER_ADDRESS")):
        raise UsageError("--workers is for the local pool (unset DASK_SCHEDULER_ADDRESS to use it); a Dask "
                         "cluster's size is its workers'")
    variants = parse_variants(args)
    data = os.path.abspath(args.data)
    if args.subjects:
        subjects = list(dict.fromkeys(args.subjects))
    else:
        try:
            subjects = list_subjects(data)
        except RecordingError as exc:
            raise UsageError(str(exc)) from exc
        if not subjects:
            raise UsageError(f"no subjects found in {args.data}")
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = str((out / "jobs").resolve())
    cache = str(Path(args.cache).resolve() if args.cache else (out / "feature_cache").resolve())
    executor = make_executor(args.workers, args.scheduler)
    threads = args.threads or executor.default_threads
    units = [Unit(v.name, s, PrepareJob(data, s, v.params, v.vision, v.relabel, v.backbone, cache, store), v.params)
             for v in variants for s in subjects]
    holder: dict = {"stats": None}

    def interim(_unit) -> None:  # the report so far, whenever a subject completes or fails
        write_json(out / "report.json", assemble(units, variants, args.data, holder["stats"], executor.describe(), t0),
                   indent=1)

    try:
        holder["stats"] = run_jobs(units, executor, threads, progress=not args.no_progress, on_unit_done=interim)
    except BaseException:  # Ctrl-C: cancel what has not started; stored jobs stay for the rerun
        executor.close(cancel=True)
        raise
    executor.close()
    report = assemble(units, variants, args.data, holder["stats"], executor.describe(), t0)
    figures = [p.name for p in write_figures(report, out)]
    if len(variants) > 1:
        figures += [str(p.relative_to(out)) for p in write_variant_figures(report, out)]
    report["figures"] = figures
    report["timing_s"] = {"total": time.perf_counter() - t0}
    report["peak_rss_mb"] = peak_rss_mb()
    write_json(out / "report.json", report, indent=1)
    if args.json:
        print(json.dumps(report, allow_nan=False))
    else:
        _print_summary(report, out)
    failed = {f"{v}/{s}" if len(variants) > 1 else s: r for v, e in report["variants"].items()
              for s, r in e["failed"].items()}
    for who, reason in failed.items():
        print(f"gazegrasp evaluate: {who} failed: {reason}", file=sys.stderr)
    return 1 if failed else 0


def _print_summary(report: dict, out: Path) -> None:
    j = report["jobs"]
    print(f"wrote {out / 'report.json'} and {len(report['figures'])} figures ({report['timing_s']['total']:.0f} s,"
          f" peak {report['peak_rss_mb']:.0f} MB; jobs: {j['run']} run, {j['reused']} reused, {j['failed']} failed"
          f" on {j['executor']})")
    for vname, v in report["variants"].items():
        s = v["summary"]
        if len(report["variants"]) > 1:
            print(f" variant {vname} ({v['options'] or 'command-line settings'}):")
        for clf, acc in s["accuracy"].items():
            mer = s["mer"].get(clf, {})
            delay = s["delay_s"].get(clf, {})
            print(f"  {clf:8s} accuracy {100 * acc:5.1f} %   MER k=1 {_fmt(mer.get('1'))} k=25 {_fmt(mer.get('25'))}"
                  f"   delay k=1 {_fmt(delay.get('1'), 1000)} ms k=25 {_fmt(delay.get('25'), 1000)} ms")
        if "w_emg" in s:
            print(f"  weights: w_emg {s['w_emg']:.2f}, w_cnn {s['w_cnn']:.2f}")
        edges = {subject: {c: e for c, e in per.items() if e} for subject, per in s.get("grid_edges", {}).items()}
        edges = {subject: per for subject, per in edges.items() if per}
        if len(edges) == 1:
            print(f"  {next(iter(edges))}: chosen at a grid edge (widen the grid?): {next(iter(edges.values()))}")
        elif edges:
            print(f"  {len(edges)} subjects chosen at a grid edge (widen the grid?): see summary.grid_edges")
    for vname, cmp in report.get("comparison", {}).get("variants", {}).items():
        for clf in ("EMG", "EMG+CNN"):
            c = cmp["classifiers"].get(clf)
            if c and c["accuracy"]["mean"] is not None:
                a = c["accuracy"]
                print(f"  {vname} - {report['comparison']['reference']}: {clf} accuracy {100 * a['mean']:+.2f} points"
                      f" (sd {100 * a['std']:.2f}, {a['n_better']} better / {a['n_worse']} worse of {a['n']})")


def _fmt(v, scale: float = 1.0) -> str:
    return "  n/a" if v is None else f"{v * scale:.3g}"


def _main_online(args: argparse.Namespace) -> int:
    """``--online``: held-out repetitions through the online pipeline (:mod:`peers.evaluation.online`)."""
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation.online import RUNS, evaluate_subject_online
    from sim_sources import list_subjects, load_recording

    t0 = time.perf_counter()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    cache = Path(args.cache) if args.cache else out / "feature_cache"
    subjects = args.subjects or list_subjects(args.data)
    if not subjects:
        print(f"gazegrasp evaluate: no subjects found in {args.data}", file=sys.stderr)
        return 2
    reps = [args.test_repetition] if getattr(args, "test_repetition", None) else None
    report = {"format": "gazegrasp-online-report", "version": 1, "data": str(args.data), "grid": args.grid,
              "vision": not args.no_vision, "subjects": {}}
    for subject in subjects:
        rec = load_recording(args.data, subject)
        report["subjects"][rec.subject] = evaluate_subject_online(rec, args.grid, args.backbone, not args.no_vision,
                                                                  cache, reps, getattr(args, "vote_k", None))
        report["timing_s"] = time.perf_counter() - t0
        write_json(out / "online_report.json", json_safe(report), indent=1)
    report = json_safe(report)
    if args.json:
        print(json.dumps(report, allow_nan=False))
        return 0
    print(f"wrote {out / 'online_report.json'} ({report['timing_s']:.0f} s)")
    for subject, entry in report["subjects"].items():
        s = entry["summary"]
        print(f"  {subject}: vision latency p50 {s['vision_latency_ms_p50']} ms, p99 {s['vision_latency_ms_p99']} ms")
        for name in RUNS:
            r = s[name]
            print(f"    {name:22s} accuracy {100 * r['accuracy']:5.1f} % (voted {100 * r['accuracy_voted']:5.1f} %)"
                  f"  MER k=1 {r['mer']['1']:.3g} k=25 {r['mer']['25']:.3g}"
                  f"  delay k=1 {1000 * (r['delay_s']['1'] or 0):.0f} ms"
                  f"  baseline {100 * r['baseline_accuracy']:.1f} %")
    return 0
