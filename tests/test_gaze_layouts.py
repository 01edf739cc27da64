"""edge.gaze_layouts: layout detection from channel labels, channel lookup (by label, else position), conversion."""

import numpy as np
import pytest

from edge import gaze_layouts as gl


def test_detect_layout_from_labels():
    assert gl.detect_layout(["confidence", "norm_pos_x", "norm_pos_y"]) == "pupil-capture"
    assert gl.detect_layout(["x", "y", "valid"]) == "gazegrasp"
    assert gl.detect_layout(["x", "y"]) == "neon" and gl.detect_layout([]) == "neon"


def test_columns_by_label_then_position_and_too_few_channels():
    assert gl.columns("pupil-capture", ["diameter", "norm_pos_y", "norm_pos_x", "confidence"], 4) == {
        "confidence": 3, "norm_pos_x": 2, "norm_pos_y": 1}
    assert gl.columns("neon", [], 2) == {"x": 0, "y": 1}
    with pytest.raises(ValueError, match="has 2 channels"):
        gl.columns("pupil-capture", [], 2)
    with pytest.raises(ValueError, match="unknown gaze layout"):
        gl.columns("tobii", [], 3)


def test_to_gaze_flip_confidence_pixels_and_nan():
    rows = np.array([[0.9, 0.2, 0.3], [0.1, 0.5, 0.5], [0.9, np.nan, 0.5]])
    xy, valid = gl.to_gaze("pupil-capture", rows, gl.columns("pupil-capture", [], 3))
    np.testing.assert_allclose(xy[0], [0.2, 0.7], atol=1e-7)
    assert valid.tolist() == [True, False, False] and np.isnan(xy[2]).all()
    xy, valid = gl.to_gaze("neon", np.array([[800.0, 300.0]]), {"x": 0, "y": 1}, (1600, 1200))
    np.testing.assert_allclose(xy, [[0.5, 0.25]])
    assert valid.tolist() == [True]
    xy, valid = gl.to_gaze("gazegrasp", np.array([[0.1, 0.2, 0.0], [0.3, 0.4, 1.0]]), {"x": 0, "y": 1, "valid": 2})
    assert valid.tolist() == [False, True] and xy.dtype == np.float32
