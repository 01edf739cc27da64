"""``gazegrasp onsets`` on a tiny dataset in a LibEMG-like layout (built in tmp_path): JSON, rates, plot,
argument checks and bad data."""

import json

import numpy as np
import pytest

from peers.cli import main

FS = 200.0
LAYOUT = ["--layout", "S{subject}/{split}/R_{rep}_C_{class}.csv", "--fs", "200", "--rest-class", "2"]


def _write(path, x):
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, x, delimiter=",", fmt="%.6f")


def _file(rng, seconds=3.0, start=None, level=8.0, c=4):
    n = int(seconds * FS)
    gain = np.ones(n)
    if start is not None:
        gain[int(start * FS):] = level
    return rng.standard_normal((n, c)) * gain[:, None] * 2.0 - 1.0  # Myo-like counts with a DC offset


@pytest.fixture
def dataset(tmp_path):
    rng = np.random.default_rng(0)
    root = tmp_path / "ds"
    for s in ("1", "2"):
        for rep in range(2):
            _write(root / f"S{s}" / "train" / f"R_{rep}_C_2.csv", _file(rng))
            _write(root / f"S{s}" / "train" / f"R_{rep}_C_0.csv", _file(rng, start=0.0))
            for split in ("test1", "test2"):
                _write(root / f"S{s}" / split / f"R_{rep}_C_2.csv", _file(rng))
                _write(root / f"S{s}" / split / f"R_{rep}_C_0.csv", _file(rng, start=1.0))  # begins at rest
                _write(root / f"S{s}" / split / f"R_{rep}_C_1.csv", _file(rng, start=0.0))  # begins moving
    return root


def _run(capsys, *argv):
    rc = main(["onsets", *argv])
    out, err = capsys.readouterr()
    return rc, out, err


def test_json_files_rates_and_transitions(dataset, capsys, tmp_path):
    png = tmp_path / "f.png"
    rc, out, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "train", "--splice-rest", "--json",
                        "--plot", str(png), "--file", "S1/test1/R_0_C_0.csv")
    assert rc == 0, err
    res = json.loads(out)
    paths = {f["path"] for f in res["files"]}
    assert "S1/test1/R_0_C_0.csv" in paths and not any("train/R_0_C_2" in p for p in paths)  # calibration rest
    assert "S1/train/R_0_C_0.csv" in paths  # the calibration split's movement files are scored
    by = {f["path"]: f for f in res["files"]}
    # rest files: no onset; the movement that begins at rest: one onset just after 1 s
    assert res["rest"]["files"] == 8 and res["rest"]["onsets"] == 0 and res["rest"]["per_minute"] == 0.0
    on = by["S1/test1/R_0_C_0.csv"]["onsets_s"]
    assert len(on) == 1 and 1.0 < on[0] < 1.15, on
    assert by["S1/test1/R_0_C_0.csv"]["reference_onset_s"] == pytest.approx(1.0, abs=0.05)
    tr = res["transitions"]
    assert tr["scored"] == 8 and tr["detected"] == 8 and tr["median_delay_ms"] < 150
    assert tr["no_reference"] == 12  # files that begin moving (and the calibration split's): no rest before
    sp = res["spliced_transitions"]
    assert sp["scored"] == 20 and sp["detection_rate"] == 1.0
    assert res["subjects"]["1"]["rest_reference"]["rule"] == "rest"
    assert png.stat().st_size > 10000


def test_each_session_calibrates_on_its_own_first_rest_repetitions(dataset, capsys):
    # the armband is put on again for every session: its first rest repetition(s) calibrate that session only
    rc, out, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "each", "--splice-rest", "--json")
    assert rc == 0, err
    res = json.loads(out)
    paths = {f["path"] for f in res["files"]}
    for s in ("1", "2"):
        for split in ("train", "test1", "test2"):
            assert f"S{s}/{split}/R_0_C_2.csv" not in paths and f"S{s}/{split}/R_1_C_2.csv" in paths
    refs = res["subjects"]["1"]["rest_reference"]
    assert isinstance(refs, list) and len(refs) == 3 and all(r["rule"] == "rest" for r in refs)
    assert res["rest"]["files"] == 6 and res["rest"]["onsets"] == 0
    assert res["transitions"]["scored"] == 8 and res["transitions"]["detected"] == 8
    # each:2 leaves no rest file to score; a bad count is a usage error
    rc, out, _ = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "each:2", "--json")
    assert rc == 0 and json.loads(out)["rest"]["files"] == 0
    rc, _, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "each:0")
    assert rc == 2 and "each:N with N >= 1" in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("rule", ["paper", "gated", "hodges", "tkeo"])
def test_every_rule_runs(dataset, capsys, rule):
    rc, out, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "train", "--rule", rule, "--json")
    assert rc == 0, err
    res = json.loads(out)
    assert res["rule"] == rule and res["params"]["rule"] == rule and len(res["files"]) == 28


def test_argument_checks(dataset, capsys):
    rc, _, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "nope")
    assert rc == 2 and "--calibrate nope: no such split" in err and len(err.strip().splitlines()) == 1
    rc, _, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--file", "S1/x.csv", "--plot", "a.png")
    assert rc == 2 and "--file S1/x.csv: no such file" in err
    rc, _, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--plot", "a.png")
    assert rc == 2 and "go together" in err
    rc, _, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--rule", "rest", "--on-ratio", "1.2")
    assert rc == 2 and "off_ratio" in err
    rc, _, err = _run(capsys, "--data", str(dataset / "missing"), *LAYOUT)
    assert rc == 2


def test_calibration_split_without_rest_files(dataset, capsys):
    for f in (dataset / "S1" / "train").glob("R_*_C_2.csv"):
        f.unlink()
    for f in (dataset / "S2" / "train").glob("R_*_C_2.csv"):
        f.unlink()
    rc, _, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "train")
    assert rc == 2 and "has no rest files" in err


def test_dead_channels_are_a_counted_rejection_not_an_onset_storm(dataset, capsys):
    for f in (dataset / "S1" / "train").glob("R_*_C_2.csv"):
        np.savetxt(f, np.zeros((600, 4)), delimiter=",", fmt="%.1f")
    rc, out, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "train", "--json")
    assert rc == 0, err
    res = json.loads(out)
    assert res["rejected"] == {"calibration_refused": 1}
    assert "zero" in res["subjects"]["1"]["error"]
    assert {f["subject"] for f in res["files"]} == {"2"}


def test_short_files_are_counted_and_nan_is_a_data_error(dataset, capsys):
    _write(dataset / "S1" / "test1" / "R_5_C_2.csv", np.ones((10, 4)))
    rc, out, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "train", "--json")
    assert rc == 0, err
    assert json.loads(out)["rejected"] == {"shorter_than_window_or_init": 1}
    bad = np.ones((100, 4))
    bad[5, 2] = np.nan
    _write(dataset / "S1" / "test1" / "R_5_C_2.csv", bad)
    rc, _, err = _run(capsys, "--data", str(dataset), *LAYOUT, "--calibrate", "train")
    assert rc == 1 and "R_5_C_2.csv" in err and len(err.strip().splitlines()) == 1


def test_a_recording_directory(tmp_path, capsys):
    from sim_sources.storage import save_recording
    from tests.test_onsets_rules import _labelled_recording

    d = save_recording(_labelled_recording(), tmp_path / "rec")
    png = tmp_path / "r.png"
    rc, out, err = _run(capsys, "--data", str(d), "--json", "--plot", str(png), "--file", ".")
    assert rc == 0, err
    res = json.loads(out)
    (f,) = res["files"]
    assert f["path"] == "." and len(f["onsets_s"]) >= 3
    assert [round(t) for t in f["onsets_s"][-3:]] == [2, 8, 14]  # the bursts (a ringing onset may come first)
    assert res["transitions"]["scored"] == 3 and res["transitions"]["detected"] == 3
    assert res["rest"]["minutes"] > 0.05 and png.exists()
    rc, _, err = _run(capsys, "--data", str(d), "--calibrate", "x")
    assert rc == 2 and "--calibrate needs a real dataset" in err
