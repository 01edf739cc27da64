"""Prepare-job benchmark: one subject's load / front end / vision / samples, this tree against a reference.

    python3 benchmarks/bench_prepare.py [--data DIR --subject S001 | --tasks 0,9,48,67 --repetitions 4]
                                        [--reference main] [--threads 2] [--repeat 1] [--json]

The prepare job (:func:`peers.evaluation.jobs.run_prepare`: load the recording, front end and fixations,
CNN features of the fixations, samples) runs in a fresh process for each code tree, with an empty feature
cache and store: this working tree, and the reference ``--reference`` (a git revision, exported with
``git archive`` into a temporary directory), one after the other (``--repeat`` alternates them). Printed: the
wall seconds of each phase (``meta["timing_s"]``) and the CPU seconds of the whole process (user + system,
all threads, including imports: less disturbed by other load than wall time) for both, the ratio
reference / this tree, peak RSS, and whether the results are the same: every array of the stored samples
(EMG features, CNN features, labels, times) compared exactly, else their largest absolute difference, and
the number of fixations.

Without ``--data`` a synthetic subject (seed 1, ``--tasks``, ``--repetitions``; ``all`` = full protocol) is
generated into a temporary directory first.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]

# run inside the measured tree (PYTHONPATH=tree): the prepare job as the evaluation runs it, its result as JSON
_CHILD = r"""
import json, sys
import torch
torch.set_num_threads(int(sys.argv[3]))
from edge.evaluation import TrainParams
from peers.evaluation.jobs import PrepareJob, run_prepare
store = sys.argv[4]
job = PrepareJob(sys.argv[1], sys.argv[2], TrainParams(), True, True, None, store + "/cache", store, int(sys.argv[3]))
res = run_prepare(job)
import resource
use = resource.getrusage(resource.RUSAGE_SELF)
res["cpu_s"] = use.ru_utime + use.ru_stime
res["peak_rss_mb"] = use.ru_maxrss / 1024
print(json.dumps(res, default=str))
"""

PHASES = ("load", "frontend", "vision", "samples")


def export_tree(revision: str, dest: Path) -> Path:
    """The files of git ``revision`` of this repository under ``dest`` (no history)."""
    dest.mkdir(parents=True)
    archive = subprocess.run(["git", "-C", str(ROOT), "archive", revision], check=True, capture_output=True).stdout
    subprocess.run(["tar", "-x", "-C", str(dest)], input=archive, check=True)
    return dest


def run_tree(tree: Path, data: str, subject: str, threads: int, store: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(tree)}
    t0 = time.perf_counter()
    proc = subprocess.run([sys.executable, "-c", _CHILD, data, subject, str(threads), str(store)], cwd=tree,
                          env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if proc.returncode != 0:
        raise RuntimeError(f"prepare in {tree} failed:\n{proc.stderr[-2000:]}")
    res = json.loads(proc.stdout.strip().splitlines()[-1])
    if not res["ok"]:
        raise RuntimeError(f"prepare in {tree} failed: {res['error']}")
    return {"wall_s": wall, "seconds": res["seconds"], "path": res["path"], "meta": res["meta"],
            "cpu_s": res["cpu_s"], "peak_rss_mb": res["peak_rss_mb"]}


def compare(path_a: str, path_b: str) -> dict:
    """Per array of two stored prepare jobs: "equal" or the largest absolute difference."""
    out = {}
    with np.load(path_a, allow_pickle=False) as a, np.load(path_b, allow_pickle=False) as b:
        for k in sorted(set(a.files) | set(b.files)):
            if k == "meta":
                continue
            if k not in a.files or k not in b.files or a[k].shape != b[k].shape:
                out[k] = "shape differs"
            elif np.array_equal(a[k], b[k], equal_nan=a[k].dtype.kind == "f"):
                out[k] = "equal"
            else:
                out[k] = float(np.nanmax(np.abs(a[k].astype(np.float64) - b[k].astype(np.float64))))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--data", default=None, help="subject directory root (default: generate a synthetic subject)")
    ap.add_argument("--subject", default="S001")
    ap.add_argument("--tasks", default="0,9,48,67", help="without --data: task indices ('all' = full protocol)")
    ap.add_argument("--repetitions", type=int, default=4)
    ap.add_argument("--reference", default="main", help="git revision measured as the reference (default: main)")
    ap.add_argument("--threads", type=int, default=2, help="torch threads of the prepare job (default: 2)")
    ap.add_argument("--repeat", type=int, default=1, help="runs of each tree, alternating (default: 1)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.repeat < 1 or args.threads < 1:
        ap.error("--repeat and --threads must be >= 1")
    with tempfile.TemporaryDirectory(prefix="bench-prepare-") as tmp:
        tmp_path = Path(tmp)
        try:
            ref_tree = export_tree(args.reference, tmp_path / "reference")
        except subprocess.CalledProcessError as exc:
            ap.error(f"--reference {args.reference}: {exc.stderr.decode(errors='replace').strip()}")
        data = args.data
        if data is None:
            # imported here, not at the top: keeps start-up fast
            from sim_sources import generate_subject, save_recording

            tasks = None if args.tasks == "all" else [int(t) for t in args.tasks.split(",")]
            data = str(tmp_path / "data")
            save_recording(generate_subject(args.subject, seed=1, tasks=tasks, repetitions=args.repetitions),
                           Path(data) / args.subject)
        data = os.path.abspath(data)
        runs: dict[str, list[dict]] = {"reference": [], "this": []}
        for i in range(args.repeat):
            for name, tree in (("reference", ref_tree), ("this", ROOT)):
                runs[name].append(run_tree(tree, data, args.subject, args.threads, tmp_path / f"store-{name}-{i}"))
        same = compare(runs["reference"][0]["path"], runs["this"][0]["path"])

    def best(name: str, phase: str) -> float:  # the least disturbed run of each tree
        return min(r["meta"]["timing_s"][phase] for r in runs[name])

    table = {p: {"reference_s": best("reference", p), "this_s": best("this", p)} for p in PHASES}
    table["total"] = {"reference_s": min(r["seconds"] for r in runs["reference"]),
                      "this_s": min(r["seconds"] for r in runs["this"])}
    table["process cpu"] = {"reference_s": min(r["cpu_s"] for r in runs["reference"]),
                            "this_s": min(r["cpu_s"] for r in runs["this"])}
    for row in table.values():
        row["ratio"] = row["reference_s"] / row["this_s"] if row["this_s"] > 0 else float("nan")
    fix = {name: runs[name][0]["meta"]["n_fixations"] for name in runs}
    rss = {name: max(r["peak_rss_mb"] for r in runs[name]) for name in runs}
    out = {"subject": args.subject, "data": args.data or f"synthetic tasks {args.tasks} x {args.repetitions}",
           "reference": args.reference, "threads": args.threads, "repeat": args.repeat, "phases": table,
           "n_fixations": fix, "peak_rss_mb": rss, "n_samples": runs["this"][0]["meta"]["n_samples"], "same": same}
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"prepare {args.subject} ({out['data']}), {args.threads} torch threads, reference {args.reference}, "
          f"best of {args.repeat}")
    print(f"  {'phase':<11} {'reference s':>12} {'this s':>9} {'ratio':>7}")
    for phase, row in table.items():
        print(f"  {phase:<11} {row['reference_s']:12.1f} {row['this_s']:9.1f} {row['ratio']:6.2f}x")
    print(f"  peak RSS MB: reference {rss['reference']:.0f}, this {rss['this']:.0f}")
    print(f"  fixations: reference {fix['reference']}, this {fix['this']}; samples {out['n_samples']}")
    for k, v in same.items():
        print(f"  {k:<14} {v if isinstance(v, str) else f'max abs difference {v:.3g}'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
