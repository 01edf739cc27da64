"""``gazegrasp show-fixation --data RECORDING --time T --out PNG``: frame, gaze, segmentation contour and patch.

For a person to check the segmentation by eye. The gaze is the mean of the valid samples within
``--window`` seconds around ``T`` (or ``--gaze X Y``, normalized); the frame is the latest one at or before
``T``. Without ``--time`` the first ground-truth fixation on an object is shown. When the recording has
ground truth, the fixated object's true mask is outlined too and the IoU is printed in the title.
"""

from __future__ import annotations

import argparse

import numpy as np

from edge.patches import BACKGROUNDS, PatchParams, object_patch
from edge.recording import Recording, RecordingError, frame_index_at
from edge.segmentation import SegmentationParams, iou, segment
from peers.runtime.arguments import add_data_argument, check_subject, data_path
from peers.runtime.errors import UsageError


def gaze_near(rec: Recording, t: float, window_s: float) -> np.ndarray:
    """Mean valid gaze (2,) normalized within ``window_s`` / 2 of ``t``."""
    a, b = np.searchsorted(rec.gaze_t, [t - window_s / 2, t + window_s / 2])
    sel = rec.gaze_valid[a:b]
    if not sel.any():
        raise RecordingError(f"{rec.subject}: no valid gaze within {window_s} s of t = {t:.3f} s")
    return np.clip(rec.gaze_xy[a:b][sel].astype(np.float64).mean(axis=0), 0.0, 1.0)


def fixated_object(rec: Recording, t: float) -> int:
    """Ground-truth object fixated at ``t`` (0 if none or no truth)."""
    if rec.truth is None:
        return 0
    for s, e, o in np.asarray(rec.truth.fixations):
        if s <= t <= e:
            return int(o)
    return 0


def render(rec: Recording, t: float, out: str, gaze: np.ndarray | None = None, window_s: float = 0.2,
           seg_params: SegmentationParams | None = None, patch_params: PatchParams | None = None) -> dict:
    """Draw the figure to ``out`` (PNG); returns what was drawn (gaze, bbox, IoU or None)."""
    # imported here, not at the top: keeps start-up fast
    from peers.evaluation.figures import mark_synthetic, pyplot
    from sim_sources import is_synthetic

    plt = pyplot()
    if rec.video is None:
        raise RecordingError(f"{rec.subject}: recording has no scene video")
    fi = frame_index_at(rec.video.frame_times, t)
    frame = rec.video.frame(fi)
    g = gaze_near(rec, t, window_s) if gaze is None else np.clip(np.asarray(gaze, float), 0.0, 1.0)
    seg = segment(frame, g, seg_params)
    patch = object_patch(frame, seg, params=patch_params)
    H, W = frame.shape[:2]
    obj = fixated_object(rec, t)
    true_mask = rec.truth.masks(fi, obj, None) if obj and rec.truth is not None and rec.truth.masks else None
    score = iou(seg.mask, true_mask) if true_mask is not None else None

    fig, (ax0, ax1) = plt.subplots(1, 2, figsize=(14, 5.2), gridspec_kw={"width_ratios": [3, 1]})
    ax0.imshow(frame)
    c = np.vstack([seg.contour, seg.contour[:1]])
    ax0.plot(c[:, 0], c[:, 1], "-", color="red", lw=1.5, label="segmentation")
    x0, y0, x1, y1 = seg.bbox
    ax0.plot([x0, x1, x1, x0, x0], [y0, y0, y1, y1, y0], "--", color="yellow", lw=1, label="bbox")
    if true_mask is not None:
        ax0.contour(true_mask.astype(float), levels=[0.5], colors=["cyan"], linewidths=1)
        ax0.plot([], [], "-", color="cyan", lw=1, label="true object mask")  # contour() makes no legend entry
    ax0.plot([g[0] * W], [g[1] * H], "o", ms=8, mfc="lime", mec="black", label="gaze")
    # imported here, not at the top: keeps start-up fast
    from edge.taxonomy import OBJECTS

    title = f"{rec.subject}  t = {t:.3f} s  frame {fi}"
    if score is not None:
        title += f"  object {OBJECTS[obj]}  IoU {score:.2f}"
    ax0.set_title(title, fontsize=10)
    ax0.legend(loc="lower left", fontsize=8)
    ax0.axis("off")
    ax1.imshow(patch)
    ax1.set_title(f"object patch {patch.shape[1]}x{patch.shape[0]}", fontsize=10)
    ax1.axis("off")
    fig.tight_layout()
    mark_synthetic(fig, is_synthetic(rec.meta))
    fig.savefig(out, dpi=100)
    plt.close(fig)
    return {"t": t, "frame": fi, "gaze": g.tolist(), "bbox": list(seg.bbox), "iou": score, "object": obj}


def add_arguments(parser: argparse.ArgumentParser) -> None:
    add_data_argument(parser, "recording directory (or a directory of subjects)", positional_alias=True)
    parser.add_argument("--subject", help="subject to pick from a directory of subjects")
    parser.add_argument("--time", type=float, help="time in seconds (default: first true object fixation)")
    parser.add_argument("--gaze", type=float, nargs=2, metavar=("X", "Y"), help="normalized gaze point")
    parser.add_argument("--window", type=float, default=0.2, help="gaze averaging window, seconds")
    parser.add_argument("--background", choices=BACKGROUNDS, default=PatchParams().background,
                        help="patch background handling (default: %(default)s)")
    parser.add_argument("--out", required=True, help="output PNG path")


def main(args: argparse.Namespace) -> int:
    # imported here, not at the top: keeps start-up fast
    from sim_sources import load_recording

    # a RecordingError (unreadable recording, no video, no gaze at T): one line, exit 1 (peers.cli)
    check_subject(str(data_path(args)), args.subject)
    rec = load_recording(data_path(args), args.subject)
    t = args.time
    if t is None:
        if rec.truth is None:
            raise UsageError(f"{rec.subject}: no ground truth to pick a fixation from: pass --time")
        fx = [row for row in np.asarray(rec.truth.fixations) if row[2] > 0]
        if not fx:
            raise UsageError(f"{rec.subject}: no true object fixation to show: pass --time")
        t = float(0.5 * (fx[0][0] + fx[0][1]))
    info = render(rec, t, args.out, args.gaze, args.window, patch_params=PatchParams(background=args.background))
    msg = f"wrote {args.out}: t = {info['t']:.3f} s, frame {info['frame']}, bbox {info['bbox']}"
    if info["iou"] is not None:
        msg += f", IoU {info['iou']:.3f}"
    print(msg)
    return 0
