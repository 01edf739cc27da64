"""``gazegrasp vision-eval --data RECORDING``: segmentation IoU and CNN feature quality on a synthetic recording.

The figures and how they are measured: :mod:`peers.evaluation.vision`.
"""

from __future__ import annotations

import argparse
import json
import sys

from edge.patches import BACKGROUNDS, PatchParams
from peers.evaluation.vision import evaluate
from peers.runtime.arguments import add_backbone_argument, add_data_argument, check_subject, data_path
from peers.runtime.errors import RuntimeFailure, UsageError


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_argument(parser, "synthetic recording directory (or a directory of subjects)", positional_alias=True)
    parser.add_argument("--subject", help="subject to pick from a directory of subjects")
    add_backbone_argument(parser)
    parser.add_argument("--background", choices=BACKGROUNDS, default=PatchParams().background,
                        help="patch background handling (default: %(default)s)")
    parser.add_argument("--max-fixations", type=int, default=None, help="evaluate an even subset of fixations")
    parser.add_argument("--crop-frac", type=float, default=0.15, help="baseline crop side / frame width")
    parser.add_argument("--no-features", action="store_true", help="segmentation figures only")
    parser.add_argument("--no-noise", action="store_true", help="skip the 2x/4x gaze-error runs")
    parser.add_argument("--json", action="store_true", help="print one JSON object")


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from edge.backbones import DEFAULT_BACKBONE, BackboneUnavailable
    from sim_sources import load_recording
    from sim_sources.backbone_weights import available_backbones

    path = data_path(args)
    if not args.no_features:  # refuse a backbone whose weights are not installed before segmenting anything
        name = args.backbone or DEFAULT_BACKBONE
        if name not in available_backbones():
            raise UsageError(f"backbone {name} is not installed here (installed: "
                             f"{', '.join(available_backbones()) or 'none'}); pass --no-features for the "
                             "segmentation figures only")
    # a RecordingError (unreadable or non-synthetic recording): one line, exit 1 (peers.cli)
    check_subject(str(path), args.subject)
    rec = load_recording(path, args.subject)
    try:
        res = evaluate(rec, args.backbone, patch_params=PatchParams(background=args.background),
                       crop_frac=args.crop_frac, max_fixations=args.max_fixations,
                       noise_factors=() if args.no_noise else (2.0, 4.0), features=not args.no_features,
                       progress=not args.json or sys.stderr.isatty())
    except BackboneUnavailable as exc:  # installed but failing verification (a changed weights file)
        raise RuntimeFailure(str(exc)) from exc
    if args.json:
        print(json.dumps(res))
        return 0
    print(f"{res['subject']}: {res['n_fixations']} object fixations, {res['n_objects']} objects")
    print(f"  segmentation IoU mean {res['iou_mean']:.3f} (median {res['iou_median']:.3f}); "
          f"fixed crop {res['iou_crop_mean']:.3f}")
    for k in ("2", "4"):
        if f"iou_noise_{k}x" in res:
            print(f"  IoU with {k}x gaze error {res[f'iou_noise_{k}x']:.3f}")
    print("  per object: " + ", ".join(f"{k} {v:.2f}" for k, v in res["iou_per_object"].items()))
    print(f"  segment {res['segment_ms_median']:.1f} ms median ({res['segment_ms_p95']:.1f} p95) per "
          f"{res['frame_size'][0]}x{res['frame_size'][1]} frame")
    if res.get("backbone"):
        print(f"  {res['backbone']} ({res['dim']}-d): NN object accuracy {res['nn_object_accuracy']:.3f} "
              f"(chance {res['nn_chance']:.3f}), {res['feature_ms_median']:.1f} ms per patch")
    return 0
