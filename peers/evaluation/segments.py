"""``gazegrasp evaluate --preset NAME|--layout PATTERN``: the paper's EMG method against the field's standard
pipelines on REAL recordings of one file per repetition x class (:mod:`edge.real_evaluation`).

    gazegrasp evaluate --data DIR --preset contraction-intensity --out DIR
                       [--train Ramp --test 20P,30P,...] [--train-reps 1,2 --test-reps 3,4]
                       [--train-day 1 --test-days 2,3] [--subjects 1,2] [--methods gazegrasp,HTD+LDA,...]
                       [--window-ms 200 --step-ms 50] [--mains-hz 60] [--grid paper|small|FILE.json]
                       [--baseline own|libemg] [--workers N | --scheduler tcp://H:8786] [--json]

Splits are selected by the fields of the file names: ``--train/--test`` by the layout's split (or session /
posture) field, ``--train-reps/--test-reps`` by ``rep``, ``--train-day/--test-days`` by ``day``; several options
combine. Without any, a preset's authors' split is used (:data:`DEFAULT_SPLITS`). Every name is checked before any
work: an unknown subject, split value or a test class absent from a subject's training files is one line, exit 2.

One job per subject (:func:`run_subject_job`) on the same executors as the protocol's jobs
(:mod:`peers.evaluation.exec`: a local spawn pool, or Dask with ``--scheduler``); finished subjects are stored
in ``OUT/jobs/segments/`` (a rerun with the same settings reuses them). ``OUT/report.json`` ("format":
"gazegrasp-real-report", "real": true) holds per subject every method's accuracy and confusion matrix and the
method's chosen hyper-parameters; ``summary``: per method mean / median / worst subject, the method's wins / ties /
losses against each baseline; ``OUT/accuracy.png`` the per-subject bars, methods side by side, and
``OUT/confusion.png`` the method's summed confusion matrix. Exit 1 when a subject failed (the others are reported).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import FIRST_COMPLETED, wait
from dataclasses import dataclass, replace
from pathlib import Path

from peers.evaluation.figures import data_origin, origin_label, pyplot
from peers.runtime.arguments import add_list_argument
from peers.runtime.errors import UsageError

FORMAT = "gazegrasp-real-report"
VERSION = 1
JOB_VERSION = 1

#: the split each dataset's authors (or LibEMG's loader of it) use: (train fields, test fields)
DEFAULT_SPLITS: dict[str, tuple[dict[str, list[str]], dict[str, list[str]]]] = {
    "contraction-intensity": ({"split": ["Ramp"]}, {"split": ["20P", "30P", "40P", "50P", "60P", "70P", "80P"]}),
    "ciil-electrode-shift": ({"split": ["training"]}, {"split": ["trial_1", "trial_2", "trial_3", "trial_4"]}),
    "ciil-minimal": ({"split": ["train"]}, {"split": [f"test/trial_{i}" for i in range(7)]}),
    "long-term-30day": ({"day": ["1"], "rep": ["1", "2", "3"]}, {"day": ["1"], "rep": ["4"]}),
    "one-subject-myo": ({"session": ["1", "2", "3"]}, {"session": ["4", "5", "6"]}),
}
_SPLIT_FIELDS = ("split", "session", "posture")
#: the mains frequency where each dataset was recorded (the method's powerline notch; ``--mains-hz`` overrides):
#: LibEMG's sets come from the University of New Brunswick (Canada, 60 Hz); the long-term set from AIST, Tsukuba
#: (eastern Japan, 50 Hz); unibo-inail from Bologna (50 Hz). A ``--layout`` dataset: 50 Hz unless given.
DEFAULT_MAINS_HZ = {"contraction-intensity": 60.0, "ciil-electrode-shift": 60.0, "ciil-minimal": 60.0,
                    "one-subject-myo": 60.0, "long-term-30day": 50.0, "unibo-inail": 50.0}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The real-data options of ``gazegrasp evaluate`` (the layout options come from the reader)."""
    # imported here, not at the top: keeps start-up fast
    from sim_sources.segments import add_layout_arguments

    if "--layout" not in getattr(parser, "_option_string_actions", {}):
        add_layout_arguments(parser)
    g = parser.add_argument_group("real datasets: splits and methods (with --preset/--layout)")
    for side in ("train", "test"):
        add_list_argument(g, f"--{side}", what="split values", example="Ramp" if side == "train" else "20P,30P",
                          default=None, help=f"{side}ing files: values of the layout's split/session field")
        add_list_argument(g, f"--{side}-reps", what="repetitions", example="1,2", default=None,
                          help=f"{side}ing files: values of the rep field")
    add_list_argument(g, "--train-day", "--train-days", dest="train_days", what="days", example="1", default=None,
                      help="training files: values of the day field")
    add_list_argument(g, "--test-days", "--test-day", dest="test_days", what="days", example="2,3", default=None,
                      help="test files: values of the day field")
    add_list_argument(g, "--methods", what="methods", example="gazegrasp,HTD+LDA", default=None,
                      help="methods to compare (default: the method and every LibEMG pipeline: gazegrasp, HTD+LDA, "
                           "HTD+SVM, LS4+LDA, LS4+SVM, TDPSD+LDA, TDPSD+SVM)")
    g.add_argument("--window-ms", type=float, default=200.0, help="analysis window, ms (default 200)")
    g.add_argument("--step-ms", type=float, default=50.0, help="window step, ms (default 50)")
    add_mdwt_arguments(g)
    g.add_argument("--baseline", choices=("own", "libemg"), default="own",
                   help="the baselines' implementation: own (LibEMG's definitions, tested equal) or libemg itself "
                        "(needs libemg importable here)")


def add_mdwt_arguments(g) -> None:
    """The method's mDWT settings (they travel with a trained model)."""
    g.add_argument("--wavelet", default=None, help="mDWT wavelet (default db7, the paper's)")
    g.add_argument("--levels", type=int, default=None, help="mDWT decomposition levels (default 3, the paper's)")


def uses_segments(args: argparse.Namespace) -> bool:
    """True when ``evaluate`` was given a real-dataset layout or an imported segment folder (this module runs
    it)."""
    if getattr(args, "layout", None) or getattr(args, "preset", None):
        return True
    from sim_sources.segments import is_imported  # imported here, not at the top: keeps start-up fast

    return bool(getattr(args, "data", None)) and is_imported(args.data)


@dataclass(frozen=True)
class SubjectJob:
    """One subject's comparison: picklable, run in a worker (:func:`run_subject_job`)."""

    root: str
    layout: object  # sim_sources.segments.Layout
    subject: str
    train: tuple[tuple[str, tuple[str, ...]], ...]
    test: tuple[tuple[str, tuple[str, ...]], ...]
    params: object  # edge.real_evaluation.RealEvalParams
    store: str
    baseline: str = "own"
    threads: int = 1

    @property
    def key(self) -> str:
        # imported here, not at the top: keeps start-up fast
        from peers.evaluation.jobs import _digest

        return _digest({"v": JOB_VERSION, "root": self.root, "layout": repr(self.layout), "subject": self.subject,
                        "train": self.train, "test": self.test, "params": self.params.to_json(),
                        "baseline": self.baseline})

    @property
    def path(self) -> Path:
        return Path(self.store) / "segments" / f"{self.subject}-{self.key}.json"

    @property
    def name(self) -> str:
        return f"subject {self.subject}"


def _labelled(ds, infos, classes: list[str]):
    # imported here, not at the top: keeps start-up fast
    from edge.real_evaluation import LabelledSegment

    out = []
    for info in infos:
        seg = ds.read(info)
        out.append(LabelledSegment(seg.emg, classes.index(info.label), f"{info.session}/{info.rep}", info.relpath))
    return out


def run_subject_job(job: SubjectJob) -> dict:
    """Run (or find stored) one subject. Returns {"ok", "path", "seconds", "reused"} or {"ok": False, "error"}."""
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation.jobs import _failure, _set_threads, write_json

    t0 = time.perf_counter()
    try:
        obj = json.loads(job.path.read_text())
        if obj.get("key") == job.key:
            return {"ok": True, "path": str(job.path), "seconds": 0.0, "reused": True}
    except (OSError, ValueError):
        pass
    try:
        _set_threads(job.threads)
        # imported here, not at the top: keeps start-up fast
        from edge.real_evaluation import evaluate_subject
        from sim_sources.segments import open_segments

        ds = open_segments(job.root, job.layout)
        classes = list(ds.classes())
        train = _labelled(ds, ds.select(job.subject, **{k: list(v) for k, v in job.train}), classes)
        test = _labelled(ds, ds.select(job.subject, **{k: list(v) for k, v in job.test}), classes)
        if job.baseline == "libemg":
            # imported here, not at the top: keeps start-up fast
            from peers.evaluation.libemg import evaluate_subject_libemg

            result = evaluate_subject_libemg(train, test, ds.fs, len(classes), job.params)
        else:
            result = evaluate_subject(train, test, ds.fs, len(classes), job.params)
        # imported here, not at the top: keeps start-up fast
        from edge.json_values import json_safe

        write_json(job.path, {"format": "gazegrasp-real-subject", "version": JOB_VERSION, "key": job.key,
                              "subject": job.subject, "result": json_safe(result)})
        return {"ok": True, "path": str(job.path), "seconds": time.perf_counter() - t0, "reused": False}
    except Exception as exc:  # a broken subject: reported, the others go on
        return _failure(exc, t0)


def run_job(job: SubjectJob) -> dict:
    """The entry point executors call (picklable by reference)."""
    return run_subject_job(job)


def _split_field(ds) -> str | None:
    fields = ds.infos[0].fields if ds.infos else {}
    return next((f for f in _SPLIT_FIELDS if f in fields), None)


def selections(args: argparse.Namespace, ds, preset: str | None) -> tuple[dict, dict]:
    """(train fields, test fields) from the options, else the preset's default split; UsageError if neither."""
    fields = set(ds.infos[0].fields) if ds.infos else set()
    split = _split_field(ds)
    sides = []
    for side in ("train", "test"):
        sel: dict[str, list[str]] = {}
        for opt, field in ((side, split), (f"{side}_reps", "rep"), (f"{side}_days", "day")):
            values = getattr(args, opt, None)
            if values:
                if field is None or field not in fields:
                    flag = "--" + opt.replace("_", "-")
                    raise UsageError(f"{flag}: the layout has no {field or 'split/session'} field "
                                     f"(its fields: {', '.join(sorted(fields))})")
                sel[field] = [str(v) for v in values]
        sides.append(sel)
    train, test = sides
    if not train and not test:
        if preset not in DEFAULT_SPLITS:
            raise UsageError("say which files train and which test: --train/--test (split values), --train-reps/"
                             "--test-reps or --train-day/--test-days")
        return DEFAULT_SPLITS[preset]
    if not train or not test:
        raise UsageError(f"give both sides of the split (--{'test' if train else 'train'}... is missing)")
    return train, test


def check_plan(ds, subjects: list[str], train: dict, test: dict) -> None:
    """Every name exists and every test class is trained on, per subject; UsageError (one line) otherwise."""
    known = ds.subjects()
    for s in subjects:
        if s not in known:
            raise UsageError(f"no subject {s!r} in the data (it holds {', '.join(known)})")
    for sel, side in ((train, "train"), (test, "test")):
        for field, values in sel.items():
            have = set(ds.sessions(None, field=field))
            bad = [v for v in values if v not in have]
            if bad:
                raise UsageError(f"--{side}: no {field} {', '.join(map(repr, bad))} in the data (it has "
                                 f"{', '.join(sorted(have, key=_natural))})")
    names = ds.classes()
    for s in subjects:
        tr = ds.select(s, **train)
        te = ds.select(s, **test)
        if not tr or not te:
            which, sel = ("training", train) if not tr else ("test", test)
            raise UsageError(f"subject {s}: no {which} files for {sel}")
        missing = sorted({i.label for i in te} - {i.label for i in tr}, key=_natural)
        if missing:
            raise UsageError(f"subject {s}: test class(es) {', '.join(f'{m} ({names.get(m, m)})' for m in missing)} "
                             "absent from its training files")


def _natural(v: str):
    return (0, int(v), "") if v.lstrip("-").isdigit() else (1, 0, v)


def params_from_args(args: argparse.Namespace):
    """RealEvalParams of the command line (UsageError on a bad value)."""
    # imported here, not at the top: keeps start-up fast
    from edge.model_selection import GridSpec
    from edge.real_evaluation import METHODS, RealEvalError, RealEvalParams, WindowParams, default_grid
    from peers.runtime.frontend_options import frontend_params
    from peers.runtime.training import grid_by_name

    try:
        grid = default_grid()
        if args.grid and args.grid != "paper":
            full = grid_by_name(args.grid)
            grid = GridSpec(lams=full.lams, gammas=full.gammas[:1], weights=(1.0,), cues=full.cues[:1],
                            scale_lambda_by_n=full.scale_lambda_by_n, dtype=full.dtype)
        if not (args.window_ms > 0 and args.step_ms > 0):
            raise RealEvalError("--window-ms and --step-ms must be > 0")
        methods = tuple(args.methods) if args.methods else METHODS
        frontend = frontend_params(args)
        preset = getattr(args, "preset", None)
        if getattr(args, "mains_hz", None) is None and preset in DEFAULT_MAINS_HZ:
            frontend = replace(frontend, powerline=replace(frontend.powerline, mains_hz=DEFAULT_MAINS_HZ[preset]))
        mdwt = frontend.mdwt
        if getattr(args, "wavelet", None):
            # imported here, not at the top: keeps start-up fast
            import pywt

            if args.wavelet not in pywt.wavelist(kind="discrete"):
                raise RealEvalError(f"--wavelet {args.wavelet!r}: not a discrete wavelet of PyWavelets")
            mdwt = replace(mdwt, wavelet=args.wavelet)
        if getattr(args, "levels", None) is not None:
            if args.levels < 1:
                raise RealEvalError("--levels must be >= 1")
            mdwt = replace(mdwt, level=args.levels)
        return RealEvalParams(windows=WindowParams(args.window_ms / 1000.0, args.step_ms / 1000.0),
                              frontend=replace(frontend, mdwt=mdwt), grid=grid, methods=methods)
    except (ValueError, OSError, KeyError, TypeError) as exc:
        raise UsageError(str(exc)) from exc


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from edge.json_values import json_safe
    from edge.real_evaluation import check_raw, summarize
    from sim_sources.segments import layout_from_args, open_segments
    from sim_sources.storage import RecordingError

    t0 = time.perf_counter()
    layout = layout_from_args(args)
    params = params_from_args(args)
    if args.baseline == "libemg":
        # imported here, not at the top: keeps start-up fast
        from peers.evaluation.libemg import check_libemg

        check_libemg()
    root = os.path.abspath(args.data)
    try:
        ds = open_segments(root, layout)
    except RecordingError as exc:
        raise UsageError(str(exc)) from exc
    try:
        check_raw(ds.kind)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    try:
        params.windows.lengths(ds.fs)
    except ValueError as exc:
        raise UsageError(str(exc)) from exc
    train, test = selections(args, ds, getattr(args, "preset", None))
    subjects = list(dict.fromkeys(args.subjects)) if args.subjects else ds.subjects()
    check_plan(ds, subjects, train, test)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = str((out / "jobs").resolve())
    freeze = lambda sel: tuple((k, tuple(v)) for k, v in sel.items())  # noqa: E731
    jobs = [SubjectJob(root, layout, s, freeze(train), freeze(test), params, store, args.baseline)
            for s in subjects]
    results, failed, stats = _run(jobs, args)
    subj = {s: results[s] for s in subjects if s in results}
    classes = ds.classes()
    report = json_safe({
        "format": FORMAT, "version": VERSION, **data_origin(ds),
        "data": str(args.data), "dataset": {"preset": getattr(args, "preset", None), "pattern": layout.pattern,
                                            "fs": ds.fs, "n_channels": ds.n_channels, "kind": ds.kind,
                                            "classes": list(classes), "class_names": list(classes.values())},
        "split": {"train": train, "test": test}, "baseline_implementation": args.baseline,
        "settings": params.to_json(), "subjects": subj, "summary": summarize(subj, params) if subj else {},
        "failed": failed, "jobs": stats, "timing_s": {"total": time.perf_counter() - t0}})
    report["figures"] = [p.name for p in write_real_figures(report, out)] if subj else []
    return emit_report(report, out / "report.json", args.json, lambda: print_summary(report, out))


def emit_report(report: dict, path: Path, as_json: bool, print_text) -> int:
    """Write ``report`` to ``path``, print it (``--json``) or its summary (``print_text()``), name each failed
    subject on stderr; the exit code (1 if any failed)."""
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation.jobs import write_json

    write_json(path, report, indent=1)
    if as_json:
        print(json.dumps(report, allow_nan=False))
    else:
        print_text()
    for s, reason in report["failed"].items():
        print(f"gazegrasp evaluate: subject {s} failed: {reason}", file=sys.stderr)
    return 1 if report["failed"] else 0


def _run(jobs: list[SubjectJob], args) -> tuple[dict, dict, dict]:
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    from peers.evaluation.exec import make_executor

    results: dict = {}
    failed: dict = {}
    stats = {"total": len(jobs), "run": 0, "reused": 0, "failed": 0}
    executor = make_executor(args.workers, args.scheduler)
    threads = args.threads or executor.default_threads
    bar = tqdm(total=len(jobs), desc="evaluate subjects", unit="subject", file=sys.stderr,
               disable=args.no_progress or not sys.stderr.isatty())
    try:
        pending = {executor.submit(run_job, replace(j, threads=threads), int(2e9)): j for j in jobs}
        while pending:
            done, _ = wait(list(pending), return_when=FIRST_COMPLETED)
            for fut in done:
                job = pending.pop(fut)
                bar.update(1)
                try:
                    res = fut.result()
                except Exception as exc:  # a lost worker: reported (rerun the command to resume)
                    res = {"ok": False, "error": f"{type(exc).__name__}: {exc}"}
                if not res.get("ok"):
                    failed[job.subject] = res["error"]
                    stats["failed"] += 1
                    continue
                stats["reused" if res.get("reused") else "run"] += 1
                results[job.subject] = json.loads(Path(res["path"]).read_text())["result"]
    except BaseException:
        executor.close(cancel=True)
        raise
    finally:
        bar.close()
    executor.close()
    stats["executor"] = executor.describe()
    return results, failed, stats


def write_real_figures(report: dict, out: Path) -> list[Path]:
    """``accuracy.png`` (per-subject bars, methods side by side, means in the legend) and ``confusion.png``
    (the method's row-normalized confusion summed over subjects), both marked REAL data."""
    # imported here, not at the top: keeps start-up fast
    import numpy as np

    from edge.real_evaluation import METHOD

    plt = pyplot()
    subjects = list(report["subjects"])
    summary = report["summary"]["methods"]
    methods = list(summary)
    paths = []
    fig, ax = plt.subplots(figsize=(min(12.0, max(6.0, 0.12 * len(subjects) * max(1, len(methods)) + 2)), 4.6))
    width = 0.8 / max(len(methods), 1)
    x = np.arange(len(subjects))
    for i, m in enumerate(methods):
        acc = [100 * report["subjects"][s]["methods"].get(m, {}).get("accuracy", np.nan) for s in subjects]
        ax.bar(x + (i - (len(methods) - 1) / 2) * width, acc, width,
               label=f"{m} (mean {100 * summary[m]['mean']:.1f} %)", edgecolor="black" if m == METHOD else None)
    ax.set_xticks(x, subjects)
    ax.set_xlabel("subject")
    ax.set_ylabel("window accuracy (%)")
    lowest = min(100 * v["worst"] for v in summary.values())
    ax.set_ylim(max(0.0, 10 * np.floor(lowest / 10) - 10), 100)
    preset = report["dataset"].get("preset") or report["dataset"]["pattern"]
    ax.set_title(f"{preset}: train {_fmt_sel(report['split']['train'])}, test {_fmt_sel(report['split']['test'])}",
                 fontsize=9)
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=4, frameon=False)
    fig.text(0.99, 0.01, origin_label(report, long=True), ha="right", va="bottom", fontsize=8)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    paths.append(out / "accuracy.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    if METHOD in summary:
        conf = np.array(summary[METHOD]["confusion"], float)
        conf = conf / np.maximum(conf.sum(axis=1, keepdims=True), 1)
        names = report["dataset"]["class_names"]
        fig, ax = plt.subplots(figsize=(1.0 + 0.55 * len(names), 0.8 + 0.5 * len(names)))
        ax.imshow(conf, vmin=0, vmax=1, cmap="Blues")
        ax.set_xticks(range(len(names)), names, rotation=60, ha="right", fontsize=7)
        ax.set_yticks(range(len(names)), names, fontsize=7)
        if len(names) <= 12:
            for (r, c), v in np.ndenumerate(conf):
                ax.text(c, r, f"{100 * v:.0f}", ha="center", va="center", fontsize=6,
                        color="white" if v > 0.5 else "black")
        ax.set_xlabel("predicted")
        ax.set_ylabel("true")
        ax.set_title(f"{METHOD}: confusion (% of true class), all subjects", fontsize=9)
        fig.text(0.99, 0.01, origin_label(report), ha="right", va="bottom", fontsize=8)
        fig.tight_layout(rect=(0, 0.03, 1, 1))
        paths.append(out / "confusion.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    return paths


def _fmt_sel(sel: dict) -> str:
    return "; ".join(f"{k} {','.join(v) if len(v) <= 4 else ','.join(v[:2]) + '..' + v[-1]}" for k, v in sel.items())


def print_summary(report: dict, out: Path) -> None:
    s = report["summary"]
    print(f"{origin_label(report)} ({report['dataset'].get('preset') or report['dataset']['pattern']}): "
          f"{len(report['subjects'])} subjects, train {_fmt_sel(report['split']['train'])}, "
          f"test {_fmt_sel(report['split']['test'])}; wrote {out / 'report.json'} "
          f"({report['timing_s']['total']:.0f} s)")
    if not s:
        return
    subjects = list(report["subjects"])
    methods = list(s["methods"])
    print(f"  {'subject':>8s} " + " ".join(f"{m:>10s}" for m in methods))
    for sid in subjects:
        row = report["subjects"][sid]["methods"]
        print(f"  {sid:>8s} " + " ".join(f"{100 * row[m]['accuracy']:10.1f}" if "accuracy" in row.get(m, {})
                                         else f"{'-':>10s}" for m in methods))
    for stat in ("mean", "median", "worst"):
        print(f"  {stat:>8s} " + " ".join(f"{100 * s['methods'][m][stat]:10.1f}" for m in methods))
    for b, v in s.get("versus", {}).items():
        print(f"  gazegrasp vs {b:10s}: {v['wins']} wins / {v['ties']} ties / {v['losses']} losses, mean "
              f"{100 * v['mean_difference']:+.1f} points")
    skipped = {m: r["skipped"] for r in report["subjects"].values() for m, r in r["methods"].items() if "skipped" in r}
    for m, why in skipped.items():
        print(f"  {m} skipped: {why}")
