"""One split's fits and test-set prediction (no grid search) on a prepared subject: this tree against a reference.

    python3 benchmarks/bench_fit_predict.py --prepared JOB.npz [--split 1] [--reference main] [--threads 2]
                                            [--repeat 1] [--json]

``--prepared``: a stored prepare job of ``gazegrasp evaluate`` (:func:`peers.evaluation.jobs.load_samples`).
The split's training and test sets are built as :func:`edge.evaluation.evaluate_split` builds them; the grid
search is replaced by fixed hyper-parameters (EMG gamma 2^-10, CNN gamma 2^-16, lambda 2^-10, EMG+CNN weights
0.5 / 0.5: the search's own cost is ``benchmarks/bench_grid_solvers.py``'s), then
:func:`edge.evaluation.fit_classifiers` and :func:`edge.evaluation.predict_all` run as in the protocol. Each tree
(this working tree, and ``--reference``, a git revision exported with ``git archive``) runs in a fresh process,
alternating (``--repeat``). Printed: wall seconds of fit EMG, fit CNN, fit EMG+CNN and predict (the least
disturbed run of each tree), their ratio reference / this tree, process CPU seconds, and per classifier how
many test samples are predicted differently by the two trees (and, with ``--repeat`` >= 2, by the reference's two
runs: the run-to-run baseline).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from benchmarks.bench_prepare import export_tree  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]

# run inside the measured tree (PYTHONPATH=tree): argv = prepared job, split, threads, predictions out (.npz)
_CHILD = r"""
import json, resource, sys, time  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402
torch.set_num_threads(int(sys.argv[3]))
import edge.evaluation as ev  # noqa: E402
from edge.model_selection import Choice, SearchResult  # noqa: E402
from peers.evaluation.jobs import load_samples  # noqa: E402

def fixed_search(X, y, repetition, grid, progress=False):
    best = Choice(2.0**-10, (2.0**-10, 2.0**-16), (0.5, 0.5), float("nan"))
    single = {"emg": Choice(2.0**-10, (2.0**-10, None), (1.0, 0.0), float("nan")),
              "cnn": Choice(2.0**-10, (None, 2.0**-16), (0.0, 1.0), float("nan"))}
    return SearchResult(grid, [], np.zeros((0, 0, 0)), best, single)

ev.grid_search = fixed_search
samples, meta = load_samples(Path(sys.argv[1]))
split = int(sys.argv[2])
params = ev.TrainParams()
sampling = params.dataset.sampling
train_all = samples.repetitions([r for r in meta["repetitions"] if r != split])
train = train_all.every(sampling.stride(sampling.train_step_s))
hyper = train_all.every(sampling.stride(sampling.hyper_step_s))
test = samples.repetitions([split])
fit = ev.fit_classifiers(train, hyper, params)
t0 = time.perf_counter()
preds = ev.predict_all(fit, test)
times = {k: v for k, v in fit.times_s.items() if k != "grid_search"}
times["predict"] = time.perf_counter() - t0
np.savez(sys.argv[4], **{k.replace("+", "_"): v for k, v in preds.items()})
use = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"times_s": times, "cpu_s": use.ru_utime + use.ru_stime, "peak_rss_mb": use.ru_maxrss / 1024,
                  "n_train": len(train), "n_test": len(test)}))
"""

PHASES = ("fit_emg", "fit_cnn", "fit_emg_cnn", "predict")


def run_tree(tree: Path, prepared: str, split: int, threads: int, out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    proc = subprocess.run([sys.executable, "-c", _CHILD, prepared, str(split), str(threads), str(out)], cwd=tree,
                          env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"fit/predict in {tree} failed:\n{proc.stderr[-2000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prepared", required=True, help="a stored prepare job (.npz)")
    ap.add_argument("--split", type=int, default=1, help="the test repetition (default: 1)")
    ap.add_argument("--reference", default="main", help="git revision measured as the reference (default: main)")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--repeat", type=int, default=1, help="runs of each tree, alternating (default: 1)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.repeat < 1 or args.threads < 1:
        ap.error("--repeat and --threads must be >= 1")
    if not Path(args.prepared).is_file():
        ap.error(f"--prepared {args.prepared}: no such file")
    prepared = os.path.abspath(args.prepared)
    with tempfile.TemporaryDirectory(prefix="bench-fit-predict-") as tmp:
        tmp_path = Path(tmp)
        try:
            ref_tree = export_tree(args.reference, tmp_path / "reference")
        except subprocess.CalledProcessError as exc:
            ap.error(f"--reference {args.reference}: {exc.stderr.decode(errors='replace').strip()}")
        runs: dict[str, list[dict]] = {"reference": [], "this": []}
        for i in range(args.repeat):
            order = [("reference", ref_tree), ("this", ROOT)]
            for name, tree in order if i % 2 == 0 else order[::-1]:
                runs[name].append(run_tree(tree, prepared, args.split, args.threads, tmp_path / f"{name}-{i}.npz"))
        def changed(a: str, b: str) -> dict[str, int]:  # test samples whose predicted class differs, per classifier
            with np.load(tmp_path / f"{a}.npz") as pa, np.load(tmp_path / f"{b}.npz") as pb:
                return {k.replace("_", "+"): int((pa[k] != pb[k]).sum()) for k in pa.files}

        diff = changed("reference-0", "this-0")
        same = {k: v == 0 for k, v in diff.items()}
        # run-to-run: the reference against itself (MKL's threaded products need not be bit-reproducible)
        rerun = changed("reference-0", "reference-1") if args.repeat > 1 else None
    table = {p: {"reference_s": min(r["times_s"][p] for r in runs["reference"]),
                 "this_s": min(r["times_s"][p] for r in runs["this"])} for p in PHASES}
    table["sum"] = {k: sum(table[p][k] for p in PHASES) for k in ("reference_s", "this_s")}
    table["process cpu"] = {"reference_s": min(r["cpu_s"] for r in runs["reference"]),
                            "this_s": min(r["cpu_s"] for r in runs["this"])}
    for row in table.values():
        row["ratio"] = row["reference_s"] / row["this_s"] if row["this_s"] > 0 else float("nan")
    out = {"prepared": args.prepared, "split": args.split, "reference": args.reference, "threads": args.threads,
           "repeat": args.repeat, "n_train": runs["this"][0]["n_train"], "n_test": runs["this"][0]["n_test"],
           "phases": table, "same_predictions": same, "changed_predictions": diff,
           "reference_rerun_changed_predictions": rerun,
           "peak_rss_mb": {k: max(r["peak_rss_mb"] for r in v) for k, v in runs.items()}}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"split {args.split}: {out['n_train']} training, {out['n_test']} test samples; {args.threads} threads; "
          f"reference {args.reference}")
    print(f"{'phase':12s} {'reference s':>12s} {'this s':>9s} {'ratio':>7s}")
    for p, row in table.items():
        print(f"{p:12s} {row['reference_s']:12.2f} {row['this_s']:9.2f} {row['ratio']:7.2f}")
    print("test samples predicted differently, this vs reference: " + ", ".join(f"{k} {v}" for k, v in diff.items()))
    if rerun is not None:
        print("  reference vs its own rerun: " + ", ".join(f"{k} {v}" for k, v in rerun.items()))
    print(f"peak RSS MB: reference {out['peak_rss_mb']['reference']:.0f}, this {out['peak_rss_mb']['this']:.0f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
