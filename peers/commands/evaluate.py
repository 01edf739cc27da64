"""``gazegrasp evaluate``: the paper's offline protocol over subjects, as jobs on an executor; report.json + PNGs.

    gazegrasp evaluate --data DIR [--subjects S001 S002 ...] --out DIR [--grid paper|small|FILE.json]
                       [--backbone NAME] [--no-vision] [--no-relabel] [front-end flags: --eta --min-relative-std
                       --percentile --history-s --mains-hz] [--cache DIR] [--workers N | --scheduler tcp://H:8786]
                       [--threads N] [--variant NAME=OPTIONS ...] [--json]

Jobs (:mod:`peers.commands.eval_jobs`): per subject one *prepare* job (relabeled labels, front-end fixations and
their CNN features, all 10 ms samples: stored), then one job per split (grid search + EMG, CNN, EMG+CNN fits +
metrics: :func:`edge.evaluation.evaluate_split`). They run on a local spawn process pool (``--workers N``,
default half the CPU count, 2 threads each, limited by memory) or a Dask cluster (``--scheduler`` or
``DASK_SCHEDULER_ADDRESS``: :mod:`peers.commands.eval_exec`). Every finished job is a file in ``OUT/jobs``;
rerunning the same command resumes (stored jobs are reused), and a lost worker's job is run again.
``OUT/report.json`` is assembled from the stored jobs (rewritten whenever a subject completes); the numbers are
those of the one-process protocol (:func:`edge.evaluation.evaluate_samples`).

Variants: ``--variant NAME=OPTIONS`` (repeatable) evaluates the same subjects under several pipeline settings;
OPTIONS are this command's pipeline flags (``--grid``, ``--backbone``, ``--no-vision``/``--vision``,
``--no-relabel``/``--relabel`` and the front-end flags), applied over the command line's, e.g.
``--variant paper="--min-relative-std 0" --variant gated=``. The first variant is the reference: its subjects
are the report's top-level ``subjects``/``summary`` and its figures are in OUT; every variant's are under
``variants`` (figures in OUT/variants/NAME/), with per-subject paired differences in ``comparison``.

report.json: {"format": "gazegrasp-report", "version": 1, "data", "synthetic", "note", "settings", "backbone",
"subjects": {ID: {"classifiers": {name: {"accuracy", "accuracy_per_split", "mer": {k}, "delay_s": {k},
"normalized_error", "confusion"}}, "chosen": {name: {"w_emg", "w_cnn", "per_split", "grid_edges"}},
"confusion_difference", "classes", "class_names", "splits": [...], "timing_s", "n_fixations"}},
"summary": {"accuracy": {name}, "w_emg", "w_cnn", "mer": {name: {k}}, "delay_s": {name: {k}}, "grid_edges"},
"failed": {ID: reason}, "tables": {"per_subject": [...], "pooled": [...]} (:mod:`peers.commands.eval_report`),
"variants": {NAME: {"options", "settings", "subjects", "summary", "failed"}}, "comparison", "jobs": {"total",
"run", "reused", "failed", "retried", "executor"}, "timing_s", "peak_rss_mb", "figures"}.
Exit code 1 when some subject failed (the others are in the report), 2 for a usage error.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import shlex
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from peers.arguments import (
    BACKBONE_NAMES,
    DEFAULT_BACKBONE,
    add_data_argument,
    add_list_argument,
    check_subjects,
    grid_name,
)
from peers.commands.eval_jobs import clean as _clean
from peers.commands.eval_jobs import write_json
from peers.commands.eval_report import compare_variants, subject_entry, summarize, tables
from peers.errors import UsageError

FORMAT = "gazegrasp-report"
VERSION = 1
__all__ = ["summarize", "main", "add_arguments"]


def _peak_rss_mb() -> float:
    self_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return max(self_mb, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0)


def _write_json(obj: dict, path: Path) -> None:
    write_json(path, obj, indent=1)


class _VariantParser(argparse.ArgumentParser):
    def error(self, message: str):  # a bad --variant is a usage error (one line, exit 2), not SystemExit
        raise UsageError(f"--variant options: {message}")


def _add_pipeline_arguments(parser: argparse.ArgumentParser, default) -> None:
    """The options a variant may change (defaults: ``default``; SUPPRESS in the variant parser)."""
    from peers.commands.fixations import add_frontend_arguments

    parser.add_argument("--grid", type=grid_name, default=default if default is argparse.SUPPRESS else "paper",
                        help="hyper-parameter grid: paper (the paper's IV-B grid, default), small, or a JSON file of "
                             "GridSpec fields")
    parser.add_argument("--backbone", choices=BACKBONE_NAMES, default=default,
                        help=f"CNN backbone: {', '.join(BACKBONE_NAMES)} (default {DEFAULT_BACKBONE})")
    flag = default if default is argparse.SUPPRESS else False
    parser.add_argument("--no-vision", action="store_true", default=flag, help="EMG only: no fixations / CNN features")
    parser.add_argument("--no-relabel", action="store_true", default=flag, help="use the stimulus labels as they are")
    if default is argparse.SUPPRESS:  # a variant may switch them back on
        parser.add_argument("--vision", dest="no_vision", action="store_false", default=default)
        parser.add_argument("--relabel", dest="no_relabel", action="store_false", default=default)
    add_frontend_arguments(parser, default)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_argument(parser, "directory of subject recordings (or one recording / .mat); on a cluster, the path"
                              " every worker sees")
    add_list_argument(parser, "--subjects", what="subject ids", example="S001,S002", default=None,
                      help="subject ids (default: all in --data)")
    parser.add_argument("--out", required=True,
                        help="output directory: report.json, figures, the job store OUT/jobs (on a cluster: a"
                             " filesystem shared by the workers and this client)")
    _add_pipeline_arguments(parser, None)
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
    # causal evaluation through the online fusion pipeline (peers.commands.evaluate_online, issue 7)
    parser.add_argument("--online", action="store_true",
                        help="replay held-out repetitions through the online pipeline (measured vision latency)")
    parser.add_argument("--test-repetition", type=int, default=None, help="--online: only this held-out repetition")
    parser.add_argument("--vote-k", type=int, default=None, help="--online: majority vote length (fusion default)")
    from peers.commands import evaluate_segments  # real datasets of one file per repetition x class (issue 25)

    evaluate_segments.add_arguments(parser)


@dataclass(frozen=True)
class Variant:
    """One named pipeline setting: its TrainParams and the prepare-side switches."""

    name: str
    options: str
    params: object  # edge.evaluation.TrainParams
    grid_name: str
    vision: bool
    relabel: bool
    backbone: str | None

    def settings(self) -> dict:
        return {**self.params.to_json(), "vision": self.vision, "relabel": self.relabel, "grid_name": self.grid_name,
                "backbone": self.backbone}


def _variant(name: str, options: str, ns: argparse.Namespace) -> Variant:
    from edge.datasets import DatasetParams
    from edge.evaluation import TrainParams
    from peers.commands.fixations import frontend_config
    from peers.commands.train import grid_by_name

    try:
        grid = grid_by_name(ns.grid)
        frontend = frontend_config(ns)
    except (ValueError, OSError, KeyError, TypeError) as exc:
        raise UsageError(f"variant {name!r}: {exc}") from exc
    params = TrainParams(grid=grid, dataset=DatasetParams(frontend=frontend))
    return Variant(name, options, params, ns.grid, not ns.no_vision, not ns.no_relabel, ns.backbone)


def parse_variants(args: argparse.Namespace) -> list[Variant]:
    """The variants of the command line (without ``--variant``: one, "default", from the flags)."""
    if not args.variant:
        return [_variant("default", "", args)]
    parser = _VariantParser(prog="--variant", add_help=False, allow_abbrev=False)
    _add_pipeline_arguments(parser, argparse.SUPPRESS)
    out = []
    for spec in args.variant:
        name, sep, options = spec.partition("=")
        if not sep or not re.fullmatch(r"[A-Za-z0-9][A-Za-z0-9_.-]*", name):
            raise UsageError(f"--variant {spec!r}: expected NAME=OPTIONS with NAME of letters, digits, _ . -")
        if any(v.name == name for v in out):
            raise UsageError(f"--variant {name!r} given twice")
        try:
            extra = parser.parse_args(shlex.split(options))
        except ValueError as exc:  # shlex: unbalanced quotes
            raise UsageError(f"--variant {spec!r}: {exc}") from exc
        out.append(_variant(name, options, argparse.Namespace(**{**vars(args), **vars(extra)})))
    return out


def _assemble(units, variants: list[Variant], args, stats, executor_desc: str, t0: float) -> dict:
    by_variant: dict[str, dict] = {}
    synthetic = None
    backbone = None
    for v in variants:
        subjects, failed = {}, {}
        for u in (u for u in units if u.variant == v.name):
            if u.error is not None:
                failed[u.subject] = u.error
                continue
            if not u.finished:
                continue
            from peers.commands.eval_jobs import load_split

            splits = [load_split(j.path) for j in u.splits]
            if any(s is None for s in splits):
                failed[u.subject] = "a stored split result is missing or unreadable"
                continue
            sid = u.meta["subject"]
            subjects[sid] = _clean(subject_entry(u.meta, splits, v.params))
            synthetic = u.meta["synthetic"] if synthetic is None else (synthetic and u.meta["synthetic"])
            backbone = backbone or u.meta["backbone"]
        by_variant[v.name] = {"options": v.options, "settings": v.settings(), "subjects": subjects,
                              "summary": summarize(subjects), "failed": failed}
    ref = by_variant[variants[0].name]
    return _clean({
        "format": FORMAT, "version": VERSION, "data": str(args.data), "synthetic": synthetic,
        "note": ("synthetic-data figures (sim_sources generator), not a reproduction of the paper's results"
                 if synthetic else ""),
        "settings": ref["settings"], "backbone": backbone, "subjects": ref["subjects"], "summary": ref["summary"],
        "failed": ref["failed"], "tables": tables(by_variant), "variants": by_variant,
        "comparison": compare_variants(by_variant),
        "jobs": {"total": stats.total if stats else None, "run": stats.run if stats else None,
                 "reused": stats.reused if stats else None, "failed": stats.failed if stats else None,
                 "retried": stats.retried if stats else None, "executor": executor_desc},
        "timing_s": {"total": time.perf_counter() - t0}, "peak_rss_mb": _peak_rss_mb()})


def main(args: argparse.Namespace) -> int:
    from peers.commands import evaluate_segments

    if evaluate_segments.uses_segments(args):
        return evaluate_segments.main(args)
    check_subjects(args.data, args.subjects)  # before the job pool starts or anything is written
    if getattr(args, "online", False):
        from peers.commands.evaluate_online import main as online_main

        return online_main(args)
    from peers.commands.eval_exec import make_executor
    from peers.commands.eval_jobs import PrepareJob
    from peers.commands.eval_run import Unit, run_jobs
    from peers.commands.report_plots import write_figures, write_variant_figures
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
        write_json(out / "report.json", _assemble(units, variants, args, holder["stats"], executor.describe(), t0),
                   indent=1)

    try:
        holder["stats"] = run_jobs(units, executor, threads, progress=not args.no_progress, on_unit_done=interim)
    except BaseException:  # Ctrl-C: cancel what has not started; stored jobs stay for the rerun
        executor.close(cancel=True)
        raise
    executor.close()
    report = _assemble(units, variants, args, holder["stats"], executor.describe(), t0)
    figures = [p.name for p in write_figures(report, out)]
    if len(variants) > 1:
        figures += [str(p.relative_to(out)) for p in write_variant_figures(report, out)]
    report["figures"] = figures
    report["timing_s"] = {"total": time.perf_counter() - t0}
    report["peak_rss_mb"] = _peak_rss_mb()
    _write_json(report, out / "report.json")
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
