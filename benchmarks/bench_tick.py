"""The fusion pipeline's tick path, back to back and paced like live data (what a thread wake-up costs).

    python3 benchmarks/bench_tick.py [--ticks 1500] [--json]

Pushes 10 ms EMG chunks of the bench subject (1926 Hz x 12 channels, the ``gazegrasp bench`` subject and
model, from the demo cache) through :class:`edge.pipeline.FusionPipeline` in live mode (commands first), gaze
pushed before each chunk, and times ``push_emg`` (the tick-to-command compute: filter, mDWT, KRLS, vote) and
its parts:
- ``back_to_back``: chunks one after the other (caches warm);
- ``paced``: a 9 ms sleep before each chunk, as when chunks arrive every 10 ms (the reference the live figure
  should be compared with: on a VM the first touch after an idle period is several times slower).
Prints median / p90 ms per part and the paced / back-to-back ratio.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np


def run(rec, model, ticks: int, sleep_s: float) -> dict[str, dict[str, float]]:
    from edge.frontend import FrontEnd, FrontEndConfig
    from edge.online_predictor import OnlinePredictor
    from edge.pipeline import FusionPipeline, PipelineParams

    front_end = FrontEnd(rec.emg_fs, rec.n_channels, FrontEndConfig())
    predictor = OnlinePredictor(model)
    times: dict[str, list[float]] = {"total": [], "filter": [], "mdwt": [], "predict": []}

    def timed(obj, name: str, key: str) -> None:
        fn = getattr(obj, name)

        def wrapper(*a, **k):
            t = time.perf_counter()
            out = fn(*a, **k)
            times[key].append(time.perf_counter() - t)
            return out

        setattr(obj, name, wrapper)

    timed(front_end.powerline, "process_checked", "filter")
    timed(front_end.mdwt, "push_checked", "mdwt")
    timed(predictor, "predict", "predict")
    pipe = FusionPipeline(front_end, predictor, None, rec.emg_fs, rec.n_channels, PipelineParams(), start=0.0)
    emg, t_emg = np.asarray(rec.emg), rec.emg_t
    chunk = int(round(0.01 * rec.emg_fs))
    g = 0
    for k in range(0, min(ticks * chunk, len(t_emg) - chunk), chunk):
        t_end = float(t_emg[k + chunk - 1])
        g1 = int(np.searchsorted(rec.gaze_t, t_end, "right"))
        if g1 > g:
            pipe.push_gaze(rec.gaze_t[g:g1], rec.gaze_xy[g:g1], rec.gaze_valid[g:g1], t_end + 1e-4)
            g = g1
        if sleep_s > 0:
            time.sleep(sleep_s)
        t = time.perf_counter()
        pipe.push_emg(float(t_emg[k]), emg[k:k + chunk], t_end + 2e-4)
        times["total"].append(time.perf_counter() - t)
    skip = 200  # the first 200 ms: windows filling
    return {key: {"median_ms": float(np.median(v[skip:]) * 1e3), "p90_ms": float(np.percentile(v[skip:], 90) * 1e3)}
            for key, v in times.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, default=1500)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    import torch

    from peers import logs
    from peers.commands.bench import BENCH_TASKS
    from peers.commands.demo import cache_root, prepare_model, prepare_subject
    from peers.model_files import load_model
    from sim_sources import load_recording

    logs.configure()  # the demo's "generating/training..." lines, as under the gazegrasp script
    torch.set_num_threads(1)
    root = cache_root(None)
    root.mkdir(parents=True, exist_ok=True)
    rec_dir = prepare_subject(root, "B001", 0, BENCH_TASKS, emg_fs=1926.0)
    rec = load_recording(rec_dir)
    model = load_model(prepare_model(root, rec_dir, "small", None, True))
    out = {"back_to_back": run(rec, model, args.ticks, 0.0), "paced": run(rec, model, args.ticks, 0.009)}
    out["paced_over_back_to_back"] = out["paced"]["total"]["median_ms"] / out["back_to_back"]["total"]["median_ms"]
    if args.json:
        print(json.dumps(out))
    else:
        for mode in ("back_to_back", "paced"):
            print(mode, {k: round(v["median_ms"], 3) for k, v in out[mode].items()})
        print("paced / back to back", round(out["paced_over_back_to_back"], 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
