"""Vision benchmarks: segmentation per 1920x1080 frame, CNN feature time per patch, offline extraction.

    python3 benchmarks/bench_vision.py [--frames 30] [--backbones NAME ...] [--full] [--json]

- Segmentation (:func:`edge.segmentation.segment`) on ``--frames`` synthetic 1920x1080 frames at the
  ground-truth object fixations of a small synthetic subject: median / p95 ms (target <= 50 ms). Reference
  measured in the same run: the 1920 -> 480 area downscale alone (``cv2.resize``), and rendering the frame.
- Per-patch feature time of every available backbone: one patch per forward pass and per patch in batches
  of 8; ratio to the segmentation time.
- Offline extraction (:func:`sim_sources.feature_cache.fixation_features`, render + segment + patch +
  feature, no cache) for the default backbone: measured on the small subject; with ``--full`` also measured
  on a full-protocol synthetic subject (75 tasks x 4 repetitions, several minutes), otherwise extrapolated
  from the per-fixation cost and the full subject's planned length (labelled as an estimate).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time

import cv2
import numpy as np

from edge.patches import object_patch
from edge.recording import frame_index_at
from edge.segmentation import segment
from peers.evaluation.vision import truth_fixations
from sim_sources.feature_cache import fixation_features


def _stats(ms: list[float]) -> dict:
    a = np.asarray(ms)
    return {"median_ms": float(np.median(a)), "p95_ms": float(np.percentile(a, 95)), "n": int(len(a))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=30)
    ap.add_argument("--backbones", nargs="*", default=None, help="default: all available")
    ap.add_argument("--patches", type=int, default=8, help="patches timed per backbone")
    ap.add_argument("--full", action="store_true", help="measure offline extraction on a full synthetic subject")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)

    # imported here, not at the top: keeps start-up fast
    from edge.backbones import DEFAULT_BACKBONE
    from sim_sources import generate_subject
    from sim_sources.backbone_weights import available_backbones, load_backbone
    from sim_sources.synthetic import planned_duration

    tasks = (0, 9, 48, 67)
    rec = generate_subject("S001", seed=1, tasks=tasks, repetitions=4)
    tf = truth_fixations(rec)
    pick = np.linspace(0, len(tf["objects"]) - 1, min(args.frames, len(tf["objects"]))).round().astype(int)
    pts = tf["points"][pick]
    out: dict = {"frame_size": list(rec.video.size), "torch_threads": None}

    render_ms, resize_ms, seg_ms, patches = [], [], [], []
    for t, x, y in pts:
        t0 = time.perf_counter()
        frame = rec.video.frame(frame_index_at(rec.video.frame_times, t))
        t1 = time.perf_counter()
        cv2.resize(frame, (480, 270), interpolation=cv2.INTER_AREA)
        t2 = time.perf_counter()
        seg = segment(frame, np.clip([x, y], 0, 1))
        t3 = time.perf_counter()
        render_ms.append(1e3 * (t1 - t0))
        resize_ms.append(1e3 * (t2 - t1))
        seg_ms.append(1e3 * (t3 - t2))
        patches.append(object_patch(frame, seg))
    out["segment"] = _stats(seg_ms)
    out["reference_downscale"] = _stats(resize_ms)
    out["reference_render_frame"] = _stats(render_ms)
    out["segment_over_downscale"] = out["segment"]["median_ms"] / out["reference_downscale"]["median_ms"]

    # imported here, not at the top: keeps start-up fast
    import torch

    out["torch_threads"] = torch.get_num_threads()
    names = args.backbones if args.backbones is not None else available_backbones()
    out["backbones"] = {}
    for name in names:
        t0 = time.perf_counter()
        bb = load_backbone(name)
        load_s = time.perf_counter() - t0
        sample = patches[: args.patches]
        bb.features(sample[:1])  # warm-up
        one = []
        for p in sample:
            t0 = time.perf_counter()
            bb.features([p])
            one.append(1e3 * (time.perf_counter() - t0))
        t0 = time.perf_counter()
        bb.features(sample)
        batch_ms = 1e3 * (time.perf_counter() - t0) / len(sample)
        out["backbones"][name] = {"dim": bb.dim, "load_s": load_s, "single": _stats(one),
                                  "batched_ms_per_patch": batch_ms,
                                  "over_segment": float(np.median(one)) / out["segment"]["median_ms"]}

    with tempfile.TemporaryDirectory() as cache:
        t0 = time.perf_counter()
        fixation_features(rec, tf["points"], DEFAULT_BACKBONE, None, cache, progress=not args.json)
        small_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        fixation_features(rec, tf["points"], DEFAULT_BACKBONE, None, cache, progress=False)
        hit_s = time.perf_counter() - t0
    per_fix = small_s / len(tf["points"])
    extraction = {"backbone": DEFAULT_BACKBONE, "small_subject": {"tasks": len(tasks), "fixations": len(tf["points"]),
                                                                  "total_s": small_s, "per_fixation_ms": 1e3 * per_fix,
                                                                  "cache_hit_s": hit_s}}
    full_duration = planned_duration(None, 4)
    rate = len(tf["points"]) / rec.duration_s  # object fixations per second of recording
    extraction["full_subject_estimate"] = {"duration_s": full_duration, "fixations": int(rate * full_duration),
                                           "total_s": per_fix * rate * full_duration}
    if args.full:
        t0 = time.perf_counter()
        full = generate_subject("S001", seed=1)
        gen_s = time.perf_counter() - t0
        ftf = truth_fixations(full)
        with tempfile.TemporaryDirectory() as cache:
            t0 = time.perf_counter()
            fixation_features(full, ftf["points"], DEFAULT_BACKBONE, None, cache, progress=not args.json)
            extraction["full_subject"] = {"fixations": len(ftf["points"]), "total_s": time.perf_counter() - t0,
                                          "generate_s": gen_s}
    out["extraction"] = extraction

    if args.json:
        print(json.dumps(out))
        return 0
    s = out["segment"]
    print(f"segmentation {out['frame_size'][0]}x{out['frame_size'][1]}: {s['median_ms']:.1f} ms median, "
          f"{s['p95_ms']:.1f} ms p95 (n={s['n']}); reference downscale {out['reference_downscale']['median_ms']:.1f} "
          f"ms (x{out['segment_over_downscale']:.1f}), render {out['reference_render_frame']['median_ms']:.1f} ms")
    for name, b in out["backbones"].items():
        print(f"{name:20s} {b['dim']:5d}-d: {b['single']['median_ms']:7.1f} ms/patch single, "
              f"{b['batched_ms_per_patch']:7.1f} ms/patch in batches of {args.patches}, "
              f"x{b['over_segment']:.1f} segmentation, load {b['load_s']:.1f} s")
    sm = extraction["small_subject"]
    print(f"offline extraction ({DEFAULT_BACKBONE}): {sm['fixations']} fixations in {sm['total_s']:.1f} s "
          f"({sm['per_fixation_ms']:.0f} ms each), cache hit {sm['cache_hit_s'] * 1e3:.0f} ms")
    est = extraction["full_subject_estimate"]
    print(f"full subject estimate: ~{est['fixations']} object fixations, ~{est['total_s'] / 60:.1f} min")
    if "full_subject" in extraction:
        f = extraction["full_subject"]
        print(f"full subject measured: {f['fixations']} fixations in {f['total_s'] / 60:.1f} min")
    print(f"torch threads: {out['torch_threads']}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
