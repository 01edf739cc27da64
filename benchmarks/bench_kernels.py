"""Kernel benchmarks: the compiled exp-chi2 distance and the low-rank KRLS fit, each against its reference.

    python3 benchmarks/bench_kernels.py [--rows 4096] [--cols 19000] [--dim 48] [--fit-n 6000] [--fit-u 400]
                                        [--threads 2] [--json]

- chi2 distance of a (rows, dim) block to (cols, dim) training rows (defaults: one test-prediction block of the
  evaluation against ~19,000 training vectors of 48 mDWT dimensions): :func:`edge.kernels.chi2_distance` (the
  numba kernel of :mod:`edge.chi2_jit`) vs :func:`edge.kernels.chi2_distance_torch` (the torch reference),
  float32, median of ``--repeat`` runs; pairs per second, ratio, largest relative difference. Also the cost of
  the first call in a fresh process (numba's on-disk cache load, or the compilation on a cold cache).
- KRLS fit of a held cue (``--fit-n`` rows carrying ``--fit-u`` distinct RBF vectors, as CNN features are):
  ``solver="low_rank"`` (one U^2 float64 solve) vs ``solver="cholesky"`` (the dense n^2 Cholesky), and the
  largest difference of their dual coefficients.
Timings on a shared machine are noisy: read the ratios (both sides measured in the same run).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time

import numpy as np
import torch

from edge.kernels import CueKernel, chi2_distance, chi2_distance_torch
from edge.krls import KRLSClassifier


def _median_time(fn, repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), out


def first_call_s() -> float:
    """Seconds of ``import edge.kernels`` + one tiny float32 and float64 chi2 call in a fresh interpreter."""
    code = ("import time; t = time.perf_counter(); import numpy as np, torch; from edge.kernels import chi2_distance; "
            "x = np.ones((2, 3)); chi2_distance(x, x); chi2_distance(x, x, torch.float64); "
            "print(time.perf_counter() - t)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def bench_chi2(rows: int, cols: int, dim: int, repeat: int) -> dict:
    rng = np.random.default_rng(0)
    x = rng.gamma(2.0, 1.0, (rows, dim)).astype(np.float32)
    y = rng.gamma(2.0, 1.0, (cols, dim)).astype(np.float32)
    x[:, : dim // 8] = 0.0  # some zero features, as silent mDWT channels give
    chi2_distance(x[:2], y[:2])  # load / compile
    t_jit, d_jit = _median_time(lambda: chi2_distance(x, y), repeat)
    t_ref, d_ref = _median_time(lambda: chi2_distance_torch(x, y), repeat)
    rel = float(((d_jit - d_ref).abs() / d_ref.abs().clamp_min(1e-30)).max())
    pairs = rows * cols
    return {"rows": rows, "cols": cols, "dim": dim, "jit_s": t_jit, "torch_s": t_ref,
            "jit_gpairs_per_s": pairs / t_jit / 1e9, "torch_gpairs_per_s": pairs / t_ref / 1e9,
            "speedup": t_ref / t_jit, "max_relative_difference": rel}


def bench_low_rank_fit(n: int, u: int) -> dict:
    rng = np.random.default_rng(1)
    feats = rng.normal(size=(u, 64)).astype(np.float32)
    x = {"cnn": feats[np.sort(rng.integers(0, u, n))]}
    y = rng.integers(0, 11, n)
    cues = [CueKernel("cnn", "rbf", 1.0 / 128, 1.0)]
    out = {"n": n, "distinct": int(len(np.unique(x["cnn"], axis=0)))}
    fits = {}
    for solver in ("low_rank", "cholesky"):
        t0 = time.perf_counter()
        fits[solver] = KRLSClassifier(cues, 2.0**-8, solver=solver).fit(x, y)
        out[f"{solver}_s"] = time.perf_counter() - t0
    out["speedup"] = out["cholesky_s"] / out["low_rank_s"]
    a, b = fits["low_rank"].dual_coef_, fits["cholesky"].dual_coef_
    out["max_dual_difference_relative"] = float(np.abs(a - b).max() / np.abs(b).max())
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--rows", type=int, default=4096)
    ap.add_argument("--cols", type=int, default=19000)
    ap.add_argument("--dim", type=int, default=48)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--fit-n", type=int, default=6000)
    ap.add_argument("--fit-u", type=int, default=400)
    ap.add_argument("--threads", type=int, default=2, help="torch (and so numba) threads")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if min(args.rows, args.cols, args.dim, args.repeat, args.fit_n, args.fit_u, args.threads) < 1:
        print("bench_kernels: sizes, --repeat and --threads must be >= 1", file=sys.stderr)
        return 2
    torch.set_num_threads(args.threads)
    res = {"threads": args.threads, "first_call_s": first_call_s(),
           "chi2": bench_chi2(args.rows, args.cols, args.dim, args.repeat),
           "low_rank_fit": bench_low_rank_fit(args.fit_n, args.fit_u)}
    if args.json:
        print(json.dumps(res))
        return 0
    c, f = res["chi2"], res["low_rank_fit"]
    print(f"first chi2 call in a fresh process (import + cache load or compile): {res['first_call_s']:.2f} s")
    print(f"chi2 {c['rows']} x {c['cols']} x {c['dim']} float32, {args.threads} threads: "
          f"numba {c['jit_s']:.3f} s ({c['jit_gpairs_per_s']:.3f} Gpairs/s), "
          f"torch reference {c['torch_s']:.3f} s ({c['torch_gpairs_per_s']:.3f} Gpairs/s), "
          f"speedup {c['speedup']:.1f}x, max relative difference {c['max_relative_difference']:.1e}")
    print(f"KRLS fit, n = {f['n']} rows with {f['distinct']} distinct RBF vectors: low_rank {f['low_rank_s']:.3f} s, "
          f"cholesky {f['cholesky_s']:.3f} s, speedup {f['speedup']:.1f}x, "
          f"max dual difference {f['max_dual_difference_relative']:.1e} (relative to max |alpha|)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
