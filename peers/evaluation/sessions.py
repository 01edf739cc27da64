"""``gazegrasp evaluate --adapt none,recalibrate``: cross-session evaluation on REAL recordings of one file per
repetition x class (:mod:`edge.cross_session`): train on one session, test on each later one, statically and
after recalibrating with the first K repetitions of each test session.

    gazegrasp evaluate --data DIR --preset ciil-electrode-shift --adapt none,recalibrate --out DIR
    gazegrasp evaluate --data DIR --preset long-term-30day --adapt none,recalibrate [--train-day 1 --test-days 2,3]
                       [--adapt-reps 1] [--budget ROWS] [--subjects 1,2] [--grid paper|small|FILE.json] [--json]

Sessions are the values of the layout's split/session/posture field (``--train``/``--test``) or of its day field
(``--train-day``/``--test-days``); without them a preset's sessions are used (:data:`DEFAULT_SESSIONS`: CIIL's
ElectrodeShift ``training`` -> ``trial_1..4``, the long-term set's day 1 -> days 2..30). Every name is checked
before work (one line, exit 2), as ``gazegrasp evaluate --preset`` does. ``OUT/sessions.json`` ("format":
"gazegrasp-sessions-report", "real": true): per subject and test session the accuracy of every strategy for the
method (gazegrasp: mDWT + KRLS) and the Hudgins+LDA baseline, the decay curve (means over subjects) and the gaps;
``OUT/sessions.png``: accuracy vs session. Subjects run one after another in this process.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path

from peers.evaluation.figures import data_origin, origin_label, pyplot
from peers.evaluation.segments import check_plan, emit_report, selections
from peers.evaluation.segments import params_from_args as real_params
from peers.runtime.arguments import add_list_argument, positive_int
from peers.runtime.errors import UsageError

FORMAT = "gazegrasp-sessions-report"
VERSION = 1

#: (training session selection, test session field, test session values) per preset
DEFAULT_SESSIONS: dict[str, tuple[dict[str, list[str]], str, list[str]]] = {
    "ciil-electrode-shift": ({"split": ["training"]}, "split", ["trial_1", "trial_2", "trial_3", "trial_4"]),
    "long-term-30day": ({"day": ["1"]}, "day", [str(d) for d in range(2, 31)]),
    "one-subject-myo": ({"session": ["1"]}, "session", ["2", "3", "4", "5", "6"]),
}


def add_arguments(parser: argparse.ArgumentParser | argparse._ArgumentGroup) -> None:
    """``--adapt`` and its options (added to ``gazegrasp evaluate``)."""
    g = parser.add_argument_group("cross-session evaluation (with --preset/--layout)")
    add_list_argument(g, "--adapt", what="strategies", example="none,recalibrate,unsupervised", default=None,
                      help="cross-session evaluation with these strategies: none (static), recalibrate (the first "
                           "--adapt-reps repetitions of each test session update the model), unsupervised (the "
                           "same repetitions without their labels: confident pseudo-labels update it)")
    g.add_argument("--adapt-reps", type=positive_int, default=1,
                   help="--adapt recalibrate: repetitions of each test session used to update (default 1)")
    g.add_argument("--budget", type=positive_int, default=None,
                   help="--adapt recalibrate: maximum stored training rows of the updated model (default: no bound)")


def uses_sessions(args: argparse.Namespace) -> bool:
    return bool(getattr(args, "adapt", None))


def session_plan(args: argparse.Namespace, ds, preset: str | None) -> tuple[dict, str, list[str], dict]:
    """(training selection, session field, test session values, other test fields) from the options or the
    preset (UsageError when neither says it)."""
    given = any(getattr(args, o, None) for o in ("train", "test", "train_reps", "test_reps", "train_days",
                                                 "test_days"))
    if not given:
        if preset not in DEFAULT_SESSIONS:
            raise UsageError("say which session trains and which sessions test: --train/--test (split values) or "
                             "--train-day/--test-days")
        train, field, values = DEFAULT_SESSIONS[preset]
        return train, field, values, {}
    train, test = selections(args, ds, preset)
    fields = [f for f in test if f != "rep"]
    if not fields:
        raise UsageError("--adapt: the test side must name sessions (--test or --test-days), not only repetitions")
    field = fields[0]
    return train, field, list(test[field]), {k: v for k, v in test.items() if k != field}


def _labelled(ds, infos, classes: list[str]):
    """Files as :class:`edge.real_evaluation.LabelledSegment` whose group is the repetition (the recalibration
    split is by repetition)."""
    # imported here, not at the top: keeps start-up fast
    from edge.real_evaluation import LabelledSegment

    return [LabelledSegment(seg.emg, classes.index(seg.info.label), seg.info.rep, seg.info.relpath)
            for seg in ds.iter_segments(infos)]


def params_from_args(args: argparse.Namespace):
    # imported here, not at the top: keeps start-up fast
    from edge.cross_session import BASELINE, METHOD, CrossSessionParams
    from edge.real_evaluation import RealEvalError

    real = replace(real_params(args), methods=(METHOD, BASELINE))
    try:
        return CrossSessionParams(real=real, adapt=tuple(dict.fromkeys(args.adapt)), reps=args.adapt_reps,
                                  budget=args.budget)
    except RealEvalError as exc:
        raise UsageError(str(exc)) from None


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from tqdm import tqdm

    from edge.cross_session import evaluate_subject_sessions, natural_key, summarize_sessions
    from edge.json_values import json_safe
    from edge.real_evaluation import check_raw
    from sim_sources.segments import layout_from_args, open_segments
    from sim_sources.storage import RecordingError

    t0 = time.perf_counter()
    params = params_from_args(args)
    layout = layout_from_args(args)
    preset = getattr(args, "preset", None)
    try:
        ds = open_segments(os.path.abspath(args.data), layout)
        check_raw(ds.kind)
        params.real.windows.lengths(ds.fs)
    except (RecordingError, ValueError) as exc:
        raise UsageError(str(exc)) from None
    train_sel, field, values, other = session_plan(args, ds, preset)
    subjects = list(dict.fromkeys(args.subjects)) if args.subjects else ds.subjects()
    check_plan(ds, subjects, train_sel, {field: values, **other})
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    classes = list(ds.classes())
    results: dict = {}
    failed: dict = {}
    bar = tqdm(subjects, desc="cross-session subjects", unit="subject", file=sys.stderr,
               disable=args.no_progress or not sys.stderr.isatty())
    for s in bar:
        try:
            train = _labelled(ds, ds.select(s, **train_sel), classes)
            sessions = {}
            for v in sorted(values, key=natural_key):
                infos = ds.select(s, **{field: [v], **other})
                if infos:
                    sessions[v] = _labelled(ds, infos, classes)
            results[s] = evaluate_subject_sessions(train, sessions, ds.fs, params)
        except (ValueError, RecordingError) as exc:  # a broken subject: reported, the others go on
            failed[s] = str(exc)
    report = json_safe({
        "format": FORMAT, "version": VERSION, **data_origin(ds),
        "data": str(args.data), "dataset": {"preset": preset,
                                            "pattern": layout.pattern if layout else ds.source_pattern,
                                            "fs": ds.fs, "n_channels": ds.n_channels, "classes": classes},
        "train": train_sel, "session_field": field, "sessions": values, "settings": params.to_json(),
        "subjects": results, "summary": summarize_sessions(results, params) if results else {}, "failed": failed,
        "timing_s": {"total": time.perf_counter() - t0}})
    report["figures"] = [write_session_figure(report, out).name] if results else []
    return emit_report(report, out / "sessions.json", args.json, lambda: print_summary(report, out))


def write_session_figure(report: dict, out: Path) -> Path:
    """``sessions.png``: mean accuracy over subjects vs session, one line per strategy x method, the training
    session's cross-validated accuracy as the first point; marked REAL data."""
    plt = pyplot()
    s = report["summary"]
    names = s["sessions"]
    fig, ax = plt.subplots(figsize=(max(6.0, 0.28 * len(names) + 3), 4.2))
    x = list(range(len(names) + 1))
    styles = {"none": "--", "recalibrate": "-", "unsupervised": ":"}
    colours = {"gazegrasp": "tab:blue", "HTD+LDA": "tab:orange"}
    for a, by_method in s["curve"].items():
        for m, curve in by_method.items():
            y = [100 * s["train_cv"][m]] + [100 * curve[n] for n in names]
            mean = 100 * s["overall"][a][m]["mean"]
            ax.plot(x, y, styles.get(a, ":"), color=colours.get(m), marker="o", ms=3,
                    label=f"{m}, {a} (later sessions {mean:.1f} %)")
    field = report["session_field"]
    ax.set_xticks(x, ["train\n(CV)"] + [str(n) for n in names], fontsize=7 if len(names) > 10 else 9)
    ax.set_xlabel(f"test session ({field})")
    ax.set_ylabel("window accuracy (%), mean of subjects")
    ax.set_ylim(0, 100)
    preset = report["dataset"].get("preset") or report["dataset"]["pattern"]
    trained = "; ".join(f"{k} {','.join(v)}" for k, v in report["train"].items())
    ax.set_title(f"{preset}: trained on {trained}, {len(report['subjects'])} subjects\nrecalibrate: the first "
                 f"{report['settings']['reps']} repetition(s) of each session, scored on the others", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.text(0.99, 0.01, origin_label(report, long=True), ha="right", va="bottom", fontsize=8)
    fig.tight_layout(rect=(0, 0.03, 1, 1))
    path = out / "sessions.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def print_summary(report: dict, out: Path) -> None:
    s = report["summary"]
    print(f"{origin_label(report)} ({report['dataset'].get('preset') or report['dataset']['pattern']}): "
          f"{len(report['subjects'])} subjects, trained on {report['train']}, tested on {len(s.get('sessions', []))} "
          f"sessions ({report['session_field']}); wrote {out / 'sessions.json'} ({report['timing_s']['total']:.0f} s)")
    if not s:
        return
    print("  training session (CV): " + ", ".join(f"{m} {100 * v:.1f} %" for m, v in s["train_cv"].items()))
    for a, by_method in s["overall"].items():
        for m, e in by_method.items():
            line = f"  {a:<12} {m:<10} later sessions {100 * e['mean']:5.1f} %"
            if "gap_mean" in e:
                rec = e["recovered_fraction"]
                line += (f", gap to none {100 * e['gap_mean']:+.1f} points (worst subject {e['gap_worst_subject']} "
                         f"{100 * e['gap_worst']:+.1f}), recovers "
                         f"{'-' if rec is None else f'{100 * rec:.0f} %'} of the static loss "
                         f"({100 * e['static_loss']:.1f} points)")
            print(line)
