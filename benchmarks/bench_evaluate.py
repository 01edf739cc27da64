"""One subject through ``gazegrasp evaluate``'s protocol: wall time, peak memory, and the floor beside it.

    python3 benchmarks/bench_evaluate.py [--data DIR --subject S001 | --tasks 0,9,48,67 --repetitions 4]
                                         [--grid paper|small|FILE.json] [--no-vision] [--threads N]
                                         [--min-relative-std X] [--json]

Run: the subject's prepare job (front end, fixations, CNN features, samples) and its 4 split jobs
(:mod:`peers.evaluation.jobs`) one after another in one spawned child process (so its peak RSS is the
subject's alone), with the phases timed (prepare; per split: grid search, fits, prediction).

Floor, measured in the same run by this process on the split's own sizes: the dense linear algebra the protocol
cannot avoid as it is defined — the grid search's factorizations (the spectral solver of
:mod:`edge.ridge_spectral`: one float64 eigendecomposition of the fold's n_t^2 kernel and one (n_v, n_t) @ (n_t,
n_t) product per fold and EMG gamma; the Cholesky solver: one Cholesky per fold x kernel configuration x lambda);
fits: EMG on n_train, EMG+CNN on the n_train_v samples with a visual feature; the CNN classifier's held
features make its solve a U x U one, :mod:`edge.low_rank`, not counted)
with its two triangular solves, and every kernel-coefficient product (validation K_vt @ alpha per
factorization, test K_test,train @ alpha per classifier). Each distinct size is timed once (float32, the
protocol's dtype, ``--threads`` torch threads) and multiplied by its count. The kernel evaluations themselves
(chi2 / RBF distances and exponentials) are not in the floor: how fast they can be made is part of what the
ratio total / floor shows. With the Cholesky solver on a full-protocol subject with ``--grid paper`` this
takes about as long as the run itself (2,736 grid-search Choleskys per split); a quiet machine is needed for figures
worth comparing.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import resource
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np

from peers.evaluation.jobs import PrepareJob, SplitJob, load_samples, run_prepare, run_split
from peers.runtime.training import grid_by_name


def _child(data: str, subject: str, grid: str, vision: bool, threads: int, store: str,
           min_relative_std: float | None = None) -> dict:
    """The subject's jobs in this (child) process; returns times, sizes and peak RSS."""
    # imported here, not at the top: keeps start-up fast
    import torch

    torch.set_num_threads(threads)
    # imported here, not at the top: keeps start-up fast
    from edge.datasets import DatasetParams
    from edge.evaluation import TrainParams
    from edge.frontend import FrontEndParams
    from edge.model_selection import GridSpec, repetition_folds

    frontend = FrontEndParams()
    if min_relative_std is not None:
        frontend = replace(frontend, onsets=replace(frontend.onsets, min_relative_std=min_relative_std))
    params = TrainParams(grid=grid_by_name(grid), dataset=DatasetParams(frontend=frontend))
    t0 = time.perf_counter()
    prep = PrepareJob(os.path.abspath(data), subject, params, vision, True, None, str(Path(store) / "cache"), store,
                      threads)
    res = run_prepare(prep)
    if not res["ok"]:
        raise RuntimeError(res["error"])
    t_prepare = time.perf_counter() - t0
    samples, meta = load_samples(prep.path)
    sampling = params.dataset.sampling
    splits, sizes = [], []
    for rep in meta["repetitions"]:
        r = run_split(SplitJob(prep, rep, params, threads))
        if not r["ok"]:
            raise RuntimeError(r["error"])
        split = json.loads(Path(r["path"]).read_text())["split"]
        splits.append({"test_repetition": rep, "times_s": split["times_s"], "n_factorizations":
                       split["n_factorizations"], "accuracy": {k: v["accuracy"] for k, v in
                                                              split["classifiers"].items()}})
        train_all = samples.repetitions([x for x in meta["repetitions"] if x != rep])
        train = train_all.every(sampling.stride(sampling.train_step_s))
        hyper = train_all.every(sampling.stride(sampling.hyper_step_s))
        test = samples.repetitions([rep])
        visual = bool(train.has_visual.any() and hyper.has_visual.any() and len(samples.visual_table))
        h = hyper.take(np.flatnonzero(hyper.has_visual)) if visual else hyper
        folds = [(len(tr), len(va)) for tr, va in repetition_folds(h.repetition)]
        g: GridSpec = params.grid
        n_configs = len(g.configurations()) if visual else len(g.gammas[0])
        # the spectral solver (edge.ridge_spectral): one float64 eigendecomposition per fold and EMG gamma
        spectral = visual and split["n_factorizations"] == len(folds) * len(g.gammas[0])
        sizes.append({"folds": folds, "solver": "spectral" if spectral else "cholesky",
                      "per_fold_factorizations": len(g.gammas[0]) if spectral else n_configs * len(g.lams),
                      "n_train": len(train), "n_train_v": int(train.has_visual.sum()) if visual else 0,
                      "n_test": len(test), "n_test_v": int(test.has_visual.sum()) if visual else 0,
                      "classes": len(np.unique(samples.grasp))})
    return {"prepare_s": t_prepare, "total_s": time.perf_counter() - t0, "splits": splits, "sizes": sizes,
            "min_relative_std": params.dataset.frontend.onsets.min_relative_std,
            "peak_rss_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "n_samples": len(samples), "n_fixations": meta["n_fixations"]}


def _spd(n: int, rng):
    # imported here, not at the top: keeps start-up fast
    import torch

    x = torch.as_tensor(np.abs(rng.normal(size=(n, 48))).astype(np.float32))
    d = torch.cdist(x, x).square_()
    k = torch.exp(d * (-1.0 / float(d.mean() + 1e-12)))  # the values do not change a Cholesky's time
    k.diagonal().add_(2.0**-10 * n)
    return k


def _time_cholesky_solve(n: int, c: int, rng, cache: dict) -> float:
    # imported here, not at the top: keeps start-up fast
    import torch

    from edge.krls import cholesky_solve

    if n in cache:
        return cache[n]
    if n == 0:
        cache[n] = 0.0
        return 0.0
    k = _spd(n, rng)
    y = torch.ones((n, c), dtype=k.dtype)
    t0 = time.perf_counter()
    f, _ = torch.linalg.cholesky_ex(k)
    cholesky_solve(f, y)
    cache[n] = time.perf_counter() - t0
    return cache[n]


def _time_eigh(n: int, rng, cache: dict) -> float:
    # imported here, not at the top: keeps start-up fast
    import torch

    if n not in cache:
        k = _spd(n, rng).double()
        t0 = time.perf_counter()
        torch.linalg.eigh(k)
        cache[n] = time.perf_counter() - t0
    return cache[n]


def _time_product(m: int, n: int, c: int, rng, dtype=np.float32, block: int | None = None) -> float:
    """Seconds of one (m, n) @ (n, c) product; with ``block``, as ``m / block`` products of ``block`` rows (the
    way test prediction runs them, :data:`edge.krls._PREDICT_BLOCK`), one block timed and scaled: a whole
    (65k, 20k) operand would cost more memory than the run it measures."""
    # imported here, not at the top: keeps start-up fast
    import torch

    if m == 0 or n == 0:
        return 0.0
    rows = m if block is None else min(m, block)
    a = torch.as_tensor(rng.random((rows, n), dtype=np.float32).astype(dtype, copy=False))
    b = torch.as_tensor(rng.random((n, c), dtype=np.float32).astype(dtype, copy=False))
    a @ b  # warm-up: the first product of a shape pays for its buffers
    t0 = time.perf_counter()
    a @ b
    return (time.perf_counter() - t0) * m / rows


def floor(sizes: list[dict], threads: int) -> dict:
    """Seconds of the unavoidable Choleskys + solves and kernel-coefficient products (module doc)."""
    # imported here, not at the top: keeps start-up fast
    import torch

    from edge.krls import _PREDICT_BLOCK

    torch.set_num_threads(threads)
    rng = np.random.default_rng(0)
    chol: dict[int, float] = {}
    eig: dict[int, float] = {}
    out = {"grid_search_eigh": 0.0, "grid_search_cholesky": 0.0, "grid_search_products": 0.0, "fit_cholesky": 0.0,
           "predict_products": 0.0}
    for s in sizes:
        c = s["classes"]
        for n_t, n_v in s["folds"]:
            k = s["per_fold_factorizations"]
            if s.get("solver") == "spectral":  # per EMG gamma: eigh(K_tt) and K_vt @ Q, float64
                out["grid_search_eigh"] += k * _time_eigh(n_t, rng, eig)
                out["grid_search_products"] += k * _time_product(n_v, n_t, n_t, rng, np.float64)
                continue
            out["grid_search_cholesky"] += k * _time_cholesky_solve(n_t, c, rng, chol)
            out["grid_search_products"] += k * _time_product(n_v, n_t, c, rng)
        out["fit_cholesky"] += _time_cholesky_solve(s["n_train"], c, rng, chol)
        out["predict_products"] += _time_product(s["n_test"], s["n_train"], c, rng, block=_PREDICT_BLOCK)
        if s["n_train_v"]:  # EMG+CNN; the CNN classifier is solved and predicted through its distinct vectors
            out["fit_cholesky"] += _time_cholesky_solve(s["n_train_v"], c, rng, chol)
            out["predict_products"] += _time_product(s["n_test_v"], s["n_train_v"], c, rng, block=_PREDICT_BLOCK)
    out["total"] = float(sum(out.values()))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="subject directory root (default: generate a synthetic subject)")
    ap.add_argument("--subject", default="S001")
    ap.add_argument("--tasks", default="0,9,48,67", help="without --data: task indices ('all' = full protocol)")
    ap.add_argument("--repetitions", type=int, default=4)
    ap.add_argument("--grid", default="small")
    ap.add_argument("--no-vision", action="store_true")
    ap.add_argument("--threads", type=int, default=os.cpu_count() or 1, help="torch threads (default: all CPUs)")
    ap.add_argument("--min-relative-std", type=float, default=None,
                    help="onset gate (default: the pipeline's; 0: the paper's rule, as measured before it changed)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench-evaluate-") as tmp:
        data = args.data
        if data is None:
            # imported here, not at the top: keeps start-up fast
            from sim_sources import generate_subject, save_recording

            tasks = None if args.tasks == "all" else [int(t) for t in args.tasks.split(",")]
            data = str(Path(tmp) / "data")
            save_recording(generate_subject(args.subject, seed=1, tasks=tasks, repetitions=args.repetitions),
                           Path(data) / args.subject)
        ctx = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(1, mp_context=ctx) as pool:
            run = pool.submit(_child, data, args.subject, args.grid, not args.no_vision, args.threads,
                              str(Path(tmp) / "store"), args.min_relative_std).result()
        t0 = time.perf_counter()
        fl = floor(run["sizes"], args.threads)
        floor_wall = time.perf_counter() - t0
    protocol = sum(s["times_s"]["total"] for s in run["splits"])
    phases = {k: sum(s["times_s"].get(k, 0.0) for s in run["splits"])
              for k in ("grid_search", "fit_emg", "fit_cnn", "fit_emg_cnn", "predict")}
    out = {"subject": args.subject, "data": args.data or f"synthetic tasks {args.tasks} x {args.repetitions}",
           "grid": args.grid, "vision": not args.no_vision, "threads": args.threads,
           "min_relative_std": run["min_relative_std"], "n_samples": run["n_samples"],
           "n_fixations": run["n_fixations"], "total_s": run["total_s"], "prepare_s": run["prepare_s"],
           "protocol_s": protocol, "phases_s": phases, "peak_rss_mb": run["peak_rss_mb"], "floor_s": fl,
           "floor_measure_wall_s": floor_wall, "ratio_total_to_floor": run["total_s"] / max(fl["total"], 1e-12),
           "ratio_protocol_to_floor": protocol / max(fl["total"], 1e-12), "splits": run["splits"]}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"{out['data']}: {run['n_samples']} samples, {run['n_fixations']} fixations, grid {args.grid}, "
          f"{args.threads} threads")
    print(f"  total {run['total_s']:.1f} s (prepare {run['prepare_s']:.1f} s, splits {protocol:.1f} s: "
          + ", ".join(f"{k} {v:.1f}" for k, v in phases.items()) + f"), peak RSS {run['peak_rss_mb']:.0f} MB")
    print(f"  floor {fl['total']:.2f} s (" + ", ".join(f"{k} {v:.2f}" for k, v in fl.items() if k != "total")
          + f"); total / floor = {out['ratio_total_to_floor']:.1f}x, splits / floor = "
            f"{out['ratio_protocol_to_floor']:.1f}x")
    return 0


if __name__ == "__main__":
    sys.exit(main())
