"""`gazegrasp train` and `gazegrasp evaluate` on the shared small recording (EMG only: no vision stack)."""

import json

import numpy as np
import pytest

from peers.cli import main
from peers.runtime.model_files import load_model
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)


def test_train_and_evaluate_commands(small_recording_dir, tmp_path, capsys):
    data = small_recording_dir.parent
    model_path = tmp_path / "S001.npz"
    assert main(["train", "--data", str(data), "--subject", "S001", "--out", str(model_path), "--grid", "small",
                 "--no-vision", "--repetitions", "1", "2", "3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    model = load_model(model_path)
    assert summary["subject"] == "S001" and model.info["repetitions"] == [1, 2, 3]
    assert model.class_names[0] == "rest" and model.cue_dims == {"emg": 48}

    out = tmp_path / "eval"
    assert main(["evaluate", "--data", str(data), "--subjects", "S001", "--out", str(out), "--grid", "small",
                 "--no-vision", "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report == json.loads((out / "report.json").read_text())
    assert report["format"] == "gazegrasp-report" and report["synthetic"] is True
    assert "not a reproduction" in report["note"]
    s = report["subjects"]["S001"]
    assert set(s["classifiers"]) == {"Baseline", "EMG"}
    assert s["classifiers"]["EMG"]["accuracy"] > s["classifiers"]["Baseline"]["accuracy"]
    assert set(s["classifiers"]["EMG"]["mer"]) == {"1", "3", "5", "11", "25", "50", "100", "150", "250"}
    assert len(s["splits"]) == 4 and all("lambda" in sp["chosen"]["EMG"] for sp in s["splits"])
    # majority voting smooths: MER at k=25 below MER at k=1
    assert s["classifiers"]["EMG"]["mer"]["25"] < s["classifiers"]["EMG"]["mer"]["1"]
    for name in report["figures"]:
        data = (out / name).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert {"accuracy.png", "normalized_error.png", "mer_delay.png"} <= set(report["figures"])
    assert np.isfinite(report["peak_rss_mb"])


@pytest.mark.slow
def test_train_recording_with_the_vision_stack(small_recording, tmp_path):
    """The real chain: front-end fixations -> segmented patches -> CNN features -> multi-cue model."""
    from edge.online_predictor import OnlinePredictor
    from peers.runtime.training import train_recording

    model = train_recording(small_recording, grid="small", vision=True, cache_dir=tmp_path, repetitions=[1, 2, 3])
    assert model.backbone and model.info["n_fixations"] > 10
    assert [c.name for c in model.fallback.cues] == ["emg"]
    pred = OnlinePredictor(model)
    x = model.fallback.X_fit_["emg"][0] / model.cue_scales["emg"]
    if model.visual_cues:
        v = model.main.X_fit_["cnn"][0] / model.cue_scales["cnn"]
        pred.set_visual(v)
        assert pred.visual_active
    cls, scores = pred.predict(x)
    assert cls in model.class_ids and scores.shape == (len(model.class_ids),)
