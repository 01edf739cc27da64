"""The baselines' time-domain features equal LibEMG 2.0.3's own numbers (stored reference, and live when libemg
is importable), and the own LDA equals scikit-learn's (when installed)."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from edge.td_features import FEATURE_GROUPS, FeatureError, feature, group_features, windows_at

DATA = Path(__file__).parent / "data"


def _fixture():
    spec = importlib.util.spec_from_file_location("make_libemg_reference", DATA / "make_libemg_reference.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.fixture()


def test_windows_at_are_libemg_windows():
    x, ends, windows = _fixture()
    np.testing.assert_array_equal(windows_at(x, ends, 200), windows)
    with pytest.raises(FeatureError):
        windows_at(x, np.array([100]), 200)


@pytest.mark.parametrize("name", [n for names in FEATURE_GROUPS.values() for n in names])
def test_features_equal_libemg_reference(name):
    ref = json.loads((DATA / "libemg_reference.json").read_text())
    _, ends, windows = _fixture()
    assert ends.tolist() == ref["ends"]
    np.testing.assert_allclose(feature(name, windows), np.array(ref["features"][name]), rtol=1e-10, atol=1e-12)


def test_group_layout_is_feature_major():
    _, _, windows = _fixture()
    htd = group_features("HTD", windows)
    assert htd.shape == (len(windows), 4 * 3)
    np.testing.assert_array_equal(htd[:, 3:6], feature("ZC", windows))
    with pytest.raises(FeatureError):
        group_features("NOPE", windows)


def test_features_equal_libemg_live():
    pytest.importorskip("libemg")
    from libemg.feature_extractor import FeatureExtractor

    _, _, windows = _fixture()
    fe = FeatureExtractor()
    for group in FEATURE_GROUPS:
        theirs = fe.extract_feature_group(group, windows, array=True)
        np.testing.assert_allclose(group_features(group, windows), theirs, rtol=1e-10, atol=1e-12, err_msg=group)


def test_lda_equals_scikit_learn():
    sk = pytest.importorskip("sklearn.discriminant_analysis")
    from edge.lda import LDAClassifier

    rng = np.random.default_rng(4)
    y = rng.integers(0, 4, 300)
    x = rng.standard_normal((300, 12)) * rng.uniform(1e-4, 1.0, 12) + y[:, None] * rng.uniform(0, 0.5, 12)
    x[:, 5] = x[:, 4] * 2.0  # a rank-deficient pair: the SVD solver drops it alike
    ours = LDAClassifier().fit(x, y)
    theirs = sk.LinearDiscriminantAnalysis().fit(x, y)
    xt = rng.standard_normal((200, 12)) + rng.integers(0, 4, 200)[:, None] * 0.3
    # the predictions (what the baseline uses); scikit-learn 1.9's decision values are on another scale
    np.testing.assert_array_equal(ours.predict(xt), theirs.predict(xt))
    np.testing.assert_array_equal(ours.predict(x), theirs.predict(x))
