"""One grid search (paper grid, 3 folds) with the spectral and the Cholesky solver on the same data.

    python3 benchmarks/bench_grid_solvers.py [--per-rep 200] [--hold 10] [--threads 1] [--json]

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
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-rep", type=int, default=200, help="samples per repetition (fold n_t = 2x this)")
    ap.add_argument("--hold", type=int, default=10, help="samples per distinct CNN vector")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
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
