"""One grid search (paper grid, 3 folds) with the spectral and the Cholesky solver on the same data; or one
split's spectral grid search against the spectral solver of a reference git revision.

    python3 benchmarks/bench_grid_solvers.py [--per-rep 200] [--hold 10] [--threads 1] [--json]
    python3 benchmarks/bench_grid_solvers.py --prepared JOB.npz [--split 1] [--folds 3] [--reference main]
                                             [--threads 2] [--json]

``--prepared``: a stored prepare job of ``gazegrasp evaluate`` (:func:`peers.evaluation.jobs.load_samples`);
the hyper-parameter set of split ``--split`` is built as :func:`edge.evaluation.fit_classifiers` builds it (cue
scales of the training set, samples with a visual feature) and the paper grid's folds are scored by
:func:`edge.ridge_spectral.fold_scores` of this tree ("after") and of ``--reference`` ("before", the module's
source at that revision), fold by fold, alternating which runs first. Prints wall and CPU seconds of both, their
ratio, how many scores differ, and (when all folds ran) whether the EMG+CNN, EMG and CNN choices are equal.

Synthetic fold data shaped like the protocol's hyper-parameter set: 3 repetitions of ``--per-rep`` samples,
11 classes, a 48-dimensional non-negative "emg" cue (exp-chi2) and a 64-dimensional "cnn" cue held for
``--hold`` consecutive samples (as a fixation's CNN feature is), so a fold of n_t rows has n_t / hold distinct
CNN vectors. Prints wall and CPU seconds of each solver (CPU seconds are the figure to compare on a shared
machine), their ratio, the factorization counts and how far the scores are apart (the spectral solver is
float64, the Cholesky path float32: rare near-ties can flip one validation sample).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np

from peers.evaluation.jobs import load_samples

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _reference_module(rev: str):
    """edge.ridge_spectral as of git revision ``rev`` of this repository."""
    root = Path(__file__).resolve().parents[1]
    src = subprocess.run(["git", "-C", str(root), "show", f"{rev}:edge/ridge_spectral.py"], capture_output=True,
                         text=True, check=True).stdout
    mod = types.ModuleType(f"ridge_spectral_{rev}")
    exec(compile(src, f"{rev}:edge/ridge_spectral.py", "exec"), mod.__dict__)
    return mod


def prepared_split(args) -> int:
    """Before/after of one split's spectral grid search on a prepared subject (module doc)."""
    # imported here, not at the top: keeps start-up fast
    import torch

    import edge.ridge_spectral as after
    from edge.evaluation import TrainParams, _scaled_cues, fit_cue_scales
    from edge.kernels import distance
    from edge.model_selection import _spectral_setup, choose, repetition_folds, spectral_fold_inputs

    torch.set_num_threads(args.threads)
    samples, meta = load_samples(Path(args.prepared))
    params = TrainParams()  # the paper grid
    sampling, grid = params.dataset.sampling, params.grid
    train_all = samples.repetitions([r for r in meta["repetitions"] if r != args.split])
    train = train_all.every(sampling.stride(sampling.train_step_s))
    hyper = train_all.every(sampling.stride(sampling.hyper_step_s))
    hyper_v = hyper.take(np.flatnonzero(hyper.has_visual))
    X = _scaled_cues(hyper_v, fit_cue_scales(train, params.scaling), True)
    y, classes = hyper_v.grasp, np.unique(hyper_v.grasp)
    folds = repetition_folds(hyper_v.repetition)[: args.folds]
    spectral = _spectral_setup(X, grid, folds)
    if spectral is None:
        raise SystemExit("the spectral solver does not apply to this split")
    dist = distance(grid.cues[0][1], X["emg"], X["emg"], getattr(torch, grid.dtype))
    solvers = {"after": after, "before": _reference_module(args.reference)}
    times = {k: {"wall_s": 0.0, "cpu_s": 0.0} for k in solvers}
    scores = {k: [] for k in solvers}
    for f, (tr, va) in enumerate(folds):
        inputs = spectral_fold_inputs(dist, spectral, tr, va, y, classes, grid)
        for name in (("before", "after") if f % 2 == 0 else ("after", "before")):
            t0, c0 = time.perf_counter(), time.process_time()
            scores[name].append(solvers[name].fold_scores(*inputs)[0])
            times[name]["wall_s"] += time.perf_counter() - t0
            times[name]["cpu_s"] += time.process_time() - c0
        d = np.abs(scores["after"][-1] - scores["before"][-1])
        print(f"fold {f}: before {times['before']['cpu_s']:.1f} / after {times['after']['cpu_s']:.1f} cpu s so far;"
              f" {int((d > 0).sum())} of {d.size} scores differ", file=sys.stderr, flush=True)
    diff = np.abs(np.stack(scores["after"]) - np.stack(scores["before"]))
    n_val = np.array([len(va) for _, va in folds])[:, None, None]
    out = {"prepared": str(args.prepared), "split": args.split, "folds": len(folds), "reference": args.reference,
           "threads": args.threads, "n_hyper": len(hyper_v), "fold_sizes": [[len(tr), len(va)] for tr, va in folds],
           **times, "wall_ratio_before_to_after": times["before"]["wall_s"] / max(times["after"]["wall_s"], 1e-9),
           "cpu_ratio_before_to_after": times["before"]["cpu_s"] / max(times["after"]["cpu_s"], 1e-9),
           "n_scores": int(diff.size), "n_scores_changed": int((diff > 0).sum()),
           "max_score_diff_samples": float((diff * n_val).max())}
    if len(folds) == len(repetition_folds(hyper_v.repetition)):
        configs = grid.configurations()
        picks = {k: choose(grid, configs, np.stack(v, axis=2)) for k, v in scores.items()}
        out["same_choices"] = picks["after"] == picks["before"]
        out["choices"] = {"EMG+CNN": picks["after"][0].to_json(grid),
                          **{k: c.to_json(grid) for k, c in picks["after"][1].items()}}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"split {args.split}, {len(folds)} fold(s) of {out['fold_sizes']} (n_t, n_v), {args.threads} threads")
    for k in ("before", "after"):
        print(f"  {k:6s} ({args.reference if k == 'before' else 'this tree'}): wall {times[k]['wall_s']:.1f} s, "
              f"cpu {times[k]['cpu_s']:.1f} s")
    print(f"  before / after: wall {out['wall_ratio_before_to_after']:.2f}x, "
          f"cpu {out['cpu_ratio_before_to_after']:.2f}x;"
          f" {out['n_scores_changed']} of {out['n_scores']} scores differ (max {out['max_score_diff_samples']:.0f} "
          "validation samples)" + (f"; same choices: {out['same_choices']}" if "same_choices" in out else ""))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-rep", type=int, default=200, help="samples per repetition (fold n_t = 2x this)")
    ap.add_argument("--hold", type=int, default=10, help="samples per distinct CNN vector")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    ap.add_argument("--prepared", default=None, help="a stored prepare job (.npz): before/after on its split")
    ap.add_argument("--split", type=int, default=1, help="with --prepared: the test repetition")
    ap.add_argument("--folds", type=int, default=3, help="with --prepared: score the first N folds")
    ap.add_argument("--reference", default="main", help="with --prepared: git revision of the 'before' solver")
    args = ap.parse_args(argv)
    if args.prepared:
        return prepared_split(args)
    # imported here, not at the top: keeps start-up fast
    import torch

    from edge.model_selection import GridSpec, grid_search

    torch.set_num_threads(args.threads)
    rng = np.random.default_rng(0)
    n = 3 * args.per_rep
    y = np.tile(np.repeat(np.arange(11), args.per_rep // 11 + 1)[: args.per_rep], 3)
    rep = np.repeat([1, 2, 3], args.per_rep)
    emg = (np.abs(rng.normal(size=(n, 48)) + y[:, None] * 0.05) * 100).astype(np.float32)
    held = rng.normal(size=(n, 64)) + (y % 3)[:, None]
    X = {"emg": emg, "cnn": held[(np.arange(n) // args.hold) * args.hold].astype(np.float32)}
    out, res = {"per_rep": args.per_rep, "hold": args.hold, "threads": args.threads}, {}
    for solver in ("spectral", "cholesky"):
        t0, c0 = time.perf_counter(), time.process_time()
        res[solver] = grid_search(X, y, rep, GridSpec(solver=solver))
        out[solver] = {"wall_s": time.perf_counter() - t0, "cpu_s": time.process_time() - c0,
                       "factorizations": res[solver].n_factorizations}
    diff = np.abs(res["spectral"].scores - res["cholesky"].scores)
    out.update(cpu_ratio_cholesky_to_spectral=out["cholesky"]["cpu_s"] / max(out["spectral"]["cpu_s"], 1e-9),
               max_score_diff=float(diff.max()), mean_score_diff=float(diff.mean()),
               same_choices=res["spectral"].best == res["cholesky"].best
               and res["spectral"].best_single == res["cholesky"].best_single)
    if args.json:
        print(json.dumps(out))
        return 0
    for s in ("spectral", "cholesky"):
        print(f"{s:9s} wall {out[s]['wall_s']:.1f} s, cpu {out[s]['cpu_s']:.1f} s, {out[s]['factorizations']} "
              "factorizations")
    print(f"cholesky / spectral cpu = {out['cpu_ratio_cholesky_to_spectral']:.1f}x; scores differ by <= "
          f"{out['max_score_diff']:.3f} (mean {out['mean_score_diff']:.1e}); same choices: {out['same_choices']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
