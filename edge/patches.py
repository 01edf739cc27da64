"""The object patch: the segmented object's bounding box with a margin, cut from the frame (paper III-B).

Choices (the paper only says "crop the object patch"):
- The box is made square around the bbox centre (side = longer bbox side x (1 + 2 x margin)), so resizing
  to the CNN's square input does not distort the object's shape (aspect ratio is an affordance cue).
- Where the square reaches past the frame border it is padded with the ImageNet mean colour
  (:data:`PAD_RGB`), which every backbone's normalization maps to about zero; the object stays centred.
- Background: ``"grey"`` (default) paints everything outside the (slightly dilated) segmentation mask with
  the mean colour, so the feature sees only the segmented object; ``"keep"`` keeps the surrounding pixels as
  context, like a plain crop. ``gazegrasp vision-eval --background`` compares the two: on a held-out
  synthetic subject (19 objects) grey gave 0.925 vs 0.895 nearest-neighbour object accuracy with
  efficientnet-lite0 (vgg16-pool5: 0.90 vs 0.91).

Units: pixels; frames and patches RGB uint8 (H, W, 3).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from edge.segmentation import Segmentation

PAD_RGB = (124, 116, 104)  # ImageNet mean colour, uint8
BACKGROUNDS = ("keep", "grey")


@dataclass(frozen=True)
class PatchParams:
    margin: float = 0.1  # fraction of the longer bbox side added on every side
    background: str = "grey"  # "grey" out pixels outside the mask or "keep" the context
    min_side: int = 16  # minimum patch side, pixels (tiny or degenerate segmentations)
    mask_dilate: int = 3  # pixels of mask dilation kept when background == "grey"

    def __post_init__(self) -> None:
        if self.background not in BACKGROUNDS:
            raise ValueError(f"background must be one of {BACKGROUNDS}, got {self.background!r}")
        if not 0 <= self.margin <= 2 or self.min_side < 1 or self.mask_dilate < 0:
            raise ValueError(f"bad patch params: {self}")


def square_box(bbox: tuple[int, int, int, int], margin: float, min_side: int) -> tuple[int, int, int, int]:
    """Square (x0, y0, x1, y1), end-exclusive, around ``bbox`` grown by ``margin``; may extend past the frame."""
    x0, y0, x1, y1 = bbox
    side = max(x1 - x0, y1 - y0, 1)
    side = max(int(round(side * (1 + 2 * margin))), min_side)
    cx, cy = (x0 + x1) / 2.0, (y0 + y1) / 2.0
    sx0, sy0 = int(round(cx - side / 2.0)), int(round(cy - side / 2.0))
    return sx0, sy0, sx0 + side, sy0 + side


def patch_box(segmentation: Segmentation, params: PatchParams | None = None) -> tuple[int, int, int, int]:
    """The square box (x0, y0, x1, y1) pixels, end-exclusive, that :func:`object_patch` cuts (may pass the frame)."""
    params = params or PatchParams()
    return square_box(segmentation.bbox, params.margin, params.min_side)


def crop_padded(image: np.ndarray, box: tuple[int, int, int, int], fill: tuple[int, ...] | int) -> np.ndarray:
    """``image[y0:y1, x0:x1]`` where the box may extend past the borders; outside pixels are ``fill``."""
    x0, y0, x1, y1 = box
    H, W = image.shape[:2]
    ix0, iy0, ix1, iy1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    inner = image[iy0:max(iy1, iy0), ix0:max(ix1, ix0)]
    top, left = iy0 - y0, ix0 - x0
    bottom, right = (y1 - y0) - top - inner.shape[0], (x1 - x0) - left - inner.shape[1]
    if top == left == bottom == right == 0:
        return inner.copy()
    if inner.size == 0:
        shape = (y1 - y0, x1 - x0) + image.shape[2:]
        out = np.empty(shape, image.dtype)
        out[...] = fill
        return out
    value = list(fill) if isinstance(fill, tuple) else fill
    return cv2.copyMakeBorder(np.ascontiguousarray(inner), top, bottom, left, right, cv2.BORDER_CONSTANT,
                              value=value)


def object_patch(frame_rgb: np.ndarray, segmentation: Segmentation, margin: float | None = None,
                 params: PatchParams | None = None) -> np.ndarray:
    """The square patch (s, s, 3) uint8 around the segmented object (``margin`` overrides ``params.margin``)."""
    params = params or PatchParams()
    if margin is not None:
        params = PatchParams(margin=margin, background=params.background, min_side=params.min_side,
                             mask_dilate=params.mask_dilate)
    if frame_rgb.ndim != 3 or frame_rgb.shape[2] != 3 or frame_rgb.dtype != np.uint8:
        raise ValueError(f"frame must be RGB uint8 (H, W, 3), got {frame_rgb.shape} {frame_rgb.dtype}")
    if segmentation.mask.shape != frame_rgb.shape[:2]:
        raise ValueError(f"mask shape {segmentation.mask.shape} does not match frame {frame_rgb.shape[:2]}")
    box = patch_box(segmentation, params)
    patch = crop_padded(frame_rgb, box, PAD_RGB)
    if params.background == "grey":
        mask = crop_padded(segmentation.mask.astype(np.uint8), box, 0)
        if params.mask_dilate:
            k = 2 * params.mask_dilate + 1
            mask = cv2.dilate(mask, np.ones((k, k), np.uint8))
        patch[mask == 0] = PAD_RGB
    return patch
