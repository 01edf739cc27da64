import json
import subprocess
import sys

import numpy as np
import pytest

from edge.backbones import DEFAULT_BACKBONE
from edge.segmentation import SegmentationParams
from sim_sources import backbone_weights as W
from sim_sources import feature_cache as fc

pytestmark = pytest.mark.skipif("efficientnet-lite0" not in W.available_backbones(),
                                reason="efficientnet-lite0 weights not installed")


def _points(rec, n=3):
    from peers.evaluation.vision import truth_fixations

    tf = truth_fixations(rec)
    return tf["points"][:n], tf["objects"][:n]


def test_features_are_cached_and_keyed_by_parameters(small_recording, tmp_path, monkeypatch):
    pts, _ = _points(small_recording, 2)
    feats = fc.fixation_features(small_recording, pts, "efficientnet-lite0", None, tmp_path, progress=False)
    assert feats.shape == (2, 1280) and feats.dtype == np.float32
    files = list(tmp_path.glob("S001-efficientnet-lite0-*.npz"))
    assert len(files) == 1

    def no_compute(name=None, **kw):
        raise AssertionError("cache miss")

    monkeypatch.setattr(W, "load_backbone", no_compute)
    np.testing.assert_array_equal(fc.fixation_features(small_recording, pts, "efficientnet-lite0", None, tmp_path,
                                                       progress=False), feats)
    monkeypatch.undo()
    # other parameters or other fixations: another key, never a stale hit
    other = fc.fixation_features(small_recording, pts, "efficientnet-lite0", SegmentationParams(region_weight=0.0),
                                 tmp_path, progress=False)
    assert len(list(tmp_path.glob("*.npz"))) == 2 and other.shape == feats.shape
    fc.fixation_features(small_recording, pts[:1], "efficientnet-lite0", None, tmp_path, progress=False)
    assert len(list(tmp_path.glob("*.npz"))) == 3
    # a broken cache file is recomputed
    files[0].write_bytes(b"garbage")
    np.testing.assert_allclose(fc.fixation_features(small_recording, pts, "efficientnet-lite0", None, tmp_path,
                                                    progress=False), feats, rtol=1e-4, atol=1e-5)


def test_pipelined_batches_equal_the_backbone_on_each_batch(small_recording, tmp_path):
    """Patches are cut on worker threads batches ahead: every row still gets its own fixation's feature,
    bit for bit what the backbone gives on the same batches one after the other with ``cnn_threads``
    torch threads; torch's own setting is restored afterwards."""
    import torch

    tf_points, _ = _points(small_recording, 7)
    before = torch.get_num_threads()
    backbone = W.load_backbone("efficientnet-lite0")
    for workers in (1, 3):
        feats = fc.fixation_features(small_recording, tf_points, "efficientnet-lite0", None, tmp_path / str(workers),
                                     progress=False, batch_size=3, patch_workers=workers)
        assert torch.get_num_threads() == before
        torch.set_num_threads(1)
        try:
            expected = np.concatenate([backbone.features(fc.fixation_patches(small_recording, tf_points[i:i + 3]))
                                       for i in range(0, 7, 3)])
        finally:
            torch.set_num_threads(before)
        np.testing.assert_array_equal(feats, expected)
    with pytest.raises(ValueError, match="patch_workers"):
        fc.fixation_features(small_recording, tf_points, "efficientnet-lite0", None, tmp_path, patch_workers=0)


def test_fixation_objects_and_bad_input(small_recording, tmp_path):
    from types import SimpleNamespace

    pts, _ = _points(small_recording, 1)
    objs = [SimpleNamespace(t=pts[0, 0], x=pts[0, 1], y=pts[0, 2])]
    np.testing.assert_array_equal(fc.fixation_points(objs), pts)
    assert fc.fixation_features(small_recording, np.zeros((0, 3)), "efficientnet-lite0", None, tmp_path).shape \
        == (0, 1280)
    with pytest.raises(ValueError, match="NaN"):
        fc.fixation_features(small_recording, np.array([[1.0, np.nan, 0.5]]), "efficientnet-lite0", None, tmp_path)
    with pytest.raises(ValueError, match=r"\(K, 3\)"):
        fc.fixation_points(np.zeros((2, 2)))


def test_features_identify_objects_across_repetitions(small_recording):
    from peers.evaluation.vision import nn_identification, truth_fixations

    tf = truth_fixations(small_recording)
    # 16 fixations spread over the recording (all 4 blocks, 4 repetitions), features straight from the backbone
    pick = np.linspace(0, len(tf["objects"]) - 1, 16).round().astype(int)
    patches = fc.fixation_patches(small_recording, tf["points"][pick])
    feats = W.load_backbone("efficientnet-lite0").features(patches)
    acc, chance = nn_identification(feats, tf["objects"][pick], tf["repetitions"][pick])
    assert acc > chance + 0.3


def test_gaze_error_regeneration_reproduces_the_recording(small_recording_dir):
    from peers.evaluation.vision import regenerate_with_gaze_error
    from sim_sources import load_recording

    rec = load_recording(small_recording_dir)  # saved meta holds the measured gaze rate, not the nominal one
    same = regenerate_with_gaze_error(rec, 1.0)
    np.testing.assert_array_equal(same.gaze_t, rec.gaze_t)
    np.testing.assert_allclose(same.gaze_xy, rec.gaze_xy, equal_nan=True)
    double = regenerate_with_gaze_error(rec, 2.0)
    np.testing.assert_array_equal(double.gaze_t, rec.gaze_t)
    assert not np.allclose(double.gaze_xy, rec.gaze_xy, equal_nan=True)


def _cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "peers.cli", *args], capture_output=True, text=True, timeout=300,
                          cwd=cwd)


def test_vision_eval_json_and_show_fixation(small_recording_dir, tmp_path):
    r = _cli("vision-eval", "--data", str(small_recording_dir), "--max-fixations", "4", "--no-noise", "--json")
    assert r.returncode == 0, r.stderr
    res = json.loads(r.stdout)
    for key in ("backbone", "iou_mean", "iou_crop_mean", "nn_object_accuracy", "segment_ms_median",
                "feature_ms_median"):
        assert key in res
    assert res["backbone"] == DEFAULT_BACKBONE and res["n_fixations"] == 4
    assert 0.0 <= res["iou_crop_mean"] < res["iou_mean"] <= 1.0
    png = tmp_path / "fix.png"
    r = _cli("show-fixation", "--data", str(small_recording_dir), "--out", str(png))
    assert r.returncode == 0, r.stderr
    assert png.stat().st_size > 10_000 and png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "IoU" in r.stdout
    r = _cli("show-fixation", "--data", str(tmp_path / "missing"), "--out", str(png))
    assert r.returncode != 0 and "missing" in r.stderr
