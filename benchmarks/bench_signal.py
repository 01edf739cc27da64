"""Speed of the signal front end (issue 3): online tick, offline subject, relabeling.

    python3 benchmarks/bench_signal.py [--json] [--minutes 40] [--ticks 3000]

Figures (targets from the issue):
- online tick: 12 channels, 20 new EMG samples + 1 gaze sample at 2 kHz, everything (filter, RMS/Bollinger,
  volatility, fixation logic, mDWT): median/p90 ms (target <= 0.3 ms median). Reference in the same run: one
  bare ``pywt.wavedec`` of the 200 ms window (the irreducible part of a tick).
- powerline chunk: the online notch filter on one 10 ms chunk (scipy's C kernel called directly) vs the
  public ``scipy.signal.sosfilt`` on the same chunk and state (its per-call argument checks).
- onset rules side by side (issue 29): the onset stage alone (:class:`edge.onsets.OnsetDetector` on one 10 ms
  chunk) and the whole front-end tick with each rule (rest, paper, gated, hodges, tkeo), rounds interleaved so
  that machine load hits every rule alike; ratios to the paper's rule. ``--only-onsets`` runs just this part.
- offline: ``process_recording`` of a ``--minutes`` subject (target 40 min <= 15 s). Reference: a per-window
  pywt mDWT loop over 1 % of the windows, extrapolated.
- relabel: ``relabel`` of the same subject (target <= 30 s). Reference: the exhaustive 10 ms search on 3
  movements, extrapolated.
Wall-clock and CPU (process) times are both printed, with the load average: on a shared machine the
wall-clock figures include waiting for a core.
Data: a deterministic synthetic subject built here (bursts every 8 s, scanning gaze with task fixations),
so the benchmark needs nothing else.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from dataclasses import replace

import numpy as np
import pywt
from scipy import signal

from edge.frontend import FrontEnd, FrontEndParams, process_recording
from edge.mdwt import mdwt
from edge.onset_params import RULES
from edge.onsets import OnsetDetector, OnsetParams
from edge.powerline import PowerlineFilter
from edge.recording import Labels, Recording
from edge.relabel import RelabelParams, relabel, relabel_intervals

FS = 2000.0


def synthetic_subject(minutes: float, n_ch: int = 12, seed: int = 0) -> Recording:
    rng = np.random.default_rng(seed)
    n = int(minutes * 60 * FS)
    t = np.arange(n) / FS
    gain = np.full(n, 1e-5, np.float32)
    grasp = np.zeros(n, np.int16)
    rep = np.zeros(n, np.int16)
    gaze_t = np.arange(int(minutes * 60 * 100)) / 100 + 0.003
    gxy = np.zeros((len(gaze_t), 2), np.float32)
    i = 0
    while i < len(gaze_t):
        k = int(rng.integers(15, 35))
        gxy[i:i + k] = rng.uniform(0.1, 0.9, 2)
        i += k + 3
    gxy += rng.normal(0, 0.002, gxy.shape).astype(np.float32)
    for m, cue in enumerate(np.arange(2.0, minutes * 60 - 8, 8.0)):
        a, b = int((cue + rng.uniform(0.3, 0.6)) * FS), int((cue + 4.5 + rng.uniform(-0.3, 0.5)) * FS)
        gain[a:b] = 1e-5 * rng.uniform(8, 20)
        grasp[int(cue * FS):int((cue + 4.5) * FS)] = 1 + m % 10
        rep[int(cue * FS):int((cue + 4.5) * FS)] = 1 + m % 4
        sel = (gaze_t > cue) & (gaze_t < cue + 1.5)
        gxy[sel] = rng.uniform(0.2, 0.8, 2)
    emg = rng.standard_normal((n, n_ch), dtype=np.float32) * gain[:, None]
    emg += (3e-5 * np.sin(2 * np.pi * 50 * t)).astype(np.float32)[:, None]
    z = np.zeros(n, np.int16)
    labels = Labels(grasp, rep, z, z.astype(np.int8), z.astype(np.int8))
    return Recording("BENCH", emg, t, FS, gaze_t, gxy, np.ones(len(gaze_t), bool), labels=labels)


def bench_tick(rec: Recording, n_ticks: int) -> dict:
    fe = FrontEnd(FS, rec.n_channels)
    warm = 100  # fill the windows first (300 ms RMS, 30 s threshold history not needed for timing)
    times = []
    for k in range(warm + n_ticks):
        a = 20 * k
        t0 = time.perf_counter()
        fe.push_gaze(rec.gaze_t[2 * k:2 * k + 1], rec.gaze_xy[2 * k:2 * k + 1], rec.gaze_valid[2 * k:2 * k + 1])
        fe.push_emg(rec.emg_t[a], rec.emg[a:a + 20])
        if k >= warm:
            times.append(time.perf_counter() - t0)
    window = np.asarray(rec.emg[:400], dtype=np.float64)
    ref = []
    for _ in range(n_ticks):
        t0 = time.perf_counter()
        pywt.wavedec(window, "db7", level=3, axis=0)
        ref.append(time.perf_counter() - t0)
    med, ref_med = float(np.median(times)) * 1e3, float(np.median(ref)) * 1e3
    return {"tick_ms_median": med, "tick_ms_p90": float(np.percentile(times, 90)) * 1e3,
            "tick_target_ms": 0.3, "ref_wavedec_ms_median": ref_med, "tick_over_wavedec": med / ref_med}


def bench_powerline_chunk(rec: Recording, n_ticks: int) -> dict:
    """The online notch filter on one 10 ms chunk (20 samples x 12 channels): :class:`PowerlineFilter`
    (scipy's C kernel called directly) vs the public ``scipy.signal.sosfilt`` on the same chunk and state."""

    filt = PowerlineFilter(FS, rec.n_channels)
    chunks = [np.asarray(rec.emg[20 * k:20 * k + 20], np.float64) for k in range(n_ticks)]
    ours = []
    for c in chunks:
        t0 = time.perf_counter()
        filt.process_checked(c)
        ours.append(time.perf_counter() - t0)
    zi = signal.sosfilt_zi(filt.sos)[:, None, :] * chunks[0][0][None, :, None]
    ref = []
    for c in chunks:
        t0 = time.perf_counter()
        _, zi = signal.sosfilt(filt.sos, c.T, axis=-1, zi=zi)
        ref.append(time.perf_counter() - t0)
    med, ref_med = float(np.median(ours)) * 1e3, float(np.median(ref)) * 1e3
    return {"powerline_chunk_ms_median": med, "ref_sosfilt_chunk_ms_median": ref_med,
            "sosfilt_over_powerline_chunk": ref_med / med}


def bench_onset_rules(rec: Recording, n_ticks: int, rounds: int = 5) -> dict:
    """Median ms per 10 ms chunk of the onset stage and of the whole front-end tick, per rule (interleaved)."""

    chunks = [np.asarray(rec.emg[20 * k:20 * k + 20], np.float64) for k in range(n_ticks + 1)]
    stage: dict[str, list[float]] = {r: [] for r in RULES}
    tick: dict[str, list[float]] = {r: [] for r in RULES}
    per_round = max(n_ticks // rounds, 1)
    for rnd in range(rounds):
        for rule in RULES:
            det = OnsetDetector(FS, rec.n_channels, OnsetParams(rule=rule))
            fe = FrontEnd(FS, rec.n_channels, replace(FrontEndParams(), onsets=OnsetParams(rule=rule)))
            for k in range(rnd * per_round, (rnd + 1) * per_round):
                t0 = time.perf_counter()
                det.push_checked(chunks[k])
                stage[rule].append(time.perf_counter() - t0)
                a = 20 * k
                t0 = time.perf_counter()
                fe.push_gaze(rec.gaze_t[2 * k:2 * k + 1], rec.gaze_xy[2 * k:2 * k + 1],
                             rec.gaze_valid[2 * k:2 * k + 1])
                fe.push_emg(rec.emg_t[a], rec.emg[a:a + 20])
                tick[rule].append(time.perf_counter() - t0)
    out: dict = {}
    base_s, base_t = float(np.median(stage["paper"])), float(np.median(tick["paper"]))
    for rule in RULES:
        ms, mt = float(np.median(stage[rule])), float(np.median(tick[rule]))
        out[f"onset_stage_ms_{rule}"] = ms * 1e3
        out[f"onset_stage_{rule}_over_paper"] = ms / base_s
        out[f"tick_ms_{rule}"] = mt * 1e3
        out[f"tick_{rule}_over_paper"] = mt / base_t
    return out


def bench_offline(rec: Recording) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    out = process_recording(rec)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    n_win = len(out.feature_end)
    sample = out.feature_end[:: max(n_win // 100, 1)][:max(n_win // 100, 1)]
    t1 = time.perf_counter()
    for e in sample:
        mdwt(rec.emg[e - 400:e])
    ref = (time.perf_counter() - t1) / max(len(sample), 1) * n_win
    return {"offline_s": dt, "offline_cpu_s": cpu, "offline_minutes": rec.duration_s / 60,
            "offline_target_s_per_40min": 15.0, "offline_s_per_40min": dt * 40 * 60 / rec.duration_s,
            "offline_cpu_s_per_40min": cpu * 40 * 60 / rec.duration_s, "ticks": len(out.tick_t), "features": n_win,
            "fixations": len(out.fixations), "ref_per_window_mdwt_s": ref, "mdwt_speedup_vs_ref": ref / dt}


def bench_relabel(rec: Recording) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    relabel(rec.emg, FS, rec.labels)
    dt, cpu = time.perf_counter() - t0, time.process_time() - c0
    moves = len(relabel_intervals(rec.emg[: int(30 * FS)], FS, _cut(rec.labels, int(30 * FS))))
    t1 = time.perf_counter()
    n_ref = relabel_intervals(rec.emg[: int(26 * FS)], FS, _cut(rec.labels, int(26 * FS)),
                              RelabelParams(exhaustive=True))
    per_move = (time.perf_counter() - t1) / max(len(n_ref), 1)
    n_moves = int(np.sum(np.diff(np.concatenate([[0], rec.labels.repetition])) != 0) // 2)
    return {"relabel_s": dt, "relabel_cpu_s": cpu, "relabel_s_per_40min": dt * 40 * 60 / rec.duration_s,
            "relabel_cpu_s_per_40min": cpu * 40 * 60 / rec.duration_s, "relabel_target_s": 30.0,
            "movements": n_moves, "ref_exhaustive_s_extrapolated": per_move * n_moves,
            "speedup_vs_exhaustive": per_move * n_moves / dt, "check_moves_30s": moves}


def _cut(labels: Labels, n: int) -> Labels:
    return Labels(labels.grasp[:n], labels.repetition[:n], labels.object[:n], labels.position[:n],
                  labels.dynamic[:n])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--minutes", type=float, default=40.0, help="length of the synthetic subject")
    ap.add_argument("--ticks", type=int, default=3000, help="online ticks to time")
    ap.add_argument("--only-onsets", action="store_true", help="only the onset rules side by side")
    args = ap.parse_args(argv)
    rec = synthetic_subject(min(args.minutes, 2.0) if args.only_onsets else args.minutes)
    res = {"channels": rec.n_channels, "emg_fs": FS, "load_average_1min": os.getloadavg()[0],
           "cpus": os.cpu_count()}
    res.update(bench_onset_rules(rec, args.ticks))
    if args.only_onsets:
        return _print(res, args.json)
    res.update(bench_tick(rec, args.ticks))
    res.update(bench_powerline_chunk(rec, args.ticks))
    res.update(bench_offline(rec))
    res.update(bench_relabel(rec))
    return _print(res, args.json)


def _print(res: dict, as_json: bool) -> int:
    if as_json:
        print(json.dumps(res))
    else:
        for k, v in res.items():
            print(f"{k:32s} {v:.4g}" if isinstance(v, float) else f"{k:32s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
