"""``gazegrasp train --preset NAME|--layout PATTERN``: the method's EMG-only model of one REAL subject.

    gazegrasp train --data DIR --preset contraction-intensity --subject 1 [--train Ramp | --train-reps 1,2 |
                    --train-day 1] --out S1.model.npz [--window-ms 200] [--mains-hz 60] [--grid paper|small] [--json]

The model (:func:`edge.real_evaluation.train_method_model`) is what the fusion peer loads: EMG-only (main =
fallback), the dataset's rate and channel count, the front end's notch and mDWT settings in its
``feature_settings`` (the peer's online front end rebuilds them: :func:`edge.frontend.config_from_json`), class
names from the dataset. Without a split option a preset's default training split is used
(:data:`peers.evaluation.segments.DEFAULT_SPLITS`).
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import time

from peers.evaluation.segments import (
    DEFAULT_SPLITS,
    _labelled,
    _split_field,
    add_mdwt_arguments,
    check_plan,
    params_from_args,
)
from peers.runtime.arguments import add_list_argument
from peers.runtime.errors import UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The real-data options of ``gazegrasp train``."""
    # imported here, not at the top: keeps start-up fast
    from sim_sources.segments import add_layout_arguments

    if "--layout" not in getattr(parser, "_option_string_actions", {}):
        add_layout_arguments(parser)
    g = parser.add_argument_group("real datasets (with --preset/--layout)")
    add_list_argument(g, "--train", what="split values", example="Ramp", default=None,
                      help="training files: values of the layout's split/session field")
    add_list_argument(g, "--train-reps", what="repetitions", example="1,2", default=None,
                      help="training files: values of the rep field")
    add_list_argument(g, "--train-day", "--train-days", dest="train_days", what="days", example="1", default=None,
                      help="training files: values of the day field")
    g.add_argument("--window-ms", type=float, default=200.0, help="analysis window, ms (default 200)")
    g.add_argument("--step-ms", type=float, default=50.0, help="training window step, ms (default 50)")
    add_mdwt_arguments(g)
    if "--mains-hz" not in getattr(parser, "_option_string_actions", {}):
        g.add_argument("--mains-hz", type=float, default=None, help="powerline frequency (default 50)")


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from edge.real_evaluation import check_raw, train_method_model
    from peers.runtime.model_files import save_model
    from sim_sources.segments import layout_from_args, open_segments
    from sim_sources.storage import RecordingError

    t0 = time.perf_counter()
    if not args.subject:
        raise UsageError("--subject S is required with --preset/--layout")
    layout = layout_from_args(args)
    args.methods = None
    params = params_from_args(args)
    try:
        ds = open_segments(os.path.abspath(args.data), layout)
        check_raw(ds.kind)
        params.windows.lengths(ds.fs)
    except (RecordingError, ValueError) as exc:
        raise UsageError(str(exc)) from exc
    sel: dict[str, list[str]] = {}
    split = _split_field(ds)
    for opt, field in (("train", split), ("train_reps", "rep"), ("train_days", "day")):
        if getattr(args, opt, None):
            if field is None or field not in ds.infos[0].fields:
                raise UsageError(f"--{opt.replace('_', '-')}: the layout has no {field or 'split/session'} field")
            sel[field] = [str(v) for v in getattr(args, opt)]
    if not sel:
        preset = getattr(args, "preset", None)
        if preset not in DEFAULT_SPLITS:
            raise UsageError("say which files train: --train (split values), --train-reps or --train-day")
        sel = DEFAULT_SPLITS[preset][0]
    check_plan(ds, [str(args.subject)], sel, sel)
    classes = ds.classes()
    segments = _labelled(ds, ds.select(str(args.subject), **sel), list(classes))
    model = train_method_model(segments, ds.fs, ds.n_channels, list(classes.values()), params,
                               {"subject": str(args.subject),
                                "dataset": getattr(args, "preset", None) or layout.pattern,
                                "train": sel, "class_labels": list(classes), "grid_name": args.grid}, progress=True)
    path = save_model(model, args.out)
    chosen = model.info["chosen"]["EMG"]
    summary = {"model": str(path), "model_id": model.info["model_id"], "subject": str(args.subject), "real": True,
               "fs": ds.fs, "n_channels": ds.n_channels, "classes": model.class_names, "train": sel,
               "n_train": model.info["n_train"], "chosen": chosen, "total_s": time.perf_counter() - t0,
               "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024}
    if args.json:
        print(json.dumps(summary))
    else:
        # imported here, not at the top: keeps start-up fast
        from peers.runtime.training import format_choice

        print(f"wrote {path} (model_id {summary['model_id']}): REAL subject {args.subject}, {ds.fs:g} Hz x "
              f"{ds.n_channels} channels, {summary['n_train']} training windows, {summary['total_s']:.1f} s")
        print("  " + format_choice("EMG", chosen))
    return 0
