"""Speed of the data layer (issue 2): synthetic subject generation, storage, scene rendering.

    python3 benchmarks/bench_synth.py [--json] [--quick] [--frames 150]

Figures (targets from the issue):
- generation: one full-protocol subject (300 movements, ~43 min, 12 channels) at 2000 Hz and 1926 Hz,
  EMG + gaze + labels + scene description (target < 60 s). Reference in the same run: drawing the same number
  of float32 Gaussian samples (T x 12) with numpy, the floor of any noise-based generator.
- storage: ``save_recording`` of that subject and ``load_recording`` (memory-mapped: should be milliseconds).
- rendering: frames per second at 1920x1080 and 640x360 (targets >= 25 and >= 150 fps), masks (label maps)
  per second, and the one-off canvas build per layout and size. Reference: one bare ``cv2.warpAffine`` of a
  frame-sized image (the irreducible per-frame cost of the warp-a-canvas design).
``--quick``: 2000 Hz only and fewer frames.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path

import cv2
import numpy as np

from sim_sources import generate_subject, load_recording, save_recording


def _generation(fs: float) -> dict:
    t0, c0 = time.perf_counter(), time.process_time()
    rec = generate_subject("S001", seed=0, emg_fs=fs)
    gen_s, gen_cpu = time.perf_counter() - t0, time.process_time() - c0
    t0 = time.perf_counter()
    rng = np.random.default_rng(0)
    rng.standard_normal(rec.emg.shape, dtype=np.float32)
    ref_s = time.perf_counter() - t0
    return {"emg_fs": fs, "duration_s": round(rec.duration_s, 1), "movements": len(rec.movements),
            "samples": int(rec.emg.shape[0]), "channels": int(rec.emg.shape[1]), "generate_s": round(gen_s, 2),
            "generate_cpu_s": round(gen_cpu, 2),
            "realtime_factor": round(rec.duration_s / gen_s, 1), "reference_randn_s": round(ref_s, 3),
            "ratio_to_reference": round(gen_s / ref_s, 1)}, rec


def _storage(rec) -> dict:
    tmp = Path(tempfile.mkdtemp(prefix="bench_synth_"))
    try:
        t0 = time.perf_counter()
        save_recording(rec, tmp / rec.subject)
        save_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        back = load_recording(tmp)
        load_s = time.perf_counter() - t0
        size = sum(p.stat().st_size for p in (tmp / rec.subject).iterdir())
        assert back.emg.shape == rec.emg.shape
        return {"save_s": round(save_s, 2), "load_s": round(load_s, 4), "bytes": size,
                "emg_memory_mapped": isinstance(back.emg, np.memmap)}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


def _rendering(rec, size: tuple[int, int], n_frames: int) -> dict:
    scene = rec.video
    # frames spanning one layout (the cached canvas), starting a little into block 1
    start = int(np.searchsorted(scene.frame_times, scene.desc.layout_starts[1] + 0.5))
    t0 = time.perf_counter()
    scene.frame(start, size)  # builds the canvas of this layout at this size
    canvas_s = time.perf_counter() - t0
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(start, start + n_frames):
        scene.frame(i, size)
    frame_s, frame_cpu = (time.perf_counter() - t0) / n_frames, (time.process_time() - c0) / n_frames
    t0 = time.perf_counter()
    for i in range(start, start + n_frames):
        scene.label_map(i, size)
    mask_s = (time.perf_counter() - t0) / n_frames
    img, _ = scene.canvas(int(scene.desc.layout_index(scene.frame_times[start])), size)
    m = np.array([[1.0, 0.01, 3.0], [-0.01, 1.0, 5.0]])
    t0 = time.perf_counter()
    for _ in range(n_frames):
        cv2.warpAffine(img, m, size, flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    ref_s = (time.perf_counter() - t0) / n_frames
    return {"size": list(size), "fps": round(1.0 / frame_s, 1), "cpu_s_per_frame": round(frame_cpu, 5),
            "mask_fps": round(1.0 / mask_s, 1),
            "canvas_build_s": round(canvas_s, 3), "reference_warp_fps": round(1.0 / ref_s, 1),
            "ratio_to_reference": round(frame_s / ref_s, 2)}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--quick", action="store_true", help="2000 Hz only, fewer frames")
    ap.add_argument("--frames", type=int, default=150, help="frames per rendering measurement")
    args = ap.parse_args(argv)
    n_frames = 40 if args.quick else args.frames
    out: dict = {"generation": [], "rendering": [], "loadavg_1min": round(os.getloadavg()[0], 2),
                 "cpus": os.cpu_count()}
    rec = None
    for fs in (2000.0,) if args.quick else (2000.0, 1926.0):
        g, r = _generation(fs)
        out["generation"].append(g)
        rec = rec or r
        if not args.json:
            print(f"generate full subject @ {fs:.0f} Hz: {g['generate_s']:.1f} s ({g['generate_cpu_s']:.1f} s CPU) "
                  f"for {g['duration_s'] / 60:.1f} min "
                  f"({g['movements']} movements, {g['realtime_factor']}x real time); numpy randn of the same "
                  f"samples {g['reference_randn_s']:.2f} s -> ratio {g['ratio_to_reference']}  [target < 60 s]")
    out["storage"] = _storage(rec)
    if not args.json:
        s = out["storage"]
        print(f"save {s['save_s']:.2f} s ({s['bytes'] / 1e6:.0f} MB), load {s['load_s'] * 1e3:.1f} ms "
              f"(memory-mapped: {s['emg_memory_mapped']})")
    for size, target in (((1920, 1080), 25), ((640, 360), 150)):
        r = _rendering(rec, size, n_frames)
        r["target_fps"] = target
        out["rendering"].append(r)
        if not args.json:
            print(f"render {size[0]}x{size[1]}: {r['fps']:.0f} fps (target >= {target}; "
                  f"{r['cpu_s_per_frame'] * 1e3:.1f} ms CPU/frame), masks {r['mask_fps']:.0f}/s, "
                  f"canvas build {r['canvas_build_s'] * 1e3:.0f} ms; bare warpAffine {r['reference_warp_fps']:.0f} fps "
                  f"-> ratio {r['ratio_to_reference']}")
    if not args.json:
        print(f"load average {out['loadavg_1min']} on {out['cpus']} CPUs (figures are wall-clock unless marked CPU)")
    else:
        print(json.dumps(out))
    return 0


if __name__ == "__main__":
    sys.exit(main())
