"""The paper's offline evaluation protocol over subjects (``gazegrasp evaluate``): pipeline variants, the jobs
per variant and subject, and report.json assembled from the stored jobs.

    gazegrasp evaluate --data DIR [--subjects S001 S002 ...] --out DIR [--grid paper|small|FILE.json]
                       [--backbone NAME] [--no-vision] [--no-relabel] [front-end flags: --eta --min-relative-std
                       --percentile --history-s --mains-hz] [--cache DIR] [--workers N | --scheduler tcp://H:8786]
                       [--threads N] [--variant NAME=OPTIONS ...] [--json]

Jobs (:mod:`peers.evaluation.jobs`): per subject one *prepare* job (relabeled labels, front-end fixations and
their CNN features, all 10 ms samples: stored), then one job per split (grid search + EMG, CNN, EMG+CNN fits +
metrics: :func:`edge.evaluation.evaluate_split`). They run on a local spawn process pool (``--workers N``,
default half the CPU count, 2 threads each, limited by memory) or a Dask cluster (``--scheduler`` or
``DASK_SCHEDULER_ADDRESS``: :mod:`peers.evaluation.exec`). Every finished job is a file in ``OUT/jobs``;
rerunning the same command resumes (stored jobs are reused), and a lost worker's job is run again.
``OUT/report.json`` is assembled from the stored jobs (rewritten whenever a subject completes); the numbers are
those of the one-process protocol (:func:`edge.evaluation.evaluate_samples`).

Variants: ``--variant NAME=OPTIONS`` (repeatable) evaluates the same subjects under several pipeline settings;
OPTIONS are this command's pipeline flags (``--grid``, ``--backbone``, ``--no-vision``/``--vision``,
``--no-relabel``/``--relabel`` and the front-end flags), applied over the command line's, e.g.
``--variant rest= --variant paper="--onset-rule paper"``. The first variant is the reference: its subjects
are the report's top-level ``subjects``/``summary`` and its figures are in OUT; every variant's are under
``variants`` (figures in OUT/variants/NAME/), with per-subject paired differences in ``comparison``.

report.json: {"format": "gazegrasp-report", "version": 1, "data", "synthetic", "note", "settings", "backbone",
"subjects": {ID: {"classifiers": {name: {"accuracy", "accuracy_per_split", "mer": {k}, "delay_s": {k},
"normalized_error", "confusion"}}, "chosen": {name: {"w_emg", "w_cnn", "per_split", "grid_edges"}},
"confusion_difference", "classes", "class_names", "splits": [...], "timing_s", "n_fixations"}},
"summary": {"accuracy": {name}, "w_emg", "w_cnn", "mer": {name: {k}}, "delay_s": {name: {k}}, "grid_edges"},
"failed": {ID: reason}, "tables": {"per_subject": [...], "pooled": [...]} (:mod:`peers.evaluation.report`),
"variants": {NAME: {"options", "settings", "subjects", "summary", "failed"}}, "comparison", "jobs": {"total",
"run", "reused", "failed", "retried", "executor"}, "timing_s", "peak_rss_mb", "figures"}.
Exit code 1 when some subject failed (the others are in the report), 2 for a usage error.
"""

from __future__ import annotations

import argparse
import re
import resource
import shlex
import time
from dataclasses import dataclass

from edge.json_values import json_safe
from peers.evaluation.jobs import load_split
from peers.evaluation.report import compare_variants, subject_entry, summarize, tables
from peers.runtime.arguments import BACKBONE_NAMES, DEFAULT_BACKBONE, grid_name
from peers.runtime.errors import UsageError
from peers.runtime.frontend_options import add_frontend_arguments, frontend_params
from peers.runtime.training import grid_by_name

FORMAT = "gazegrasp-report"
VERSION = 1


def peak_rss_mb() -> float:
    self_mb = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
    return max(self_mb, resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0)


class _VariantParser(argparse.ArgumentParser):
    def error(self, message: str):  # a bad --variant is a usage error (one line, exit 2), not SystemExit
        raise UsageError(f"--variant options: {message}")


def add_pipeline_arguments(parser: argparse.ArgumentParser, default) -> None:
    """The options a variant may change (defaults: ``default``; SUPPRESS in the variant parser)."""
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
    # imported here, not at the top: keeps start-up fast
    from edge.datasets import DatasetParams
    from edge.evaluation import TrainParams

    try:
        grid = grid_by_name(ns.grid)
        frontend = frontend_params(ns)
    except (ValueError, OSError, KeyError, TypeError) as exc:
        raise UsageError(f"variant {name!r}: {exc}") from exc
    params = TrainParams(grid=grid, dataset=DatasetParams(frontend=frontend))
    return Variant(name, options, params, ns.grid, not ns.no_vision, not ns.no_relabel, ns.backbone)


def parse_variants(args: argparse.Namespace) -> list[Variant]:
    """The variants of the command line (without ``--variant``: one, "default", from the flags)."""
    if not args.variant:
        return [_variant("default", "", args)]
    parser = _VariantParser(prog="--variant", add_help=False, allow_abbrev=False)
    add_pipeline_arguments(parser, argparse.SUPPRESS)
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


def assemble(units, variants: list[Variant], data: str, stats, executor_desc: str, t0: float) -> dict:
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
            splits = [load_split(j.path) for j in u.splits]
            if any(s is None for s in splits):
                failed[u.subject] = "a stored split result is missing or unreadable"
                continue
            sid = u.meta["subject"]
            subjects[sid] = json_safe(subject_entry(u.meta, splits, v.params))
            synthetic = u.meta["synthetic"] if synthetic is None else (synthetic and u.meta["synthetic"])
            backbone = backbone or u.meta["backbone"]
        by_variant[v.name] = {"options": v.options, "settings": v.settings(), "subjects": subjects,
                              "summary": summarize(subjects), "failed": failed}
    ref = by_variant[variants[0].name]
    return json_safe({
        "format": FORMAT, "version": VERSION, "data": str(data), "synthetic": synthetic,
        "note": ("synthetic-data figures (sim_sources generator), not a reproduction of the paper's results"
                 if synthetic else ""),
        "settings": ref["settings"], "backbone": backbone, "subjects": ref["subjects"], "summary": ref["summary"],
        "failed": ref["failed"], "tables": tables(by_variant), "variants": by_variant,
        "comparison": compare_variants(by_variant),
        "jobs": {"total": stats.total if stats else None, "run": stats.run if stats else None,
                 "reused": stats.reused if stats else None, "failed": stats.failed if stats else None,
                 "retried": stats.retried if stats else None, "executor": executor_desc},
        "timing_s": {"total": time.perf_counter() - t0}, "peak_rss_mb": peak_rss_mb()})
