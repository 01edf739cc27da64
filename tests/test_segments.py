"""sim_sources.segments: the generic reader of "one file per repetition x class" datasets, on tiny fixtures
written in each public dataset's exact layout (file names, delimiters, header or not, .mat variables)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from edge.recording import RecordingError
from peers.errors import UsageError
from sim_sources.segments import PRESETS, Layout, open_segments


def _csv(path: Path, data: np.ndarray, fmt: str = "%.7g", delimiter: str = ",", header: str | None = None) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    np.savetxt(path, data, fmt=fmt, delimiter=delimiter, header=header or "", comments="")


def _rng(seed: int = 0) -> np.random.Generator:
    return np.random.default_rng(seed)


def make_contraction_intensity(root: Path, subjects=(1, 2), splits=("Ramp", "20P"), classes=7, reps=2) -> dict:
    """S{s}/S{s}_{split}_C{c}_R{r}.csv: comma, no header, float volts, 8 channels; plus MVC files."""
    arrays = {}
    for s in subjects:
        for split in (*splits, "MVC"):
            for c in range(1, classes + 1):
                for r in range(1, (2 if split == "MVC" else reps) + 1):
                    x = _rng(s * 1000 + c * 10 + r).normal(0, 0.05, (40 + r, 8))
                    rel = f"S{s}/S{s}_{split}_C{c}_R{r}.csv"
                    _csv(root / rel, x)
                    arrays[rel] = np.loadtxt(root / rel, delimiter=",")
    (root / "Info.txt").write_text("Channels: 8\n")
    return arrays


def test_contraction_intensity_layout(tmp_path):
    arrays = make_contraction_intensity(tmp_path)
    ds = open_segments(tmp_path, PRESETS["contraction-intensity"])
    assert len(ds) == 2 * 2 * 7 * 2 and len(ds.excluded) == 2 * 7 * 2  # MVC files left out, counted
    assert ds.subjects() == ["1", "2"] and ds.sessions() == ["20P", "Ramp"] and ds.sessions(field="split") == \
        ["20P", "Ramp"]
    assert ds.classes()["6"] == "chuck_grip" and ds.kind == "raw" and ds.n_channels == 8 and ds.fs == 1000.0
    ramp = ds.select("1", split=["Ramp"])
    assert len(ramp) == 14 and {i.fields["split"] for i in ramp} == {"Ramp"}
    for seg in ds.iter_segments(ramp):
        np.testing.assert_array_equal(seg.emg, arrays[seg.info.relpath])  # one file = one segment, never glued
        assert seg.emg.dtype == np.float64 and seg.info.path.is_absolute()


def test_per_sample_label_variant_of_a_mat_file(tmp_path):
    """unibo-inail: one .mat per user/day/posture holding `emg` + `relabel`: each run of a label is a segment."""
    import scipy.io

    lab = np.r_[np.full(30, 1), np.full(20, 6), np.full(25, 1), np.full(22, 6), np.full(10, 1)].astype(np.float32)
    emg = np.abs(_rng().normal(0, 100, (len(lab), 4))).astype(np.float32)
    (tmp_path / "data").mkdir()
    scipy.io.savemat(tmp_path / "data/user_1_day_2_posture_3.mat",
                     {"emg": emg, "label": lab[:, None], "relabel": lab[:, None], "gestureCounter": lab[:, None]})
    ds = open_segments(tmp_path, PRESETS["unibo-inail"])
    assert ds.kind == "envelope"
    assert [(i.label, i.rep, i.start, i.stop) for i in ds.infos] == [
        ("1", "1", 0, 30), ("6", "1", 30, 50), ("1", "2", 50, 75), ("6", "2", 75, 97), ("1", "3", 97, 107)]
    assert ds.infos[0].subject == "1" and ds.infos[0].fields["day"] == "2" and ds.infos[0].fields["posture"] == "3"
    segs = list(ds.iter_segments())
    np.testing.assert_array_equal(segs[3].emg, emg[75:97].astype(np.float64))
    np.testing.assert_array_equal(ds.read(ds.infos[1]).emg, emg[30:50].astype(np.float64))


def test_pattern_matching_nothing_is_a_usage_error(tmp_path):
    make_contraction_intensity(tmp_path, subjects=(1,), splits=("Ramp",), classes=1, reps=1)
    with pytest.raises(UsageError, match="matches no file"):
        open_segments(tmp_path, Layout("S{subject}/X_{split}_C{class}_R{rep}.csv", fs=1000.0))


def test_duplicate_claims_name_both_files(tmp_path):
    make_contraction_intensity(tmp_path, subjects=(1,), splits=("Ramp", "20P"), classes=1, reps=1)
    with pytest.raises(RecordingError, match=r"S1_.*claims the same segment as S1/S1_"):
        open_segments(tmp_path, Layout("S{subject}/S{subject}_*_C{class}_R{rep}.csv", fs=1000.0))


def test_ciil_metadata_names_the_classes(tmp_path):
    meta = {"continuous": False, **{f"data/subject0/sgt/training/R_0_C_{c}.csv":
            {"rep_idx": 0, "class_idx": c, "class_name": n, "file_type": "png"}
            for c, n in enumerate(["Hand_Close", "Hand_Open", "No_Motion", "Wrist_Extension", "Wrist_Flexion"])}}
    for split in ("training", "trial_1"):
        d = tmp_path / "ElectrodeShift/subject0" / split
        for c in range(5):
            _csv(d / f"R_0_C_{c}.csv", _rng(c).integers(-128, 128, (30, 8)), fmt="%d")
        (d / "metadata.json").write_text(json.dumps(meta))
    ds = open_segments(tmp_path, PRESETS["ciil-electrode-shift"])
    assert ds.classes() == {"0": "Hand_Close", "1": "Hand_Open", "2": "No_Motion", "3": "Wrist_Extension",
                            "4": "Wrist_Flexion"}
    assert ds.sessions("0") == ["training", "trial_1"] and ds.rest_class == "2"
