"""A segmentation as an observer's message: :class:`edge.wire.SegmentResult` from a
:class:`edge.segmentation.Segmentation` (pure; the fusion peer publishes it best-effort for the dashboard).

The contour (``n_angles`` frame-pixel points, 180 by default) is subsampled to at most ``max_points`` evenly
spaced nodes and normalized by the frame size (x / width, y / height); the box is the CNN patch
(:func:`edge.patches.patch_box`), normalized the same way (it may reach past [0, 1]: the patch is padded there).
"""

from __future__ import annotations

import numpy as np

from edge import wire
from edge.patches import PatchParams, patch_box
from edge.segmentation import Segmentation


def segment_result(fixation_id: int, t: float, frame_t: float, seg: Segmentation, frame_hw: tuple[int, int],
                   max_points: int = 120, patch_params: PatchParams | None = None) -> wire.SegmentResult:
    """``t`` fixation time s (fusion clock), ``frame_t`` the frame's capture time s (glasses clock), ``frame_hw``
    (height, width) px. ``max_points`` in 3..:data:`edge.wire.MAX_CONTOUR`."""
    if not 3 <= max_points <= wire.MAX_CONTOUR:
        raise ValueError(f"max_points must be in 3..{wire.MAX_CONTOUR}, got {max_points}")
    h, w = int(frame_hw[0]), int(frame_hw[1])
    contour = np.asarray(seg.contour, np.float64).reshape(-1, 2)
    if len(contour) > max_points:
        contour = contour[np.linspace(0, len(contour), max_points, endpoint=False).astype(int)]
    norm = (contour / np.array([w, h], np.float64)).astype(np.float32)
    x0, y0, x1, y1 = patch_box(seg, patch_params)
    cost = float(seg.cost) if np.isfinite(seg.cost) else 0.0
    return wire.SegmentResult(int(fixation_id), float(t), float(frame_t), w, h, norm,
                              (x0 / w, y0 / h, x1 / w, y1 / h), cost)
