"""The field's standard time-domain EMG features, with LibEMG's (2.0.3) exact definitions and thresholds.

These are the features of the baseline pipelines :mod:`edge.real_evaluation` compares the paper's method with:
- **HTD** (Hudgins et al. 1993): MAV, ZC, SSC, WL;
- **LS4** (Phinyomark et al. 2018): LS, MFL, MSR, WAMP;
- **TDPSD** (Al-Timemy et al. 2016): M0, M2, M4, SPARSI, IRF, WLF.

Definitions, per channel of a window x of N samples, exactly as ``libemg.feature_extractor.FeatureExtractor``
computes them (tested equal to libemg's numbers on a fixture when libemg is importable):
- MAV = mean |x|; WL = sum |diff x|;
- ZC = number of sign changes of ``sign(x)`` by +-2 (no amplitude threshold: a step through an exact 0 does not
  count); SSC = number of i with (x_i - x_{i-1}) (x_i - x_{i+1}) >= 0 (threshold 0.0, ``>=``);
- LS = the second L-moment (L-scale) of x; MFL = log10(WL); MSR = |mean(sqrt(x))| with the complex square root;
  WAMP = number of |diff x| > 2e-3 (LibEMG's default threshold, in the data's own units);
- TDPSD: for ``w`` = x and ``w`` = log(x^2 + eps) (eps = float64 machine epsilon), m0 = sqrt(sum w^2) / (N - 1),
  m2 = sqrt(sum (diff w)^2 / (N - 1)), m4 = sqrt(sum (diff^2 w)^2 / (N - 1)), each raised to 0.1 and divided by 0.1;
  then M0 = log|m0|, M2 = log|m0 - m2|, M4 = log|m0 - m4|, SPARSI = log|sqrt(|(m0 - m2)(m0 - m4)|) / m0|,
  IRF = log|m2 / sqrt(m0 m4)|, WLF = log|sqrt(sum |diff w| / sum |diff^2 w|)| (WLF from the raw differences);
  each feature is ``-2 f_b f_f / (f_f^2 + f_b^2)`` of its two values (b: the signal, f: its log-power).

Layout: a group's vector is feature-major as LibEMG's ``_format_data`` stacks its dictionary:
``[MAV ch0..C-1, ZC ch0..C-1, ...]``, shape (K, F*C) float64 for K windows. Windows are (K, C, N) (LibEMG's
layout); :func:`windows_at` builds them from a (T, C) segment without copying.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

FEATURE_GROUPS: dict[str, tuple[str, ...]] = {
    "HTD": ("MAV", "ZC", "SSC", "WL"),
    "LS4": ("LS", "MFL", "MSR", "WAMP"),
    "TDPSD": ("M0", "M2", "M4", "SPARSI", "IRF", "WLF"),
}
#: LibEMG 2.0.3 defaults
SSC_THRESHOLD = 0.0
WAMP_THRESHOLD = 2e-3


class FeatureError(ValueError):
    """Bad input to the time-domain features (shape, non-finite values, unknown name)."""


def windows_at(x: np.ndarray, ends: np.ndarray, n: int) -> np.ndarray:
    """Windows ``x[e - n:e]`` of a (T, C) segment for each exclusive end ``e`` -> (K, C, n) (a strided view)."""
    a = np.asarray(x)
    if a.ndim != 2:
        raise FeatureError(f"a segment must be (T, C), got shape {a.shape}")
    e = np.asarray(ends, dtype=np.int64).reshape(-1)
    if len(e) and (e.min() < n or e.max() > len(a)):
        raise FeatureError(f"window ends must lie in [{n}, {len(a)}], got [{e.min()}, {e.max()}]")
    view = np.lib.stride_tricks.sliding_window_view(a, n, axis=0)  # (T - n + 1, C, n)
    return view[e - n]


def _moments(w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    n = w.shape[2]
    d1 = np.diff(w, axis=2)
    d2 = np.diff(d1, axis=2)
    m0 = (np.sqrt(np.sum(w**2, axis=2)) / (n - 1)) ** 0.1 / 0.1
    m2 = np.sqrt(np.sum(d1**2, axis=2) / (n - 1)) ** 0.1 / 0.1
    m4 = np.sqrt(np.sum(d2**2, axis=2) / (n - 1)) ** 0.1 / 0.1
    return m0, m2, m4, d1, d2


def _tdpsd_values(w: np.ndarray) -> dict[str, np.ndarray]:
    """The six TDPSD quantities of one signal version (before the -2 f_b f_f / (...) combination)."""
    m0, m2, m4, d1, d2 = _moments(w)
    with np.errstate(divide="ignore", invalid="ignore"):
        return {"M0": np.log(np.abs(m0)), "M2": np.log(np.abs(m0 - m2)), "M4": np.log(np.abs(m0 - m4)),
                "SPARSI": np.log(np.abs(np.sqrt(np.abs((m0 - m2) * (m0 - m4))) / m0)),
                "IRF": np.log(np.abs(m2 / np.sqrt(m0 * m4))),
                "WLF": np.log(np.abs(np.sqrt(np.sum(np.abs(d1), axis=2) / np.sum(np.abs(d2), axis=2))))}


def _tdpsd(names: Sequence[str], w: np.ndarray) -> list[np.ndarray]:
    fb = _tdpsd_values(w)
    ff = _tdpsd_values(np.log(w**2 + np.spacing(1)))
    with np.errstate(divide="ignore", invalid="ignore"):
        return [-2.0 * ff[n] * fb[n] / (ff[n] * ff[n] + fb[n] * fb[n]) for n in names]


def _l_scale(w: np.ndarray) -> np.ndarray:
    """Second L-moment of each window: 2 b1 - b0, b0 = mean, b1 = 1/n sum_i (i - 1)/(n - 1) x_(i) (sorted)."""
    n = w.shape[2]
    s = np.sort(w, axis=2)
    weights = np.arange(n, dtype=np.float64) / (n - 1)
    b1 = np.sum(s * weights, axis=2) / n
    return 2.0 * b1 - np.mean(w, axis=2)


def feature(name: str, windows: np.ndarray) -> np.ndarray:
    """One feature of (K, C, N) windows -> (K, C) float64 (module doc for the definitions)."""
    w = np.asarray(windows, dtype=np.float64)
    if w.ndim != 3 or w.shape[2] < 3:
        raise FeatureError(f"windows must be (K, C, N) with N >= 3, got shape {w.shape}")
    if name == "MAV":
        return np.mean(np.abs(w), axis=2)
    if name == "ZC":
        change = np.diff(np.sign(w), axis=2)
        return (np.sum(change == -2, axis=2) + np.sum(change == 2, axis=2)).astype(np.float64)
    if name == "SSC":
        return np.sum((w[:, :, 1:-1] - w[:, :, :-2]) * (w[:, :, 1:-1] - w[:, :, 2:]) >= SSC_THRESHOLD,
                      axis=2).astype(np.float64)
    if name == "WL":
        return np.sum(np.abs(np.diff(w, axis=2)), axis=2)
    if name == "LS":
        return _l_scale(w)
    if name == "MFL":
        with np.errstate(divide="ignore"):
            return np.log10(np.sum(np.abs(np.diff(w, axis=2)), axis=2))
    if name == "MSR":  # |mean(sqrt(x))| with the complex root: sqrt of a negative sample is i sqrt(|x|)
        return np.hypot(np.mean(np.sqrt(np.maximum(w, 0.0)), axis=2), np.mean(np.sqrt(np.maximum(-w, 0.0)), axis=2))
    if name == "WAMP":
        return np.sum(np.abs(np.diff(w, axis=2)) > WAMP_THRESHOLD, axis=2).astype(np.float64)
    if name in FEATURE_GROUPS["TDPSD"]:
        return _tdpsd([name], w)[0]
    raise FeatureError(f"unknown time-domain feature {name!r}")


def group_features(group: str | Sequence[str], windows: np.ndarray) -> np.ndarray:
    """A group's features ("HTD", "LS4", "TDPSD" or a list of names) of (K, C, N) windows -> (K, F*C) float64,
    feature-major (LibEMG's layout)."""
    names = FEATURE_GROUPS.get(group) if isinstance(group, str) else tuple(group)
    if names is None:
        raise FeatureError(f"unknown feature group {group!r}; expected one of {sorted(FEATURE_GROUPS)}")
    if names == FEATURE_GROUPS["TDPSD"]:  # the moments once for all six
        return np.concatenate(_tdpsd(names, np.asarray(windows, dtype=np.float64)), axis=1)
    return np.concatenate([feature(n, windows) for n in names], axis=1)
