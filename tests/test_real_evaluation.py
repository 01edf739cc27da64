"""Real-data evaluation and training (issue 25): windows stay inside files, the method's offline features equal
the online front end's, the comparison command runs end to end on a fixture in ContractionIntensity's layout,
names are checked before any work, and the trained model drives the fusion peer's front end + predictor."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from edge.frontend import FrontEnd, FrontEndConfig, config_from_json
from edge.mdwt import MdwtParams
from edge.real_evaluation import (
    METHOD,
    LabelledSegment,
    RealEvalError,
    RealEvalParams,
    WindowParams,
    check_raw,
    evaluate_subject,
    feature_table,
    method_features,
    summarize,
    window_ends,
)
from peers.cli import main as cli

FS = 1000.0


def _signal(rng, label: int, n: int, channels: int = 8) -> np.ndarray:
    gains = np.ones(channels) * 0.02
    if label:  # a movement: two channels louder, class-specific
        gains[(2 * label) % channels] = 0.3
        gains[(2 * label + 3) % channels] = 0.15
    return rng.standard_normal((n, channels)) * gains + 0.01 * np.sin(2 * np.pi * 50 * np.arange(n) / FS)[:, None]


def write_ci_fixture(root, subjects=("1", "2"), classes=(1, 2, 3), reps=(1, 2, 3), n=800, seed=0):
    """Files in LibEMG/ContractionIntensity's layout: S{s}/S{s}_{Ramp|20P..80P}_C{c}_R{r}.csv, 8 channels (the
    fixed levels with one repetition each)."""
    rng = np.random.default_rng(seed)
    for s in subjects:
        (root / f"S{s}").mkdir(parents=True, exist_ok=True)
        for split in ("Ramp", *(f"{p}0P" for p in range(2, 9))):
            for c in classes:
                for r in (reps if split == "Ramp" else reps[:1]):
                    x = _signal(rng, c - 1, n + int(rng.integers(0, 60)))
                    np.savetxt(root / f"S{s}" / f"S{s}_{split}_C{c}_R{r}.csv", x, delimiter=",", fmt="%.7f")
    return root


def test_windows_are_libemgs_and_never_cross_files():
    assert window_ends(649, FS).tolist() == [200, 250, 300, 350, 400, 450, 500, 550, 600]
    assert window_ends(199, FS).tolist() == []
    assert WindowParams().lengths(200.0) == (40, 10)
    rng = np.random.default_rng(1)
    segs = [LabelledSegment(_signal(rng, i % 2, n), i % 2, "1", f"f{i}") for i, n in enumerate((649, 199, 420))]
    table = feature_table(segs, FS, RealEvalParams(), ["mdwt", "HTD"])
    # per file its own windows only (9, 0 and 5): no window spans two files
    assert np.bincount(table.file, minlength=3).tolist() == [9, 0, 5]
    assert table.features["mdwt"].shape == (14, 32) and table.features["HTD"].shape == (14, 32)


@pytest.mark.parametrize("fs, mdwt", [(1000.0, MdwtParams()), (200.0, MdwtParams(wavelet="db2", level=2))])
def test_method_features_equal_the_online_front_end(fs, mdwt):
    """The file as one segment through FrontEnd in uneven chunks: its vectors at the windows' ends equal the
    offline twin's (the model's front end settings, rebuilt from JSON as the fusion peer does)."""
    from dataclasses import asdict

    params = RealEvalParams(frontend=replace(FrontEndConfig(), mdwt=mdwt))
    cfg = config_from_json(asdict(params.method_frontend()))
    assert cfg == params.method_frontend()
    rng = np.random.default_rng(2)
    x = _signal(rng, 1, int(1.3 * fs))
    ends = window_ends(len(x), fs, params.windows)
    offline = method_features(x, fs, ends, cfg)
    fe = FrontEnd(fs, x.shape[1], cfg)
    vecs, at = [], []
    i = 0
    while i < len(x):
        k = int(rng.integers(1, 40))
        out = fe.push_emg(i / fs, x[i:i + k])
        vecs.append(out.features)
        at.append(out.feature_end)
        i += k
    vecs, at = np.concatenate(vecs), np.concatenate(at)
    pick = np.searchsorted(at, ends)
    assert np.array_equal(at[pick], ends)
    np.testing.assert_allclose(vecs[pick], offline, rtol=1e-9, atol=1e-12)


def test_envelope_data_is_refused_with_a_reason():
    check_raw("raw")
    with pytest.raises(RealEvalError, match="not raw EMG"):
        check_raw("envelope")


def test_evaluate_subject_and_summary():
    rng = np.random.default_rng(3)
    train = [LabelledSegment(_signal(rng, c, 700), c, str(r), f"tr{c}{r}") for c in range(3) for r in range(3)]
    test = [LabelledSegment(_signal(rng, c, 700), c, "4", f"te{c}") for c in range(3)]
    params = RealEvalParams(methods=(METHOD, "HTD+LDA", "LS4+LDA", "TDPSD+LDA"))
    res = evaluate_subject(train, test, FS, 3, params)
    assert set(res["methods"]) == set(params.methods)
    for m in params.methods:
        assert res["methods"][m]["accuracy"] > 0.9, m  # three well separated classes
        assert np.sum(res["methods"][m]["confusion"]) == res["n_test"]
    assert res["chosen"]["cv_groups"] == 3
    other = json.loads(json.dumps(res))
    other["methods"][METHOD]["accuracy"] -= 0.2
    summary = summarize({"a": res, "b": other}, params)
    assert summary["methods"][METHOD]["worst_subject"] == "b"
    v = summary["versus"]["HTD+LDA"]
    assert v["wins"] + v["ties"] + v["losses"] == 2 and v["losses"] >= 1
    with pytest.raises(RealEvalError, match="absent from the training"):
        evaluate_subject(train[:6], test, FS, 3, params)


def test_evaluate_command_end_to_end(tmp_path, capsys):
    data = write_ci_fixture(tmp_path / "ci")
    out = tmp_path / "out"
    rc = cli(["evaluate", "--data", str(data), "--preset", "contraction-intensity", "--out", str(out),
              "--workers", "1", "--threads", "1", "--grid", "small", "--no-progress", "--json"])
    assert rc == 0
    report = json.loads(capsys.readouterr().out)
    assert report["real"] is True and "REAL" in report["note"]
    assert report["split"] == {"train": {"split": ["Ramp"]},
                               "test": {"split": ["20P", "30P", "40P", "50P", "60P", "70P", "80P"]}}
    assert sorted(report["subjects"]) == ["1", "2"]
    summary = report["summary"]
    assert METHOD in summary["methods"] and "HTD+LDA" in summary["methods"]
    assert summary["methods"][METHOD]["mean"] > 0.9
    assert set(summary["versus"]) >= {"HTD+LDA", "LS4+LDA", "TDPSD+LDA"}
    assert (out / "accuracy.png").stat().st_size > 0 and (out / "confusion.png").stat().st_size > 0
    # a rerun reuses the stored subjects
    assert cli(["evaluate", "--data", str(data), "--preset", "contraction-intensity", "--out", str(out),
                "--workers", "1", "--grid", "small", "--no-progress", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["jobs"]["reused"] == 2


@pytest.mark.parametrize("extra, needle", [
    (["--subjects", "9"], "no subject '9'"),
    (["--train", "Ramp", "--test", "99P"], "no split '99P'"),
    (["--train", "Ramp"], "--test"),
    (["--train-day", "1", "--test-days", "2"], "no day field"),
    (["--methods", "gazegrasp,KNN"], "unknown method"),
])
def test_bad_names_exit_2_in_one_line_before_any_work(tmp_path, capsys, extra, needle):
    data = write_ci_fixture(tmp_path / "ci", subjects=("1",), reps=(1, 2))
    out = tmp_path / "out"
    rc = cli(["evaluate", "--data", str(data), "--preset", "contraction-intensity", "--out", str(out), *extra])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and needle in err[0], err
    assert not (out / "jobs").exists()


def test_test_class_absent_from_training_exits_2(tmp_path, capsys):
    data = write_ci_fixture(tmp_path / "ci", subjects=("1",), reps=(1, 2))
    for f in (data / "S1").glob("S1_Ramp_C3_*.csv"):
        f.unlink()
    rc = cli(["evaluate", "--data", str(data), "--preset", "contraction-intensity", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and len(err) == 1 and "test class(es) 3" in err[0] and "absent from its training" in err[0]


def test_trained_model_drives_the_fusion_front_end(tmp_path, capsys):
    """gazegrasp train on a real-layout subject -> a model file the fusion peer loads: its front end (built from
    the model's feature settings) and predictor give the offline pipeline's predictions on a test file."""
    from edge.model_io import model_card
    from peers.fusion import _front_end
    from peers.model_files import load_model

    data = write_ci_fixture(tmp_path / "ci", subjects=("1",))
    path = tmp_path / "S1.model.npz"
    rc = cli(["train", "--data", str(data), "--preset", "contraction-intensity", "--subject", "1",
              "--grid", "small", "--mains-hz", "60", "--out", str(path), "--json"])
    assert rc == 0
    summary = json.loads(capsys.readouterr().out)
    model = load_model(path)
    assert summary["model_id"] == model.info["model_id"] and model_card(model)["cues"] == ["emg"]
    assert model.feature_settings["emg_fs"] == FS and model.feature_settings["n_channels"] == 8
    assert model.feature_settings["frontend"]["powerline"]["mains_hz"] == 60.0
    assert model.class_names == ["no_motion", "wrist_flexion", "wrist_extension"]
    fe = _front_end(model, FS, 8)
    assert fe.config.powerline.mains_hz == 60.0 and fe.config.mdwt.window_s == 0.2
    x = np.loadtxt(data / "S1" / "S1_20P_C2_R1.csv", delimiter=",")
    out = fe.push_emg(0.0, x)
    ends = window_ends(len(x), FS)
    pick = np.searchsorted(out.feature_end, ends)
    offline = method_features(x, FS, ends, fe.config)
    np.testing.assert_allclose(out.features[pick], offline, rtol=1e-9, atol=1e-12)
    online_pred = model.fallback.predict(model.scale({"emg": out.features[pick]}))
    assert np.array_equal(online_pred, model.fallback.predict(model.scale({"emg": offline})))
    assert np.mean(online_pred == 1) > 0.8  # wrist flexion (class index 1)
