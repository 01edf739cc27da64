"""The fusion pipeline's tick path, back to back and paced like live data (what a thread wake-up costs).

    python3 benchmarks/bench_tick.py [--ticks 1500] [--json]
    python3 benchmarks/bench_tick.py --chunk-ms 300 [--json]     # chunks of 30 ticks (accelerated replay, bursts)

Pushes 10 ms EMG chunks of the bench subject (1926 Hz x 12 channels, the ``gazegrasp bench`` subject and
model, from the demo cache) through :class:`edge.pipeline.FusionPipeline` in live mode (commands first), gaze
pushed before each chunk (up to one sample past its end), and times ``push_emg`` (the tick-to-command compute:
filter, mDWT, KRLS, vote) and its parts:
- ``back_to_back``: chunks one after the other (caches warm);
- ``paced``: a sleep of the chunk's length less 1 ms before each chunk, as when chunks arrive in real time (the
  reference the live figure should be compared with: on a VM the first touch after an idle period is several
  times slower).
Prints median / p90 ms per part and the paced / back-to-back ratio.

``--chunk-ms N`` pushes N ms chunks instead (gaze up to each chunk's end before it), so every push carries
N / 10 ticks, as a 30x soak's 300 ms chunks or a delayed burst do. Those chunks take the chunk path (mDWT from
the chunk's wavelet pyramid, one batched KRLS prediction); ``per_tick_reference`` times the same chunks with it
off (one mDWT row and one prediction per tick: the path of a live 10 ms chunk), same run, and the ratio is
printed.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from edge.pipeline import FusionPipeline, PipelineParams
from peers.runtime import logs
from peers.runtime.demo_subject import BENCH_TASKS, cache_root, prepare_model, prepare_subject


class _PerTickPredictor:
    """The predictor without ``predict_many``: the pipeline then predicts tick by tick."""

    def __init__(self, inner) -> None:
        self.inner = inner

    def set_visual(self, feature) -> None:
        self.inner.set_visual(feature)

    def predict(self, feature):
        return self.inner.predict(feature)


def run(rec, model, ticks: int, sleep_s: float, chunk_s: float = 0.01, chunk_path: bool = True,
        ) -> dict[str, dict[str, float]]:
    # imported here, not at the top: keeps start-up fast
    from edge import mdwt
    from edge.frontend import FrontEnd, FrontEndParams
    from edge.online_predictor import OnlinePredictor

    front_end = FrontEnd(rec.emg_fs, rec.n_channels, FrontEndParams())
    predictor = OnlinePredictor(model) if chunk_path else _PerTickPredictor(OnlinePredictor(model))
    batch_min = mdwt.BATCH_MIN_WINDOWS
    mdwt.BATCH_MIN_WINDOWS = batch_min if chunk_path else 1 << 30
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
    timed(predictor, "predict_many" if chunk_path and chunk_s > 0.01 else "predict", "predict")
    pipe = FusionPipeline(front_end, predictor, None, rec.emg_fs, rec.n_channels, PipelineParams(), start=0.0)
    emg, t_emg = np.asarray(rec.emg), rec.emg_t
    chunk = int(round(chunk_s * rec.emg_fs))
    skip = max(1, int(round(2.0 / chunk_s)))  # the first 2 s: windows and histories filling
    n_chunks = max(skip + 10, int(round(ticks * 0.01 / chunk_s)))
    g = 0
    for k in range(0, min(n_chunks * chunk, len(t_emg) - chunk), chunk):
        t_end = float(t_emg[k + chunk - 1])
        # gaze up to the chunk's end and one sample past it: the chunk is released by its own push
        g1 = int(np.searchsorted(rec.gaze_t, t_end + 0.01, "right"))
        if g1 > g:
            pipe.push_gaze(rec.gaze_t[g:g1], rec.gaze_xy[g:g1], rec.gaze_valid[g:g1], t_end + 1e-4)
            g = g1
        if sleep_s > 0:
            time.sleep(sleep_s)
        t = time.perf_counter()
        pipe.push_emg(float(t_emg[k]), emg[k:k + chunk], t_end + 2e-4)
        times["total"].append(time.perf_counter() - t)
    mdwt.BATCH_MIN_WINDOWS = batch_min
    return {key: {"median_ms": float(np.median(v[skip:]) * 1e3), "p90_ms": float(np.percentile(v[skip:], 90) * 1e3)}
            for key, v in times.items()}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--ticks", type=int, default=1500, help="10 ms ticks to push (default 1500)")
    ap.add_argument("--chunk-ms", type=float, default=10.0, help="EMG chunk length, ms (default 10: one tick)")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    if args.ticks < 300 or not 10.0 <= args.chunk_ms <= 1000.0:
        ap.error("--ticks must be >= 300 and --chunk-ms in [10, 1000]")
    chunk_s = args.chunk_ms / 1e3
    # imported here, not at the top: keeps start-up fast
    import torch

    from peers.runtime.model_files import load_model
    from sim_sources import load_recording

    logs.configure()  # the demo's "generating/training..." lines, as under the gazegrasp script
    torch.set_num_threads(1)
    root = cache_root(None)
    root.mkdir(parents=True, exist_ok=True)
    rec_dir = prepare_subject(root, "B001", 0, BENCH_TASKS, emg_fs=1926.0)
    rec = load_recording(rec_dir)
    model = load_model(prepare_model(root, rec_dir, "small", None, True))
    pace = max(0.0, chunk_s - 0.001)
    out = {"chunk_ms": args.chunk_ms, "back_to_back": run(rec, model, args.ticks, 0.0, chunk_s),
           "paced": run(rec, model, args.ticks, pace, chunk_s)}
    out["paced_over_back_to_back"] = out["paced"]["total"]["median_ms"] / out["back_to_back"]["total"]["median_ms"]
    modes = ["back_to_back", "paced"]
    if chunk_s > 0.01:
        out["per_tick_reference"] = run(rec, model, args.ticks, 0.0, chunk_s, chunk_path=False)
        out["chunk_path_speedup"] = (out["per_tick_reference"]["total"]["median_ms"]
                                     / out["back_to_back"]["total"]["median_ms"])
        modes.append("per_tick_reference")
    if args.json:
        print(json.dumps(out))
    else:
        for mode in modes:
            print(mode, {k: round(v["median_ms"], 3) for k, v in out[mode].items()})
        print("paced / back to back", round(out["paced_over_back_to_back"], 2))
        if "chunk_path_speedup" in out:
            print("per-tick reference / chunk path (back to back)", round(out["chunk_path_speedup"], 2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
