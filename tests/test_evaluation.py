"""The protocol on a small synthetic subject, model training, and online prediction = offline prediction.

The visual cue here is a constructed stand-in (one-hot of the truly fixated object), only to exercise the
learning machinery without the vision stack; it is not a CNN feature and no result is reported from it.
"""

import numpy as np
import pytest

from edge.datasets import recording_samples
from edge.evaluation import CLASSIFIERS, TrainParams, evaluate_samples, predict_all, train_model
from edge.model_selection import GridSpec
from edge.online_predictor import OnlinePredictor
from peers.runtime.model_files import load_model, save_model
from sim_sources.synthetic import generate_subject
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)


@pytest.fixture(scope="module")
def subject():
    rec = generate_subject("S009", seed=3, tasks=[0, 10, 22])
    fx = rec.truth.fixations
    times = fx[:, 0] + 0.25  # "detected" 250 ms into each true fixation
    keep = np.r_[True, np.diff(times) > 0]
    feats = np.eye(20, dtype=np.float32)[fx[keep, 2].astype(int)] * 3.0
    samples = recording_samples(rec, relabel=False, fixation_times=times[keep], fixation_features=feats)
    return rec, samples, times[keep], feats


PARAMS = TrainParams(grid=GridSpec(lams=(2.0**-10, 2.0**-6), gammas=((2.0**-12, 2.0**-10), (2.0**-17,)),
                                   weights=(0.0, 0.5, 1.0)))


def test_protocol_report_structure(subject):
    _, samples, _, _ = subject
    seen = []
    rep = evaluate_samples(samples, PARAMS, on_split=lambda r, s: seen.append(r))
    assert seen == [1, 2, 3, 4] and len(rep["splits"]) == 4
    assert set(rep["classifiers"]) == set(CLASSIFIERS)
    acc = {k: v["accuracy"] for k, v in rep["classifiers"].items()}
    rest_share = np.mean(samples.grasp == 0)
    assert acc["Baseline"] == pytest.approx(rest_share, abs=0.03)  # most common training class is rest
    assert acc["EMG"] > acc["Baseline"] + 0.2
    for name, c in rep["classifiers"].items():
        assert set(c["mer"]) == {str(k) for k in PARAMS.ks}, name
        assert len(c["normalized_error"]) == 2 * PARAMS.normalized_error_bins
        assert np.sum(c["confusion"]) == len(samples)  # every test sample once over the 4 splits
    assert rep["chosen"]["EMG"]["w_emg"] == 1.0 and rep["chosen"]["CNN"]["w_cnn"] == 1.0
    w = rep["chosen"]["EMG+CNN"]
    assert w["w_emg"] + w["w_cnn"] == pytest.approx(1.0)
    diff = np.array(rep["confusion_difference"])
    assert diff.shape == (len(rep["classes"]),) * 2 and np.allclose(diff.sum(axis=1), 0, atol=1e-9)
    split = rep["splits"][0]
    assert split["n_train"] * 10 == pytest.approx(3 * split["n_test"], rel=0.15)
    assert split["n_hyper"] * 4 == pytest.approx(split["n_train"], rel=0.05)


def test_train_model_save_load_and_online_equals_offline(subject, tmp_path):
    rec, samples, times, feats = subject
    model = train_model(rec, PARAMS, times, feats, backbone="onehot-test", repetitions=[1, 2, 3], relabel=False,
                        samples=samples)
    assert model.info["repetitions"] == [1, 2, 3] and model.backbone == "onehot-test"
    assert [c.name for c in model.fallback.cues] == ["emg"]
    loaded = load_model(save_model(model, tmp_path / "S009.npz"))
    test = samples.repetitions([4])
    test = test.take(np.arange(0, len(test), 7))
    pred = OnlinePredictor(loaded)
    held = -1
    online = []
    for i in range(len(test)):
        if test.visual_index[i] != held:
            held = test.visual_index[i]
            pred.set_visual(None if held < 0 else test.visual_table[held])
        online.append(pred.predict(test.emg[i])[0])
    # offline twin: the model's classifiers on the same samples (fallback where no feature is held)
    vis = test.has_visual
    offline = loaded.fallback.predict(loaded.scale({"emg": test.emg}))
    if vis.any():
        raw = {"emg": test.emg[vis], "cnn": test.visual_table[test.visual_index[vis]]}
        offline[vis] = loaded.main.predict(loaded.scale(raw))
    agree = np.mean(np.array(online) == offline)
    assert agree > 0.99  # float32 rounding may flip a near-tie


def test_predict_all_without_visual_cue(subject):
    _, samples, _, _ = subject
    emg_only = samples.take(np.arange(len(samples)))
    emg_only.visual_table = np.zeros((0, 0), np.float32)
    emg_only.visual_index = np.full(len(samples), -1)
    from edge.evaluation import fit_classifiers

    tr = emg_only.repetitions([1, 2, 3])
    fit = fit_classifiers(tr.every(10), tr.every(40), PARAMS)
    assert fit.cnn is None and fit.emg_cnn is None and set(fit.choices) == {"EMG"}
    preds = predict_all(fit, emg_only.repetitions([4]))
    assert set(preds) == {"Baseline", "EMG"}
