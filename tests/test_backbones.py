import os
import threading

import cv2
import matplotlib
import numpy as np
import pytest
import torch

from edge import backbones as B
from sim_sources import backbone_weights as W

GRACE_HOPPER = os.path.join(os.path.dirname(matplotlib.__file__), "mpl-data", "sample_data", "grace_hopper.jpg")
# ImageNet classes a pretrained net gives this portrait (Admiral Hopper in uniform): military uniform,
# suit, bow tie, Windsor tie.
UNIFORM_CLASSES = {652, 834, 457, 906}


def _hopper() -> np.ndarray:
    img = cv2.imread(GRACE_HOPPER)
    assert img is not None, GRACE_HOPPER
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def _needs(name):
    if name not in W.available_backbones():
        pytest.skip(f"{name} weights not installed (pip install 'gazegrasp[vision]')")


def _first_layer_smoothness(w: torch.Tensor) -> float:
    """Mean correlation of horizontally/vertically adjacent taps of 3x3 first-layer filters (0 for iid noise)."""
    w = w.detach().float().numpy()
    w = w - w.mean(axis=(2, 3), keepdims=True)
    a = np.concatenate([w[..., :, :-1].ravel(), w[..., :-1, :].ravel()])
    b = np.concatenate([w[..., :, 1:].ravel(), w[..., 1:, :].ravel()])
    return float(np.corrcoef(a, b)[0, 1])


def test_registry_and_errors():
    assert set(B.BACKBONES) == {"vgg16-fc7", "vgg16-pool5", "efficientnet-lite0"}
    assert B.DEFAULT_BACKBONE in B.BACKBONES
    assert B.backbone_dim("vgg16-fc7") == 4096 and B.backbone_dim("vgg16-pool5") == 512
    assert B.backbone_dim("efficientnet-lite0") == 1280
    with pytest.raises(ValueError, match="unknown backbone"):
        W.load_backbone("resnet-50")
    with pytest.raises(TypeError, match="loaded Backbone"):
        B.describe(np.zeros((8, 8, 3), np.uint8), (0.5, 0.5), "efficientnet-lite0")


def test_vgg16_module_has_torchvision_layout():
    with torch.device("meta"):
        net = B.VGG16(with_classifier=True)
    shapes = {k: tuple(v.shape) for k, v in net.state_dict().items()}
    assert len(shapes) == 32  # 13 conv + 3 fc, weight and bias each
    assert shapes["features.0.weight"] == (64, 3, 3, 3) and shapes["features.28.weight"] == (512, 512, 3, 3)
    assert shapes["classifier.0.weight"] == (4096, 25088) and shapes["classifier.3.weight"] == (4096, 4096)
    assert shapes["classifier.6.weight"] == (1000, 4096)
    assert B.vgg16_conv_indices() == [0, 2, 5, 7, 10, 12, 14, 17, 19, 21, 24, 26, 28]


def test_vgg16_fc7_missing_and_wrong_files(tmp_path, monkeypatch):
    monkeypatch.setenv("GAZEGRASP_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch"))
    monkeypatch.setenv("GAZEGRASP_VGG16_WEIGHTS", str(tmp_path / "nowhere.pth"))
    assert "vgg16-fc7" not in W.available_backbones()
    with pytest.raises(B.BackboneUnavailable, match="vgg16-397923af.pth") as info:
        W.build("vgg16-fc7")
    assert "GAZEGRASP_VGG16_WEIGHTS" in str(info.value)
    fake = tmp_path / "vgg16-397923af.pth"
    fake.write_bytes(b"not the weights")
    with pytest.raises(B.BackboneUnavailable, match="sha256"):
        B.build_vgg16_fc7(fake)
    monkeypatch.setenv("GAZEGRASP_VGG16_WEIGHTS", str(fake))  # found through the environment, then refused
    assert "vgg16-fc7" in W.available_backbones()
    with pytest.raises(B.BackboneUnavailable, match="sha256"):
        W.build("vgg16-fc7")


def test_vgg16_pool5_is_oxford_imagenet_and_cached(tmp_path, monkeypatch):
    _needs("vgg16-pool5")
    onnx_path = W.vgg16_onnx_path()
    assert B.sha256_file(onnx_path) == B.VGG16_ONNX_SHA256
    monkeypatch.setenv("GAZEGRASP_CACHE_DIR", str(tmp_path))
    bb = W.build("vgg16-pool5")  # ports the ONNX and writes the cache
    cached = W.ported_vgg16_path()
    assert cached.is_file() and cached.parent == tmp_path
    w = bb.module.features[0].weight
    # published Oxford VGG-16 conv1_1 values (BGR input order, as released for Caffe/Keras)
    assert float(w[0, 0, 0, 0]) == pytest.approx(0.42947057, abs=1e-7)
    assert float(bb.module.features[0].bias[0]) == pytest.approx(0.73429835, abs=1e-7)
    # trained first-layer filters are smooth edge/colour detectors; random init has ~0 tap correlation
    assert _first_layer_smoothness(w) > 0.4
    assert abs(_first_layer_smoothness(torch.nn.Conv2d(3, 64, 3).weight)) < 0.2
    again = W.build("vgg16-pool5")  # from the cache
    for k, v in bb.module.state_dict().items():
        assert torch.equal(v, again.module.state_dict()[k])
    cached.write_bytes(b"corrupt")  # a broken cache is re-ported, not trusted
    third = W.build("vgg16-pool5")
    assert torch.equal(third.module.features[0].weight, w)

    feats = bb.features([_hopper(), np.zeros((30, 50, 3), np.uint8)])
    assert feats.shape == (2, 512) and feats.dtype == np.float32 and np.all(feats >= 0)
    np.testing.assert_allclose(bb.features([_hopper()])[0], feats[0], rtol=1e-4, atol=1e-4)


def test_efficientnet_lite0_classifies_a_real_photo():
    _needs("efficientnet-lite0")
    bb = W.load_backbone("efficientnet-lite0")
    assert B.sha256_file(bb.weights["source"]) == B.LITE0_SHA256
    with torch.inference_mode():
        logits = bb.module(bb.preprocess([_hopper()]))
    top5 = set(logits[0].topk(5).indices.tolist())
    assert int(logits[0].argmax()) in UNIFORM_CLASSES and len(top5 & UNIFORM_CLASSES) >= 2
    # batch-norm statistics were estimated on ImageNet (a fresh module has running_var == 1, mean == 0)
    bn = bb.module._bn0
    assert float(bn.running_var.std()) > 1.0 and float(bn.running_mean.abs().mean()) > 0.05
    feats = bb.features([_hopper()])
    assert feats.shape == (1, 1280) and np.all(np.isfinite(feats))


def test_vgg16_fc7_when_supplied():
    if "vgg16-fc7" not in W.available_backbones():
        pytest.skip("torchvision's vgg16-397923af.pth not supplied (set GAZEGRASP_VGG16_WEIGHTS)")
    bb = W.load_backbone("vgg16-fc7")
    with torch.inference_mode():
        logits = bb.module(bb.preprocess([_hopper()]))
    assert int(logits[0].argmax()) in UNIFORM_CLASSES
    assert bb.features([_hopper()]).shape == (1, 4096)


def test_features_validate_input_and_load_once():
    _needs("efficientnet-lite0")
    bb = W.load_backbone("efficientnet-lite0")
    assert W.load_backbone("efficientnet-lite0") is bb
    assert bb.features([]).shape == (0, 1280)
    with pytest.raises(ValueError, match="uint8"):
        bb.features([np.zeros((20, 20, 3), np.float32)])
    with pytest.raises(ValueError, match="empty"):
        bb.features([np.zeros((0, 20, 3), np.uint8)])


def test_describe_from_worker_threads_matches_main_thread():
    _needs("efficientnet-lite0")
    from tests.test_segmentation import _textured_scene

    frame, masks = _textured_scene(3, W=960, H=540)
    ys, xs = np.nonzero(masks[0])
    gaze = (xs.mean() / 960, ys.mean() / 540)
    want = B.describe(frame, gaze, W.load_backbone("efficientnet-lite0"))
    assert want.shape == (1280,)
    out: list = [None, None]

    def work(i):
        out[i] = B.describe(frame, gaze, W.load_backbone("efficientnet-lite0"))

    threads = [threading.Thread(target=work, args=(i,)) for i in range(2)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    for got in out:
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)


def test_edge_backbones_do_no_io_of_their_own():
    """edge/ takes weights as arguments: no environment variables, caches or package look-ups in it."""
    import inspect

    source = inspect.getsource(B)
    for needle in ("os.environ", "getenv", "expanduser", "torch.save", "mkstemp", "TORCH_HOME", "XDG_CACHE_HOME"):
        assert needle not in source, needle
