"""Gaze channel layouts of LSL / XDF gaze streams -> gazegrasp gaze (normalized, origin top-left, valid).

Pure (arrays in, arrays out); used by the LSL glasses driver and the XDF reader.

- ``gazegrasp``: the LSL bridge's own layout: ``x``, ``y`` (normalized, top-left), ``valid`` (0/1).
- ``pupil-capture``: Pupil Capture's LSL relay (XDF gaze meta-data): ``confidence``, ``norm_pos_x``,
  ``norm_pos_y`` (normalized, origin **bottom-left**: y is flipped); valid where ``confidence >=
  min_confidence`` and the position is finite.
- ``neon``: Pupil Labs' Neon / Invisible relays: ``x``, ``y`` in scene-camera pixels, divided by the scene
  size (Neon 1600x1200); valid where finite.

``detect_layout(labels, units)`` picks one from the channel labels (and units); ``columns`` finds each
needed channel by label, falling back to the layout's documented position when a stream has no labels.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

LAYOUTS = ("gazegrasp", "pupil-capture", "neon")
POSITIONS = {"gazegrasp": {"x": 0, "y": 1, "valid": 2},
             "pupil-capture": {"confidence": 0, "norm_pos_x": 1, "norm_pos_y": 2},
             "neon": {"x": 0, "y": 1}}
NEON_SCENE = (1600, 1200)


def detect_layout(labels: Sequence[str], units: Sequence[str] = ()) -> str:
    """The layout of a stream from its channel labels / units (``neon`` when nothing else fits)."""
    labels = [s.lower() for s in labels]
    if "norm_pos_x" in labels:
        return "pupil-capture"
    if "valid" in labels and "x" in labels:
        return "gazegrasp"
    return "neon"


def columns(layout: str, labels: Sequence[str], n_channels: int) -> dict[str, int]:
    """Channel index of each field the layout needs; ValueError if the stream has too few channels."""
    if layout not in POSITIONS:
        raise ValueError(f"unknown gaze layout {layout!r} (choose from {', '.join(LAYOUTS)})")
    lower = [s.lower() for s in labels]
    cols = {key: (lower.index(key) if key in lower else pos) for key, pos in POSITIONS[layout].items()}
    if max(cols.values()) >= n_channels:
        raise ValueError(f"gaze stream has {n_channels} channels; layout {layout} needs {', '.join(cols)}")
    return cols


def to_gaze(layout: str, data: np.ndarray, cols: dict[str, int], scene_size: tuple[int, int] = NEON_SCENE,
            min_confidence: float = 0.6) -> tuple[np.ndarray, np.ndarray]:
    """(n, C) channel rows -> (xy float32 (n, 2) normalized top-left, valid bool (n,)). Invalid rows keep
    their finite coordinates; non-finite ones become NaN."""
    data = np.asarray(data, np.float64).reshape(len(data), -1)
    if layout == "pupil-capture":
        x, y = data[:, cols["norm_pos_x"]], 1.0 - data[:, cols["norm_pos_y"]]
        conf = data[:, cols["confidence"]]
        ok = np.isfinite(conf) & (conf >= min_confidence)
    elif layout == "gazegrasp":
        x, y = data[:, cols["x"]], data[:, cols["y"]]
        ok = data[:, cols["valid"]] > 0.5
    else:
        w, h = scene_size
        x, y = data[:, cols["x"]] / w, data[:, cols["y"]] / h
        ok = np.ones(len(data), bool)
    xy = np.column_stack([x, y]).astype(np.float32)
    finite = np.isfinite(xy).all(axis=1)
    xy[~finite] = np.nan
    return xy, ok & finite
