"""One subject of the real-data comparison (``gazegrasp evaluate --preset ...``), timed stage by stage.

    python3 benchmarks/bench_real_evaluate.py [--fs 1000] [--channels 10] [--classes 11] [--reps 8]
                                              [--file-s 5] [--threads 2] [--methods all|gazegrasp] [--json]

The target (issue 25): a 1 kHz, 10-channel, 11-class, 8-repetition subject (5 s per file), 4 repetitions
trained and 4 tested, in <= 60 s on 2 cores including the grid search. The subject is SYNTHESISED here, in
memory, as plain noise + bursts (not the repo's physiological generator): per file, 10 uV of white noise on
every channel plus, for a movement class, a burst over the middle 80 % of the file whose per-channel amplitudes
(50-400 uV) are the class's own pattern, varied by 20 % per repetition; class 0 is rest (noise only). Only the
sizes matter for the time; the accuracies printed are of that toy data, not a result.

Stages (:func:`edge.real_evaluation.evaluate_subject`, the function each subject's job runs): features of every
window of every file (the method's notch + mDWT, and HTD/LS4/TDPSD), then per method its fit (the method: per-cue
scaling, the grid search by CV over the training repetitions, the KRLS fit) and its test prediction. Timings on a
shared machine are noisy; the total is what the target is about.
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np
import torch


def synth_subject(fs: float, channels: int, classes: int, reps: int, file_s: float, seed: int = 0):
    """(train segments, test segments): repetitions 1..reps/2 train, the later ones test (module doc)."""
    # imported here, not at the top: keeps start-up fast
    from edge.real_evaluation import LabelledSegment

    rng = np.random.default_rng(seed)
    patterns = rng.uniform(50e-6, 400e-6, (classes, channels))
    n = int(round(file_s * fs))
    env = np.zeros(n)
    env[int(0.1 * n):int(0.9 * n)] = 1.0
    train, test = [], []
    for r in range(1, reps + 1):
        for c in range(classes):
            x = 10e-6 * rng.standard_normal((n, channels))
            if c:
                amp = patterns[c] * rng.uniform(0.8, 1.2, channels)
                x += env[:, None] * amp[None, :] * rng.standard_normal((n, channels))
            seg = LabelledSegment(x, c, str(r), f"R{r}_C{c}")
            (train if r <= reps // 2 else test).append(seg)
    return train, test


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--fs", type=float, default=1000.0)
    ap.add_argument("--channels", type=int, default=10)
    ap.add_argument("--classes", type=int, default=11)
    ap.add_argument("--reps", type=int, default=8)
    ap.add_argument("--file-s", type=float, default=5.0)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--methods", default="all", help="all, or a comma-separated list (e.g. gazegrasp)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    # imported here, not at the top: keeps start-up fast
    from edge.real_evaluation import METHODS, RealEvalParams, evaluate_subject

    methods = METHODS if args.methods == "all" else tuple(args.methods.split(","))
    t0 = time.perf_counter()
    train, test = synth_subject(args.fs, args.channels, args.classes, args.reps, args.file_s)
    t_synth = time.perf_counter() - t0
    t1 = time.perf_counter()
    res = evaluate_subject(train, test, args.fs, args.classes, RealEvalParams(methods=methods))
    total = time.perf_counter() - t1
    out = {"fs": args.fs, "channels": args.channels, "classes": args.classes, "reps": args.reps,
           "file_s": args.file_s, "threads": args.threads, "n_train": res["n_train"], "n_test": res["n_test"],
           "synthesis_s": t_synth, "features_s": res["timing_s"]["features"], "total_s": total,
           "methods": {m: {"seconds": v.get("seconds"), "accuracy": v.get("accuracy"), "skipped": v.get("skipped")}
                       for m, v in res["methods"].items()},
           "chosen": res.get("chosen"), "target_s": 60.0}
    if args.json:
        print(json.dumps(out))
        return
    print(f"one subject: {args.fs:g} Hz, {args.channels} channels, {args.classes} classes, {args.reps} repetitions "
          f"x {args.file_s:g} s (synthetic noise + bursts), {res['n_train']} training / {res['n_test']} test windows, "
          f"{args.threads} threads")
    print(f"  features (all methods, every window) {out['features_s']:7.1f} s")
    for m, v in out["methods"].items():
        if v["seconds"] is None:
            print(f"  {m:10s} skipped: {v['skipped']}")
            continue
        extra = " (scaling + grid search + fit + predict)" if m == "gazegrasp" else " (fit + predict)"
        print(f"  {m:10s} {v['seconds']:7.1f} s{extra}, toy accuracy {100 * v['accuracy']:.1f} %")
    print(f"  total {total:.1f} s for the subject (target <= {out['target_s']:.0f} s: "
          f"{'met' if total <= out['target_s'] else 'NOT met'})")


if __name__ == "__main__":
    main()
