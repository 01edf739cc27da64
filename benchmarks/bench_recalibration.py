"""Few-shot recalibration: one incremental update vs retraining on the union, time and accuracy, same run.

    python3 benchmarks/bench_recalibration.py [--day1-tasks-per-grasp 3] [--repetitions 4] [--reps 1]
                                              [--shift 1] [--gain 0.8] [--json]

Data (synthetic, labelled so in the output): subject S001 on day 1 performs ``3 x 10`` tasks (three per grasp of
the paper's ten) x 4 repetitions (~10,000 training rows at the paper's 100 ms training step); on day 2 the same
subject (same anatomy, ``subject_seed``; other timeline, noise and scene) performs one task per grasp x 4
repetitions with the armband donned ``--shift`` electrodes further round and its gain x ``--gain`` (a channel
roll and a scale applied here to the generated EMG: the generator's own drift model is not used). The day-1
model is the EMG-only KRLS of ``gazegrasp train`` (small grid). Day 2's first ``--reps`` repetition of every
grasp (sub-sampled at the training step: m rows) recalibrates it; its other repetitions are scored (every 50 ms).

Printed (one run, same machine state): building the update state from the stored model (kernel + Cholesky of the
n rows: what a model loaded from a file costs once), the update (block Cholesky step, m new rows), retraining
on the union with the same hyper-parameters and ridge (kernel + Cholesky of n + m rows: the from-scratch
reference, which equals the update's solution), the same with Rifkin's rescaled ridge ``lam * (n + m)``, and an
update at a budget of n rows (m old rows dropped by the rule, then re-factorized); accuracy on day 2's scored
repetitions for the static model, each of these, and ``max |alpha_update - alpha_union|``. Target: the update
<= 2 s for n ~ 10,000 on 2 cores; accuracy within 1 point of the union retrain.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from edge.taxonomy import protocol_tasks
from peers.runtime.training import session_samples

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def _sessions(per_grasp: int, repetitions: int, shift: int, gain: float):
    # imported here, not at the top: keeps start-up fast
    from sim_sources import generate_subject

    tasks = protocol_tasks()
    by_grasp: dict[int, list[int]] = {}
    for i, t in enumerate(tasks):
        by_grasp.setdefault(t.grasp, []).append(i)
    day1_tasks = sorted(i for ids in by_grasp.values() for i in ids[:per_grasp])
    day2_tasks = sorted(ids[per_grasp % len(ids)] for ids in by_grasp.values())  # one task per grasp
    day1 = generate_subject("S001", seed=1, subject_seed=7, tasks=day1_tasks, repetitions=repetitions)
    day2 = generate_subject("S001", seed=2, subject_seed=7, tasks=day2_tasks, repetitions=repetitions)
    roll = [(c + shift) % day2.n_channels for c in range(day2.n_channels)]
    day2.emg[:] = day2.emg[:, roll] * np.float32(gain)
    return day1, day2


class _Clock:
    """Wall and process CPU seconds (all threads) of a block: on a shared machine the CPU seconds / threads
    estimate the wall time on free cores."""

    def __enter__(self):
        self.w, self.c = time.perf_counter(), time.process_time()
        return self

    def __exit__(self, *exc):
        self.wall, self.cpu = time.perf_counter() - self.w, time.process_time() - self.c


def _accuracy(clf, x, y) -> float:
    return float(np.mean(clf.predict(x) == y))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--day1-tasks-per-grasp", type=int, default=3)
    ap.add_argument("--repetitions", type=int, default=4)
    ap.add_argument("--reps", type=int, default=1, help="recalibration repetitions of day 2 (K)")
    ap.add_argument("--shift", type=int, default=1, help="electrodes the band is rotated by on day 2")
    ap.add_argument("--gain", type=float, default=0.8, help="EMG gain on day 2")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    # imported here, not at the top: keeps start-up fast
    import torch

    from edge.evaluation import TrainParams, train_model
    from edge.krls import KRLSClassifier
    from edge.model_selection import GridSpec
    from edge.recalibration import IncrementalKRLS, first_repetitions, sample_stride

    out: dict = {"data": "synthetic", "torch_threads": torch.get_num_threads()}
    t0 = time.perf_counter()
    day1, day2 = _sessions(args.day1_tasks_per_grasp, args.repetitions, args.shift, args.gain)
    params = TrainParams(grid=GridSpec.small())
    s1, _, _, _, _ = session_samples(day1, params.dataset, vision=False)
    s2, _, _, _, _ = session_samples(day2, params.dataset, vision=False)
    out["data_s"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    model = train_model(day1, params, samples=s1)
    out["train_day1_s"] = time.perf_counter() - t0
    clf = model.fallback
    stride = sample_stride(model, None)
    first, rest = first_repetitions(s2, args.reps)
    first = first.every(stride)
    rest = rest.every(sample_stride(model, 0.05))
    x_new = model.scale({"emg": first.emg})
    x_test = model.scale({"emg": rest.emg})
    n, m = clf.dual_coef_.shape[0], len(first)
    out.update({"n_train": n, "m_new": m, "n_scored": len(rest), "reps": args.reps})

    with _Clock() as c:
        inc = IncrementalKRLS.from_classifier(clf)
    out["state_build_s"], out["state_build_cpu_s"] = c.wall, c.cpu
    ridge = inc.ridge_
    with _Clock() as c:
        inc.partial_fit(x_new, first.grasp)
    out["update_s"], out["update_cpu_s"] = c.wall, c.cpu
    updated = inc.to_classifier()

    x_union = {"emg": np.concatenate([clf.X_fit_["emg"], x_new["emg"]])}
    y_union = np.concatenate([inc.y_fit_[:n], first.grasp])
    with _Clock() as c:
        union = KRLSClassifier(clf.cues, ridge, scale_lambda_by_n=False, dtype=clf.dtype, solver="cholesky")
        union.fit(x_union, y_union)
    out["union_retrain_s"], out["union_retrain_cpu_s"] = c.wall, c.cpu
    rescaled = KRLSClassifier(clf.cues, clf.lam, clf.scale_lambda_by_n, clf.dtype, "cholesky").fit(x_union, y_union)

    budgeted = IncrementalKRLS.from_classifier(clf, budget=n)
    with _Clock() as c:
        budgeted.partial_fit(x_new, first.grasp)
    out["budget_update_s"], out["budget_update_cpu_s"] = c.wall, c.cpu
    out["budget_dropped"] = budgeted.last_update_["dropped"]

    out["max_abs_alpha_diff"] = float(np.abs(updated.dual_coef_ - union.dual_coef_).max())
    out["max_abs_alpha"] = float(np.abs(union.dual_coef_).max())
    out["accuracy"] = {"static": _accuracy(clf, x_test, rest.grasp), "update": _accuracy(updated, x_test, rest.grasp),
                       "union_retrain": _accuracy(union, x_test, rest.grasp),
                       "union_retrain_rescaled_ridge": _accuracy(rescaled, x_test, rest.grasp),
                       "update_budget_n": _accuracy(budgeted.to_classifier(), x_test, rest.grasp)}
    out["speedup_vs_union"] = out["union_retrain_s"] / out["update_s"]
    out["speedup_vs_union_cpu"] = out["union_retrain_cpu_s"] / out["update_cpu_s"]
    if args.json:
        print(json.dumps(out))
        return 0
    a = out["accuracy"]
    print(f"data: SYNTHETIC (S001 day 1 -> day 2, band rotated {args.shift} electrode(s), gain {args.gain}); "
          f"torch threads {out['torch_threads']}")
    print(f"model: n = {n} training rows; recalibration: m = {m} rows (first {args.reps} rep of every grasp); "
          f"scored: {len(rest)} samples of the other reps")
    print(f"data generation and features {out['data_s']:.0f} s, day-1 training {out['train_day1_s']:.0f} s; "
          "times below: wall s / process CPU s (all threads)")
    for key, what in (("state_build", "state build (kernel + Cholesky of n, once per loaded model)"),
                      ("update", "update (block Cholesky step, m rows)"),
                      ("union_retrain", "union retrain (same ridge, kernel + Cholesky of n + m)"),
                      ("budget_update", f"update at budget n (drops {out['budget_dropped']} rows, re-factorizes)")):
        print(f"  {what:<66} {out[key + '_s']:7.2f} / {out[key + '_cpu_s']:7.2f}")
    print(f"  update vs union retrain: {out['speedup_vs_union']:.1f}x faster (wall), "
          f"{out['speedup_vs_union_cpu']:.1f}x (CPU)")
    print(f"max |alpha_update - alpha_union| = {out['max_abs_alpha_diff']:.2e} (max |alpha| "
          f"{out['max_abs_alpha']:.2f})")
    print(f"accuracy on day 2: static {100 * a['static']:.1f} %, update {100 * a['update']:.1f} %, union retrain "
          f"{100 * a['union_retrain']:.1f} % (rescaled ridge {100 * a['union_retrain_rescaled_ridge']:.1f} %), "
          f"update at budget {100 * a['update_budget_n']:.1f} %")
    return 0


if __name__ == "__main__":
    sys.exit(main())
