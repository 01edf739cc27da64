"""Learning benchmarks: online per-tick prediction, solver choice for the grid search, kernel throughput.

    python3 benchmarks/bench_learning.py [--model MODEL.npz | --tasks N] [--ticks 2000] [--n-solver 3000] [--json]

- Online prediction (:class:`edge.online_predictor.OnlinePredictor`): median / p99 time of one 10 ms tick
  (one mDWT vector -> class and scores) with the visual cue held, in EMG-only fallback mode, and of one
  ``set_visual`` (a fixation). Reference measured in the same run: the batch classifier
  (``KRLSClassifier.decision_function``) on the same vectors, per sample. Target: <= 1 ms median per tick
  with a model trained on three repetitions of a full-protocol subject (~19,000 training vectors): pass
  ``--model`` a file from ``gazegrasp train --data DIR --subject S001 --repetitions 1 2 3 --out MODEL``.
  Without ``--model`` a model is trained here on a small synthetic subject (``--tasks``, small grid, EMG-only
  unless the vision stack's feature cache is available) — then n is small and the figure is only indicative.
- Solver reference for one grid-search fold of n_t x n_t (default 3,000): 6 float32 Choleskys (one per lambda)
  vs one eigendecomposition (float32 and float64), and the paper-grid totals they imply; the solve with a
  factor by two triangular solves (``edge.krls.cholesky_solve``) vs ``torch.cholesky_solve``.
- exp-chi2 distance throughput (pairs per second) at 48 dimensions.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import torch

from edge.kernels import chi2_distance
from edge.krls import cholesky_solve
from edge.online_predictor import OnlinePredictor
from peers.runtime.model_files import load_model
from peers.runtime.training import train_recording


def _time_each(fn, items) -> list[float]:
    """Seconds of ``fn(item)`` for every item, one call at a time."""
    times = []
    for item in items:
        t0 = time.perf_counter()
        fn(item)
        times.append(time.perf_counter() - t0)
    return times


def _stats(samples: list[float]) -> dict:
    a = np.asarray(samples) * 1e3
    return {"median_ms": float(np.median(a)), "p99_ms": float(np.percentile(a, 99)), "n": len(a)}


def bench_online(model, emg: np.ndarray, visual: np.ndarray | None, ticks: int) -> dict:
    pred = OnlinePredictor(model)
    n = min(ticks, len(emg))
    x = emg[:n]
    out: dict = {"n_train_main": int(model.main.dual_coef_.shape[0]),
                 "n_train_fallback": int(model.fallback.dual_coef_.shape[0]), "visual_cues": model.visual_cues}
    for _ in range(20):  # warm-up
        pred.predict(x[0])
    out["tick_fallback"] = _stats(_time_each(pred.predict, x[:n]))
    if visual is not None and model.visual_cues:
        out["set_visual"] = _stats(_time_each(pred.set_visual, visual[: min(50, len(visual))]))
        out["tick_visual"] = _stats(_time_each(pred.predict, x[:n]))
    # reference: the batch classifier on the same vectors, per sample
    t0 = time.perf_counter()
    model.fallback.decision_function(model.scale({"emg": x}))
    out["batch_per_sample_ms"] = (time.perf_counter() - t0) / n * 1e3
    key = "tick_visual" if "tick_visual" in out else "tick_fallback"
    out["ratio_online_to_batch"] = out[key]["median_ms"] / out["batch_per_sample_ms"]
    out["meets_1ms_median"] = out[key]["median_ms"] <= 1.0
    return out


def bench_solvers(n: int, n_lams: int = 6, classes: int = 11) -> dict:
    rng = np.random.default_rng(0)
    x = torch.as_tensor(np.abs(rng.normal(size=(n, 48))).astype(np.float32))
    t0 = time.perf_counter()
    d = chi2_distance(x, x)
    t_chi2 = time.perf_counter() - t0
    k = torch.exp(d * (-1.0 / float(d.median())))
    y = torch.as_tensor(np.where(rng.integers(0, classes, (n, 1)) == np.arange(classes), 1.0, -1.0), dtype=k.dtype)
    t0 = time.perf_counter()
    for j in range(n_lams):
        kk = k.clone()
        kk.diagonal().add_(2.0 ** (-14 + 2 * j) * n)
        f, _ = torch.linalg.cholesky_ex(kk)
        cholesky_solve(f, y)
    t_chol = (time.perf_counter() - t0) / n_lams
    # edge.krls.cholesky_solve (two triangular solves) against torch.cholesky_solve on the same factor
    t_tri = float(np.median(_time_each(lambda _: cholesky_solve(f, y), range(5))))
    t_torch = float(np.median(_time_each(lambda _: torch.cholesky_solve(y, f), range(5))))
    t0 = time.perf_counter()
    torch.linalg.eigh(k)
    t_eigh32 = time.perf_counter() - t0
    t0 = time.perf_counter()
    torch.linalg.eigh(k.to(torch.float64))
    t_eigh64 = time.perf_counter() - t0
    configs, folds = 152, 3  # paper grid after collapsing w = 0 and w = 1
    return {"n": n, "chol32_solve_s": t_chol, "eigh32_s": t_eigh32, "eigh64_s": t_eigh64,
            "ratio_eigh64_to_6_chol": t_eigh64 / (n_lams * t_chol),
            "triangular_solves_s": t_tri, "torch_cholesky_solve_s": t_torch,
            "ratio_torch_cholesky_solve_to_triangular": t_torch / t_tri,
            "paper_grid_cholesky_s": configs * folds * n_lams * t_chol,
            "paper_grid_eigh64_s": configs * folds * t_eigh64,
            "chi2_pairs_per_s": n * n / t_chi2}


def _small_model(tasks: int):
    # imported here, not at the top: keeps start-up fast
    from sim_sources import generate_subject

    rec = generate_subject("S001", seed=0, tasks=list(range(0, 75, max(75 // tasks, 1)))[:tasks])
    model = train_recording(rec, grid="small", vision=False, repetitions=[1, 2, 3])
    return model, rec


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default=None, help="a trained model file (gazegrasp train ... --repetitions 1 2 3)")
    ap.add_argument("--tasks", type=int, default=6, help="without --model: tasks of the small synthetic subject")
    ap.add_argument("--ticks", type=int, default=2000)
    ap.add_argument("--n-solver", type=int, default=3000, help="fold size for the solver reference (0 = skip)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    out: dict = {"torch_threads": torch.get_num_threads()}
    if args.model:
        model = load_model(args.model)
        out["model"] = args.model
    else:
        model, _ = _small_model(args.tasks)
        out["model"] = f"trained here: {args.tasks} synthetic tasks, repetitions 1-3, small grid, EMG only"
    # test vectors: the fallback's own training vectors in raw units, shuffled (realistic values)
    rng = np.random.default_rng(1)
    raw = model.fallback.X_fit_["emg"] / np.float32(model.cue_scales.get("emg", 1.0))
    emg = raw[rng.permutation(len(raw))]
    visual = None
    if model.visual_cues:
        name = model.visual_cues[0]
        vis = np.unique(model.main.X_fit_[name], axis=0) / np.float32(model.cue_scales.get(name, 1.0))
        visual = vis[rng.permutation(len(vis))]
    out["online"] = bench_online(model, emg, visual, args.ticks)
    if args.n_solver:
        out["solvers"] = bench_solvers(args.n_solver)
    if args.json:
        print(json.dumps(out))
        return 0
    o = out["online"]
    print(f"model: {out['model']}  (main n={o['n_train_main']}, fallback n={o['n_train_fallback']}, "
          f"visual cues {o['visual_cues']}, torch threads {out['torch_threads']})")
    print(f"  tick, EMG-only fallback: median {o['tick_fallback']['median_ms']:.3f} ms, "
          f"p99 {o['tick_fallback']['p99_ms']:.3f} ms")
    if "tick_visual" in o:
        print(f"  tick, visual held:       median {o['tick_visual']['median_ms']:.3f} ms, "
              f"p99 {o['tick_visual']['p99_ms']:.3f} ms; set_visual median {o['set_visual']['median_ms']:.3f} ms")
    print(f"  reference batch decision_function: {o['batch_per_sample_ms']:.4f} ms/sample; "
          f"online/batch = {o['ratio_online_to_batch']:.1f}x; <= 1 ms median: {o['meets_1ms_median']}")
    if "solvers" in out:
        s = out["solvers"]
        print(f"solver reference at n={s['n']}: Cholesky+solve {s['chol32_solve_s']:.3f} s (float32) per lambda, "
              f"eigh {s['eigh32_s']:.2f} s float32 / {s['eigh64_s']:.2f} s float64; "
              f"eigh64 / 6 Choleskys = {s['ratio_eigh64_to_6_chol']:.1f}x")
        print(f"  paper grid (152 configs x 3 folds): Cholesky {s['paper_grid_cholesky_s'] / 60:.1f} min vs "
              f"eigh {s['paper_grid_eigh64_s'] / 60:.1f} min; chi2 {s['chi2_pairs_per_s'] / 1e6:.0f} M pairs/s")
        print(f"  solve with the factor: two triangular solves {1e3 * s['triangular_solves_s']:.1f} ms, "
              f"torch.cholesky_solve {1e3 * s['torch_cholesky_solve_s']:.1f} ms "
              f"(= {s['ratio_torch_cholesky_solve_to_triangular']:.1f}x)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
