"""Unsupervised adaptation during use: vision-confirmed vs EMG-confident pseudo-labels vs none, on a stream (SYNTHETIC).

    python3 benchmarks/bench_adaptation.py [--tasks 0,9,18,27,36] [--repetitions 6] [--train-reps 2]
                                           [--drift 0.6] [--opt KEY=VALUE ...] [--live] [--json]

Data (synthetic, labelled so in the output): subject S001 performs ``--tasks`` (default five tasks of five grasps)
x ``--repetitions``. The model is ``gazegrasp train``'s (small grid, EMG+CNN with the default backbone, held-back
windows kept) on the first ``--train-reps`` repetitions. The later repetitions are streamed tick by tick (10 ms,
the offline twin of the fusion peer's front end: :func:`peers.runtime.training.session_samples`) through the
model's :class:`edge.online_predictor.OnlinePredictor` (the fusion peer's tick path; the visual feature of the
latest fixation is held as online). **Drift** (applied here; the generator's own drift is another item): each
channel's EMG gain moves linearly from 1 at the first streamed repetition to ``1 + d_c`` at the last, ``d_c``
seeded uniform in ``[-drift, +drift]``; it is applied to the mDWT features, which equals scaling the EMG (mDWT is
positively homogeneous: sums of absolute wavelet coefficients of a linear filter's output).

Each strategy streams the same ticks: ``none`` (the static model), ``confidence`` and ``vision`` (the rule of
:mod:`edge.adaptation`: the same :class:`Adapter` and :class:`ModelUpdater` the fusion peer runs; updates are
applied as soon as they are due, i.e. the next tick uses the updated model: the live peer's update is later by
its compute time). Printed per strategy: stream accuracy (every tick; and on the last repetition), pseudo-label
precision (accepted labels equal to the truth at their tick), rows accepted by rule, updates kept and refused
by the guard, update seconds; the offline per-tick cost of prediction with and without the tap + offer.

``--live``: also runs router, armband replay and fusion peer twice (EMG-only model, ``--no-vision``: the CNN would
dominate this small machine; without and with ``--adapt confidence``), same session, and prints each run's
tick -> command p50/p99 and the updates of the adapted run (the peer's ``--json`` summary).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from dataclasses import replace  # noqa: E402

from edge.adaptation import AdaptationParams, Adapter, ModelUpdater  # noqa: E402
from edge.datasets import DatasetParams  # noqa: E402
from edge.online_predictor import OnlinePredictor  # noqa: E402
from peers.runtime.loopback import Router, open_test_session, spawn_peer, stop_peer, wait_present  # noqa: E402
from peers.runtime.model_files import save_model  # noqa: E402
from peers.runtime.training import session_samples, train_recording  # noqa: E402
from sim_sources import generate_subject, save_recording  # noqa: E402


def _stream(model, samples, gains, params, source: str | None):
    """Stream ``samples`` (time order) through the model, adapting with ``source`` (None: static)."""
    predictor = OnlinePredictor(model)
    adapter = updater = None
    if source is not None:
        p = replace(params, source=source)
        adapter, updater = Adapter(p, model.class_ids), ModelUpdater(model, p)
    pred = np.empty(len(samples), np.int64)
    held, labels, costs, updates = -2, [], [], []
    for i in range(len(samples)):
        vi = int(samples.visual_index[i])
        feature = samples.visual_table[vi] if vi >= 0 else None
        if vi != held:
            predictor.set_visual(feature)
            held = vi
        x = samples.emg[i] * gains[i]
        t0 = time.perf_counter()
        pred[i], scores = predictor.predict(x)
        if adapter is not None and adapter.due(float(samples.t[i])):  # the tap + offer, as the peer's worker does
            emg = predictor.emg_only_scores(x[None])[0] if feature is not None else scores
            outcome, label = adapter.offer(float(samples.t[i]), x, feature, emg, predictor.visual_scores)
            if outcome == "accepted":
                labels.append((label, int(samples.grasp[i])))
        costs.append(time.perf_counter() - t0)
        if adapter is not None and adapter.ready():
            out = updater.update(adapter.take())
            updates.append(out)
            if out.accepted:
                predictor = OnlinePredictor(out.model)
                predictor.set_visual(feature)
    res = {"pred": pred, "costs_ms": 1e3 * np.asarray(costs)}
    if adapter is not None:
        lab = np.asarray(labels, np.int64).reshape(-1, 2)
        res.update({"precision": float(np.mean(lab[:, 0] == lab[:, 1])) if len(lab) else float("nan"),
                    "adapter": adapter.snapshot(), "updater": updater.snapshot(),
                    "kept": sum(u.accepted for u in updates), "refused": sum(not u.accepted for u in updates),
                    "update_s": [u.seconds for u in updates]})
    return res


def _live(rec, model_path: Path, opts: list[str], duration: float) -> dict:
    out = {}
    with tempfile.TemporaryDirectory() as tmp:
        save_recording(rec, Path(tmp) / "rec")
        for name, extra in (("none", []), ("confidence", ["--adapt", "confidence", "--adapt-dir",
                                                          str(Path(tmp) / "models"),
                                                          *[a for o in opts for a in ("--adapt-opt", o)]])):
            with Router() as router:
                ep = router.endpoint
                fusion = spawn_peer("fusion", "--model", str(model_path), "--no-vision", "--json", "--quiet",
                                    *extra, endpoint=ep)
                session = open_test_session(ep)
                try:
                    wait_present(session, "fusion", 60)
                    arm = spawn_peer("armband", "--data", str(Path(tmp) / "rec"), "--duration", str(duration),
                                     endpoint=ep)
                    arm.wait(timeout=duration + 60)
                finally:
                    session.close()
                    stop_peer(fusion, timeout=60)
                s = json.loads(fusion.communicate()[0].strip().splitlines()[-1])
                out[name] = {"commands": s["commands"], "t2c_p50_ms": s["tick_to_command_ms_p50"],
                             "t2c_p99_ms": s["tick_to_command_ms_p99"], "cpu_pct": s["cpu_pct"],
                             **({"updates": s["adapt"]["updates"], "refused_by_guard": s["adapt"]["refused_by_guard"],
                                 "accepted_rows": s["adapt"]["accepted"]} if "adapt" in s else {})}
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--tasks", default="0,9,18,27,36", help="task indices (edge.taxonomy.protocol_tasks)")
    ap.add_argument("--repetitions", type=int, default=6)
    ap.add_argument("--train-reps", type=int, default=2)
    ap.add_argument("--drift", type=float, default=0.6, help="largest per-channel gain change at the last repetition")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--opt", action="append", default=[], metavar="KEY=VALUE", help="AdaptationParams field")
    ap.add_argument("--live", action="store_true", help="also measure tick -> command in live peers")
    ap.add_argument("--live-s", type=float, default=60.0, help="armband replay seconds per live run")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    t0 = time.perf_counter()
    tasks = [int(t) for t in args.tasks.split(",")]
    rec = generate_subject("S001", seed=1, subject_seed=7, tasks=tasks, repetitions=args.repetitions)
    train_reps = list(range(1, args.train_reps + 1))
    model = train_recording(rec, "small", repetitions=train_reps)
    t_train = time.perf_counter() - t0
    samples, _, _, _, _ = session_samples(rec, DatasetParams())
    stream = samples.take(np.flatnonzero(samples.repetition > args.train_reps))
    stream = stream.take(np.flatnonzero(np.isin(stream.grasp, model.class_ids)))
    reps = np.unique(stream.repetition)
    rng = np.random.default_rng(args.seed)
    delta = rng.uniform(-args.drift, args.drift, rec.n_channels)
    frac = (np.searchsorted(reps, stream.repetition) + 1) / len(reps)  # 1/K .. 1 over the streamed repetitions
    per_feature = np.repeat(delta, stream.emg.shape[1] // rec.n_channels)  # mDWT: 4 values per channel in a row
    gains = (1.0 + frac[:, None] * per_feature[None]).astype(np.float32)
    opts = dict(o.split("=", 1) for o in args.opt)
    params = AdaptationParams().with_options(opts)
    last = stream.repetition == reps[-1]
    results = {}
    for source in (None, "confidence", "vision"):
        r = _stream(model, stream, gains, params, source)
        acc = 100 * float(np.mean(r["pred"] == stream.grasp))
        acc_last = 100 * float(np.mean(r["pred"][last] == stream.grasp[last]))
        entry = {"accuracy": acc, "accuracy_last_rep": acc_last,
                 "tick_ms_p50": float(np.percentile(r["costs_ms"], 50)),
                 "tick_ms_p99": float(np.percentile(r["costs_ms"], 99))}
        if source is not None:
            entry.update({"precision": 100 * r["precision"], "accepted": r["adapter"]["accepted"],
                          "by_reason": r["adapter"]["by_reason"], "updates_kept": r["kept"],
                          "refused_by_guard": r["updater"]["refused_by_guard"],
                          "update_errors": r["updater"]["update_errors"],
                          "update_s_mean": float(np.mean(r["update_s"])) if r["update_s"] else None,
                          "guard_accuracy_end": r["updater"]["guard"]["accuracy"]})
        results[source or "none"] = entry
    out = {"data": "SYNTHETIC", "subject": "S001", "tasks": tasks, "repetitions": args.repetitions,
           "train_reps": train_reps, "streamed_ticks": len(stream), "drift": args.drift,
           "n_train": model.fallback.dual_coef_.shape[0], "holdout_rows": len(model.holdout),
           "params": {k: getattr(params, k) for k in ("margin", "vision_margin", "step_s", "min_rows",
                                                      "max_rows_per_min", "max_pending", "budget",
                                                      "guard_tolerance")},
           "train_s": t_train, "results": results}
    if args.live:
        with tempfile.TemporaryDirectory() as tmp:
            emg_model = train_recording(rec, "small", vision=False, repetitions=train_reps)
            path = save_model(emg_model, Path(tmp) / "emg.npz")
            out["live"] = _live(rec, path, args.opt, args.live_s)
    out["total_s"] = time.perf_counter() - t0
    if args.json:
        print(json.dumps(out))
        return 0
    print(f"data: SYNTHETIC (S001, tasks {tasks} x {args.repetitions} repetitions; trained on {train_reps}, "
          f"{out['n_train']} rows; {len(stream)} ticks streamed; per-channel gain drift up to +-{args.drift})")
    print(f"{'strategy':<11} {'acc %':>6} {'last rep %':>10} {'precision %':>11} {'rows':>5} {'kept':>4} "
          f"{'refused':>7} {'update s':>8} {'tick p99 ms':>11}")
    for name, e in results.items():
        prec = f"{e['precision']:.1f}" if "precision" in e else "-"
        upd = f"{e['update_s_mean']:.2f}" if e.get("update_s_mean") is not None else "-"
        print(f"{name:<11} {e['accuracy']:6.1f} {e['accuracy_last_rep']:10.1f} {prec:>11} {e.get('accepted', 0):5d} "
              f"{e.get('updates_kept', 0):4d} {e.get('refused_by_guard', 0):7d} {upd:>8} {e['tick_ms_p99']:11.3f}")
    for name, e in results.items():
        if "by_reason" in e:
            print(f"  {name}: rows by rule {e['by_reason']}")
    for name, e in (out.get("live") or {}).items():
        print(f"live {name:<11} commands {e['commands']}, tick->command p50 {e['t2c_p50_ms']:.2f} ms, "
              f"p99 {e['t2c_p99_ms']:.2f} ms, cpu {e['cpu_pct']:.1f} %"
              + (f", updates {e['updates']} (refused {e['refused_by_guard']})" if "updates" in e else ""))
    print(f"total {out['total_s']:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
