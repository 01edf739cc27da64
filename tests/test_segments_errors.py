"""Bad input to the real-dataset reader, through the console script: each one line on stderr naming the file or
field, exit 2 (usage) or 1 (data), nothing half-written in --out; and the import/inspect commands' happy path."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from peers.cli import main
from tests import segment_fixtures as fx

CI = ["--preset", "contraction-intensity", "--exclude", "*_MVC_*"]


def _run(capsys, *argv: str) -> tuple[int, str, str]:
    rc = main(list(argv))
    out, err = capsys.readouterr()
    return rc, out, err


def _one_line(err: str) -> str:
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err  # one line, never a traceback
    assert "Traceback" not in err
    return lines[0]


def _import_fails(capsys, tmp_path: Path, src: Path, *layout: str, rc: int) -> str:
    out = tmp_path / "out"
    code, _, err = _run(capsys, "import", str(src), "--out", str(out), *layout)
    assert code == rc, err
    assert not out.exists()  # nothing half-written
    assert [p.name for p in out.parent.iterdir() if p.name.startswith(".out.")] == []  # no temporary left
    return _one_line(err)


@pytest.fixture
def ci(tmp_path) -> Path:
    src = tmp_path / "src"
    fx.contraction_intensity(src, subjects=(1, 2), splits=("Ramp",), classes=2, reps=2)
    return src


def test_import_then_inspect_round_trip(capsys, tmp_path, ci):
    rc, out, err = _run(capsys, "import", str(ci), "--out", str(tmp_path / "imp"), *CI, "--json")
    assert rc == 0, err
    made = json.loads(out)
    assert made["segments"] == 8 and made["subjects"] == ["1", "2"] and made["channels"] == 8
    rc, out, err = _run(capsys, "inspect", "--data", str(tmp_path / "imp"), "--json")
    assert rc == 0, err
    a = json.loads(out)
    rc, out, _ = _run(capsys, "inspect", "--data", str(ci), *CI, "--json")
    b = json.loads(out)
    for key in ("segments", "subjects", "classes", "fs", "channels", "duration_s", "segment_s", "rms", "rms_rest",
                "rms_move", "reps_per_cell", "flags", "kind"):
        assert a[key] == b[key], key
    assert b["excluded"] == 2 * 2 * 2 and b["classes"]["2"] == {"name": "wrist_flexion", "segments": 4,
                                                                "reps": ["1", "2"]}
    assert b["subjects"]["1"]["sessions"] == ["Ramp"] and b["flags"] == []
    assert a["imported"] is True and b["imported"] is False and a["pattern"] == b["pattern"]
    rc, out, _ = _run(capsys, "inspect", "--data", str(ci), *CI)
    assert rc == 0 and "wrist_flexion" in out and "no dead or noisy channel" in out and "1000 Hz" in out
    rc, out, _ = _run(capsys, "inspect", "--data", str(ci), *CI, "--subject", "2", "--json")
    two = json.loads(out)
    assert rc == 0 and list(two["subjects"]) == ["2"] and two["segments"] == 4
    rc, _, err = _run(capsys, "inspect", "--data", str(ci), *CI, "--subject", "3")
    assert rc == 2 and "--subject 3" in _one_line(err)


def test_inspect_flags_a_dead_and_a_noisy_channel(capsys, tmp_path):
    rng = np.random.default_rng(0)
    for r in (1, 2):
        x = rng.normal(0, 1.0, (200, 6))
        x[:, 2] = 0.0
        x[:, 4] *= 40
        fx.write_csv(tmp_path / f"s1_c1_r{r}.csv", x)
    rc, out, err = _run(capsys, "inspect", "--data", str(tmp_path), "--layout", "s{subject}_c{class}_r{rep}.csv",
                        "--fs", "1000", "--json")
    assert rc == 0, err
    flags = json.loads(out)["flags"]
    assert [(f["channel"], f["kind"]) for f in flags] == [(2, "dead"), (4, "noisy")]


def test_pattern_matching_nothing(capsys, tmp_path, ci):
    line = _import_fails(capsys, tmp_path, ci, "--layout", "S{subject}/X_{split}_C{class}_R{rep}.csv", "--fs",
                         "1000", rc=2)
    assert "matches no file" in line and "X_{split}" in line


def test_field_missing_from_a_file_name(capsys, tmp_path, ci):
    fx.write_csv(ci / "S1/S1_Ramp_C1.csv", np.zeros((5, 8)))
    line = _import_fails(capsys, tmp_path, ci, *CI, rc=1)
    assert "S1_Ramp_C1.csv" in line and "{rep}" in line


def test_two_files_claiming_the_same_segment(capsys, tmp_path, ci):
    fx.write_csv(ci / "S1/S1_Ramp2_C1_R1.csv", np.zeros((5, 8)))
    line = _import_fails(capsys, tmp_path, ci, "--layout", "S{subject}/S{subject}_*_C{class}_R{rep}.csv", "--fs",
                         "1000", "--exclude", "*_MVC_*", rc=1)
    assert "S1_Ramp2_C1_R1.csv" in line and "S1/S1_Ramp_C1_R1.csv" in line and "claims the same segment" in line


def test_mixed_channel_counts(capsys, tmp_path, ci):
    fx.write_csv(ci / "S2/S2_Ramp_C2_R2.csv", np.zeros((5, 7)))
    line = _import_fails(capsys, tmp_path, ci, *CI, rc=1)
    assert "S2_Ramp_C2_R2.csv" in line and "7 channels" in line and "8" in line
    rc, _, err = _run(capsys, "inspect", "--data", str(ci), *CI)
    assert rc == 1 and "S2_Ramp_C2_R2.csv" in _one_line(err)


def test_transposed_arrays_are_refused_with_a_hint(capsys, tmp_path):
    (tmp_path / "src").mkdir()
    np.save(tmp_path / "src/s1_c1_r1.npy", np.ones((20, 4)))
    np.save(tmp_path / "src/s1_c1_r2.npy", np.ones((4, 20)))
    line = _import_fails(capsys, tmp_path, tmp_path / "src", "--layout", "s{subject}_c{class}_r{rep}.npy", "--fs",
                         "1000", rc=1)
    assert "s1_c1_r2.npy: 20 channels, the dataset has 4" in line and "transposed" in line


def test_mixed_rates(capsys, tmp_path):
    (tmp_path / "src").mkdir()
    for r, fs in ((1, 1000.0), (2, 2000.0)):
        scipy.io.savemat(tmp_path / f"src/s1_c1_r{r}.mat", {"emg": np.ones((10, 4)), "fs": fs})
    line = _import_fails(capsys, tmp_path, tmp_path / "src", "--layout", "s{subject}_c{class}_r{rep}.mat", "--fs",
                         "1000", "--variable", "emg", "--fs-variable", "fs", rc=1)
    assert "s1_c1_r2.mat" in line and "2000" in line and "mixed rates" in line


def test_corrupted_csv_line(capsys, tmp_path, ci):
    path = ci / "S1/S1_Ramp_C2_R1.csv"
    lines = path.read_text().splitlines()
    lines[6] = lines[6].replace(",", ",,", 1)
    path.write_text("\n".join(lines) + "\n")
    line = _import_fails(capsys, tmp_path, ci, *CI, rc=1)
    assert "S1_Ramp_C2_R1.csv" in line and "line 7" in line


def test_non_finite_values_refused_by_name(capsys, tmp_path, ci):
    path = ci / "S2/S2_Ramp_C1_R2.csv"
    lines = path.read_text().splitlines()
    lines[3] = "nan," + lines[3].split(",", 1)[1]
    path.write_text("\n".join(lines) + "\n")
    line = _import_fails(capsys, tmp_path, ci, *CI, rc=1)
    assert "S2_Ramp_C1_R2.csv" in line and "non-finite" in line and "sample 3" in line


def test_mat_without_the_named_variable(capsys, tmp_path):
    fx.unibo(tmp_path / "src", users=(1,), postures=(1, 2))
    scipy.io.savemat(tmp_path / "src/data/user_1_day_1_posture_2.mat", {"emg": np.ones((10, 4))})
    line = _import_fails(capsys, tmp_path, tmp_path / "src", "--preset", "unibo-inail", rc=1)
    assert "user_1_day_1_posture_2.mat" in line and "'relabel'" in line
    line = _import_fails(capsys, tmp_path, tmp_path / "src", "--preset", "unibo-inail", "--label-variable",
                         "label", "--variable", "EMG", rc=1)
    assert "user_1_day_1_posture_1.mat" in line and "'EMG'" in line


def test_missing_and_unreadable_files(capsys, tmp_path, ci):
    (ci / "S1/S1_Ramp_C1_R2.csv").write_bytes(b"\xff\xfe\x00garbage\x00")
    line = _import_fails(capsys, tmp_path, ci, *CI, rc=1)
    assert "S1_Ramp_C1_R2.csv" in line
    from sim_sources.segments import PRESETS, open_segments

    ds = open_segments(ci, PRESETS["contraction-intensity"])
    info = ds.select("2", label="1")[0]
    info.path.unlink()
    from edge.recording import RecordingError

    with pytest.raises(RecordingError, match=f"{info.path}: missing"):
        ds.read(info)


def test_a_failure_late_in_the_import_leaves_nothing(capsys, tmp_path, ci):
    fx.write_csv(ci / "S2/S2_Ramp_C2_R2.csv", np.full((5, 8), np.inf))  # the last file
    _import_fails(capsys, tmp_path, ci, *CI, rc=1)


def test_usage_errors(capsys, tmp_path, ci):
    def usage(*argv: str) -> str:
        rc, _, err = _run(capsys, *argv)
        assert rc == 2, err
        return _one_line(err)

    assert "--fs" in usage("inspect", "--data", str(ci), "--layout", "S{subject}/S{subject}_{split}_C{class}_R{rep}"
                           ".csv")
    assert "--layout or --preset" in usage("inspect", "--data", str(ci), "--fs", "1000")
    assert "{rep}" in usage("inspect", "--data", str(ci), "--layout", "S{subject}/S{subject}_{split}_C{class}.csv",
                            "--fs", "1000")
    assert "--rest-class '9'" in usage("inspect", "--data", str(ci), *CI, "--rest-class", "9")
    rc, _, err = _run(capsys, "inspect", "--data", str(ci), *CI, "--classes", "1=rest")
    assert rc == 1 and "S1_Ramp_C2_R1.csv: class '2' has no name" in _one_line(err)
    assert "VALUE=NAME" in usage("inspect", "--data", str(ci), *CI, "--classes", "1:rest")
    assert "--subject 7" in usage("import", str(ci), "--out", str(tmp_path / "o"), *CI, "--subject", "7")
    (tmp_path / "full").mkdir()
    (tmp_path / "full/x").write_text("x")
    assert "not an empty folder" in usage("import", str(ci), "--out", str(tmp_path / "full"), *CI)
    assert (tmp_path / "full/x").read_text() == "x"
    assert "--preset" in usage("import", str(ci), "--out", str(tmp_path / "o"))
    assert not (tmp_path / "o").exists()
