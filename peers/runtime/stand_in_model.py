"""A stand-in grasp model file: a real, loadable EMG-only model fitted on random features.

For the fault tests and the soak benchmark, which need a model file the fusion peer loads and runs, not accuracy.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from edge.kernels import CueKernel
from edge.krls import KRLSClassifier
from edge.model_io import GraspModel
from edge.taxonomy import GRASPS
from peers.runtime.model_files import save_model


def emg_only_model(path: Path, n_channels: int = 12, seed: int = 0, classes: tuple[int, ...] = (0, 1, 2)) -> Path:
    """A small fitted EMG-only KRLS grasp model for ``n_channels`` (mDWT: 4 features per channel). Its model id
    (a content hash) is in its ``info``.

    Trained on random features: the fault tests need a real model file the fusion peer loads and runs, not
    accuracy."""
    rng = np.random.default_rng(seed)
    dim = 4 * n_channels
    y = np.repeat(np.asarray(classes), 20)
    x = (np.abs(rng.normal(size=(len(y), dim))) + np.searchsorted(classes, y)[:, None]).astype(np.float32)
    main = KRLSClassifier([CueKernel("emg", "chi2", 0.5, 1.0)], lam=2.0**-6).fit({"emg": x}, y)
    fallback = KRLSClassifier([CueKernel("emg", "chi2", 0.5, 1.0)], lam=2.0**-6).fit({"emg": x}, y)
    model = GraspModel(main, fallback, np.asarray(classes), [GRASPS[c] for c in classes], {"emg": dim}, {"emg": 1e3},
                       {"n_channels": n_channels}, None, {})
    return save_model(model, path)
