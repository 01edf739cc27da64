"""Two synthetic subjects through ``gazegrasp evaluate``: the local process pool vs a real local Dask cluster.

    python3 benchmarks/bench_cluster.py [--tasks 0,9,48,67] [--repetitions 4] [--grid small] [--vision] [--json]

Generates the subjects (not timed), then runs the same ``evaluate`` command twice, each in a fresh job store:
with the local pool (``--workers 2``) and against a ``distributed.LocalCluster`` of 2 worker processes
(scheduler and workers on 127.0.0.1, 1 thread each, ``MEM`` resources declared), both with ``--threads 1``
so both run two 1-thread jobs at a time. Prints each wall time (the cluster's start-up excluded, the client's
connection included), the ratio cluster / local, and whether the two reports' numbers are identical (they must
be: the same jobs, run elsewhere).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))

from peers import cli  # noqa: E402

TIMING_KEYS = {"times_s", "timing_s"}


def _strip(o):
    if isinstance(o, dict):
        return {k: _strip(v) for k, v in o.items() if k not in TIMING_KEYS}
    if isinstance(o, list):
        return [_strip(v) for v in o]
    return o


def _numbers(report: dict) -> dict:
    return _strip({k: report.get(k) for k in ("subjects", "summary", "tables", "failed")})


def _evaluate(argv: list[str]) -> tuple[float, dict]:
    out = io.StringIO()
    t0 = time.perf_counter()
    with contextlib.redirect_stdout(out):
        code = cli.main(argv)
    seconds = time.perf_counter() - t0
    if code != 0:
        raise RuntimeError(f"evaluate exited {code}")
    return seconds, json.loads(out.getvalue())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--tasks", default="0,9,48,67", help="task indices of each synthetic subject")
    ap.add_argument("--repetitions", type=int, default=4)
    ap.add_argument("--grid", default="small", help="paper, small or a JSON file")
    ap.add_argument("--vision", action="store_true", help="with fixations and CNN features (default EMG only)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    # imported here, not at the top: keeps start-up fast
    import distributed

    from sim_sources import generate_subject, save_recording

    with tempfile.TemporaryDirectory(prefix="bench-cluster-") as tmp:
        root = Path(tmp)
        tasks = [int(t) for t in args.tasks.split(",")]
        for i, sid in enumerate(("S001", "S002")):
            save_recording(generate_subject(sid, seed=21 + i, tasks=tasks, repetitions=args.repetitions),
                           root / "data" / sid)
        common = ["evaluate", "--data", str(root / "data"), "--grid", args.grid, "--threads", "1", "--json",
                  "--no-progress", "--cache", str(root / "cache")]
        if not args.vision:
            common.append("--no-vision")
        local_s, local = _evaluate([*common, "--out", str(root / "local"), "--workers", "2"])
        with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None,
                                      host="127.0.0.1", scheduler_port=0, resources={"MEM": 8e9}) as cluster:
            dask_s, dask = _evaluate([*common, "--out", str(root / "dask"), "--scheduler", cluster.scheduler_address])
    equal = _numbers(local) == _numbers(dask)
    result = {"subjects": 2, "tasks": tasks, "repetitions": args.repetitions, "grid": args.grid,
              "vision": args.vision, "jobs": local["jobs"]["total"], "local_pool_s": local_s, "dask_cluster_s": dask_s,
              "ratio_dask_to_local": dask_s / local_s, "identical_numbers": equal}
    if args.json:
        print(json.dumps(result))
    else:
        print(f"2 subjects x {len(tasks)} tasks x {args.repetitions} repetitions, grid {args.grid}, "
              f"{'with' if args.vision else 'no'} vision, {result['jobs']} jobs: local pool (2 workers) "
              f"{local_s:.1f} s, Dask cluster (2 worker processes) {dask_s:.1f} s, ratio {dask_s / local_s:.2f}; "
              f"identical numbers: {equal}")
    return 0 if equal else 1


if __name__ == "__main__":
    sys.exit(main())
