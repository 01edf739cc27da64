"""Cross-session evaluation (edge.cross_session, ``gazegrasp evaluate --adapt``): on files whose band is rotated
between sessions the static model decays and the recalibrated one recovers, on the same scored windows; the
recalibrated KRLS is the fit on the union; names checked before work; report, PNG and --json (files in the CIIL
ElectrodeShift layout)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edge.cross_session import CrossSessionParams, evaluate_subject_sessions, summarize_sessions
from edge.model_selection import GridSpec
from edge.real_evaluation import LabelledSegment, RealEvalError, RealEvalParams, default_grid
from tests.segment_fixtures import _ciil_metadata, write_csv

FS = 200.0


def _emg(rng, label: int, roll: int, n: int = 200) -> np.ndarray:
    """(n, 8) counts-like EMG: class c < 4 drives channel 2c, class 4 is rest; the band rotated by ``roll``
    electrodes (an odd roll moves every class onto channels no class of the other position uses)."""
    gain = np.full(8, 8.0)
    if label < 4:
        gain[2 * label] = 60.0
    x = rng.normal(size=(n, 8)) * np.roll(gain, roll)
    return np.round(x)


def _params(**kw) -> CrossSessionParams:
    g = default_grid()
    grid = GridSpec(lams=g.lams[::3], gammas=(g.gammas[0][::3],), weights=(1.0,), cues=g.cues[:1])
    return CrossSessionParams(real=RealEvalParams(grid=grid, methods=("gazegrasp", "HTD+LDA")), **kw)


def _segments(rng, roll: int, reps: int, classes=range(5)) -> list[LabelledSegment]:
    return [LabelledSegment(_emg(rng, c, roll), c, str(r), f"R_{r}_C_{c}") for r in range(reps) for c in classes]


def test_recalibration_recovers_a_rotated_band_on_the_same_windows():
    rng = np.random.default_rng(0)
    train = _segments(rng, 0, 3)
    sessions = {"same": _segments(rng, 0, 2), "rotated": _segments(rng, 1, 3)}
    res = evaluate_subject_sessions(train, sessions, FS, _params())
    rot = res["sessions"]["rotated"]
    assert rot["reps_update"] == ["0"] and rot["reps_scored"] == ["1", "2"]
    assert rot["n_update"] * 2 == rot["n_scored"]  # equal-length files: one rep updates, two are scored
    acc = rot["accuracy"]
    assert acc["none"]["gazegrasp"] < 0.6 and acc["recalibrate"]["gazegrasp"] > 0.9
    assert acc["recalibrate"]["HTD+LDA"] > acc["none"]["HTD+LDA"] + 0.3
    assert res["sessions"]["same"]["accuracy"]["none"]["gazegrasp"] > 0.9
    assert res["train"]["cv"]["gazegrasp"] > 0.9 and res["train"]["cv"]["HTD+LDA"] > 0.9
    summary = summarize_sessions({"1": res, "2": res}, _params())
    over = summary["overall"]["recalibrate"]["gazegrasp"]
    assert summary["sessions"] == ["same", "rotated"]
    assert over["gap_mean"] > 0.2 and over["gap_worst"] == pytest.approx(over["gap_mean"])
    assert 0 < over["recovered_fraction"] <= 1.5


def test_unsupervised_uses_confident_pseudo_labels_never_the_files_labels():
    rng = np.random.default_rng(4)
    train = _segments(rng, 0, 3)
    drifted = _segments(rng, 0, 3)
    for seg in drifted:  # a milder gain change of one channel: the static model stays mostly right
        seg.emg[:, 3] *= 1.6
    params = _params(adapt=("none", "recalibrate", "unsupervised"))
    res = evaluate_subject_sessions(train, {"d": drifted}, FS, params)["sessions"]["d"]
    info = res["unsupervised"]["gazegrasp"]
    assert 0 < info["taken"] <= info["of"] == res["n_update"] and info["precision"] > 0.9
    assert res["accuracy"]["unsupervised"]["gazegrasp"] >= res["accuracy"]["none"]["gazegrasp"] - 0.05
    # the update repetition's labels scrambled: unsupervised does not change, recalibrate does
    from dataclasses import replace

    scrambled = [replace(seg, label=(seg.label + 1) % 5) if seg.group == "0" else seg for seg in drifted]
    res2 = evaluate_subject_sessions(train, {"d": scrambled}, FS, params)["sessions"]["d"]
    assert res2["accuracy"]["unsupervised"] == res["accuracy"]["unsupervised"]
    assert res2["accuracy"]["recalibrate"]["gazegrasp"] < res["accuracy"]["recalibrate"]["gazegrasp"]


def test_recalibrated_krls_is_the_fit_on_the_union():
    from edge.krls import KRLSClassifier
    from edge.real_evaluation import feature_table, fit_method
    from edge.recalibration import IncrementalKRLS

    rng = np.random.default_rng(1)
    train, new = _segments(rng, 0, 3), _segments(rng, 1, 1)
    real = _params().real
    t_tab, n_tab = feature_table(train, FS, real, ["mdwt"]), feature_table(new, FS, real, ["mdwt"])
    fit = fit_method(t_tab, real)
    s = np.float32(fit.scales["emg"])
    inc = IncrementalKRLS.from_classifier(fit.emg).partial_fit({"emg": n_tab.features["mdwt"] * s}, n_tab.label)
    union = KRLSClassifier(fit.emg.cues, inc.ridge_, scale_lambda_by_n=False, solver="cholesky").fit(
        {"emg": np.concatenate([t_tab.features["mdwt"], n_tab.features["mdwt"]]) * s},
        np.concatenate([t_tab.label, n_tab.label]))
    x = {"emg": n_tab.features["mdwt"] * s}
    np.testing.assert_allclose(inc.decision_function(x), union.decision_function(x), atol=2e-3)


def test_bad_plans():
    rng = np.random.default_rng(2)
    with pytest.raises(RealEvalError, match="need more than the 2"):
        evaluate_subject_sessions(_segments(rng, 0, 2), {"t": _segments(rng, 0, 2)}, FS, _params(reps=2))
    with pytest.raises(RealEvalError, match="unknown adaptation strategy"):
        _params(adapt=("none", "self-training"))


@pytest.fixture()
def ciil_root(tmp_path):
    """Two subjects in CIIL's ElectrodeShift layout: training (3 reps), trial_1 (same band), trial_2 (rotated)."""
    rng = np.random.default_rng(3)
    for s in (0, 1):
        for folder, reps, roll in (("training", 3, 0), ("trial_1", 2, 0), ("trial_2", 2, 1)):
            names = []
            for r in range(reps):
                for c in range(5):
                    rel = f"ElectrodeShift/subject{s}/{folder}/R_{r}_C_{c}.csv"
                    write_csv(tmp_path / rel, _emg(rng, c, roll), fmt="%d")
                    names.append(rel)
            _ciil_metadata(tmp_path / f"ElectrodeShift/subject{s}/{folder}", names)
    return tmp_path


def test_evaluate_adapt_command(ciil_root, tmp_path, capsys):
    from peers.cli import main

    out = tmp_path / "out"
    base = ["evaluate", "--data", str(ciil_root), "--preset", "ciil-electrode-shift", "--out", str(out),
            "--grid", "small", "--no-progress"]
    assert main([*base, "--adapt", "none,recalibrate", "--test", "trial_1,trial_2", "--train", "training",
                 "--json"]) == 0
    report = json.loads(capsys.readouterr().out)
    assert report["real"] and report["format"] == "gazegrasp-sessions-report"
    assert report["sessions"] == ["trial_1", "trial_2"] and sorted(report["subjects"]) == ["0", "1"]
    for sid in ("0", "1"):
        acc = report["subjects"][sid]["sessions"]["trial_2"]["accuracy"]
        assert acc["recalibrate"]["gazegrasp"] > acc["none"]["gazegrasp"] + 0.3
    assert (out / "sessions.png").stat().st_size > 10_000 and (out / "sessions.json").is_file()
    assert json.loads((out / "sessions.json").read_text())["summary"] == report["summary"]
    # the preset's default sessions (training -> trial_1..4) are checked before work: trial_3 does not exist here
    assert main([*base, "--adapt", "none"]) == 2
    assert "no split 'trial_3', 'trial_4'" in capsys.readouterr().err
    assert main([*base, "--adapt", "none,self-training", "--train", "training", "--test", "trial_1"]) == 2
    assert "unknown adaptation strategy" in capsys.readouterr().err
    assert main([*base, "--adapt", "none", "--subjects", "7", "--train", "training", "--test", "trial_1"]) == 2
    assert "no subject '7'" in capsys.readouterr().err
