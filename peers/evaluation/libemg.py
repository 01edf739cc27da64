"""``gazegrasp evaluate --baseline libemg``: the baselines computed by LibEMG itself, not by our port of it.

LibEMG 2.0.3 pins numpy < 2, so it is not a dependency of gazegrasp; where it is importable (an environment
built for it), the baseline features come from ``libemg.feature_extractor.FeatureExtractor`` and the classifiers
from ``libemg.emg_predictor.EMGClassifier`` (its LDA and SVM), on exactly the windows of
:func:`edge.real_evaluation.window_ends`; the paper's method is computed as in
:func:`edge.real_evaluation.evaluate_subject`.
"""

from __future__ import annotations

import time

import numpy as np

from edge.metrics import confusion_matrix
from edge.td_features import windows_at
from peers.runtime.errors import UsageError


def check_libemg() -> None:
    """UsageError unless libemg is importable here."""
    try:
        # imported here, not at the top: an optional extra (LibEMG's own environment)
        import libemg  # noqa: F401
    except ImportError as exc:
        raise UsageError(f"--baseline libemg needs libemg importable in this environment ({exc}); it pins "
                         "numpy<2, so install it in an environment of its own (pip install libemg==2.0.3) or use "
                         "--baseline own (LibEMG's definitions, tested equal)") from None


def evaluate_subject_libemg(train_segments, test_segments, fs: float, n_classes: int, params) -> dict:
    """:func:`edge.real_evaluation.evaluate_subject` with every baseline computed by libemg."""
    # imported here, not at the top: keeps start-up fast
    from libemg.emg_predictor import EMGClassifier
    from libemg.feature_extractor import FeatureExtractor

    from edge.real_evaluation import METHOD, evaluate_subject, window_ends

    own = evaluate_subject(train_segments, test_segments, fs, n_classes,
                           params.__class__(**{**params.__dict__, "methods": (METHOD,)})) \
        if METHOD in params.methods else {"methods": {}}
    n, _ = params.windows.lengths(fs)

    def windows(segments):
        ws, ys = [], []
        for seg in segments:
            ends = window_ends(len(seg.emg), fs, params.windows)
            if len(ends):
                ws.append(np.ascontiguousarray(windows_at(np.asarray(seg.emg, np.float64), ends, n)))
                ys.append(np.full(len(ends), seg.label))
        return np.concatenate(ws), np.concatenate(ys)

    w_tr, y_tr = windows(train_segments)
    w_te, y_te = windows(test_segments)
    fe = FeatureExtractor()
    out = {k: v for k, v in own.items() if k != "methods"}
    out["methods"] = dict(own["methods"])
    out["baseline_implementation"] = "libemg"
    for m in params.methods:
        if m == METHOD:
            continue
        t0 = time.perf_counter()
        group, model = m.split("+")
        x_tr = fe.extract_feature_group(group, w_tr, array=True)
        x_te = fe.extract_feature_group(group, w_te, array=True)
        clf = EMGClassifier(model)
        clf.fit(feature_dictionary={"training_features": x_tr, "training_labels": y_tr})
        pred, _ = clf.run(x_te)
        pred = np.unique(y_tr)[pred] if pred.max(initial=0) < len(np.unique(y_tr)) else pred
        out["methods"][m] = {"accuracy": float(np.mean(pred == y_te)),
                             "confusion": confusion_matrix(y_te, pred, np.arange(n_classes)).tolist(),
                             "seconds": time.perf_counter() - t0}
    return out
