"""Writes libemg_reference.json: LibEMG 2.0.3's own feature values (and LDA predictions) on a fixture.

Run with a Python where libemg is installed (it pins numpy<2, so a separate environment):
    python tests/data/make_libemg_reference.py
The fixture is rebuilt identically by tests/test_td_features.py (numpy's PCG64 stream is stable across versions).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np


def fixture() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(K, C, N) windows of 3 channels with bursts, exact zeros and a flat stretch; training features/labels."""
    rng = np.random.default_rng(7)
    t = 600
    x = 0.01 * rng.standard_normal((t, 3))
    x[200:400] *= 8.0  # a burst
    x[100:110, 0] = 0.0  # exact zeros (ZC through 0 does not count)
    x[450:470, 1] = 0.02  # a flat stretch (SSC >= 0 counts it)
    x = np.round(x, 6)
    n, step = 200, 50
    ends = np.arange(n, t + 1, step)
    windows = np.stack([x[e - n:e].T for e in ends])
    return x, ends, windows


def main() -> None:
    from libemg.feature_extractor import FeatureExtractor

    _, ends, windows = fixture()
    fe = FeatureExtractor()
    names = ["MAV", "ZC", "SSC", "WL", "LS", "MFL", "MSR", "WAMP", "M0", "M2", "M4", "SPARSI", "IRF", "WLF"]
    feats = fe.extract_features(names, windows)
    out = {"libemg": "2.0.3", "window": 200, "step": 50, "ends": ends.tolist(),
           "features": {k: np.asarray(v, np.float64).tolist() for k, v in feats.items()}}
    path = Path(__file__).with_name("libemg_reference.json")
    path.write_text(json.dumps(out, indent=0) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
