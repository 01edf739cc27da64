"""sim_sources.segments: the generic reader of "one file per repetition x class" datasets, on tiny fixtures
written in each public dataset's exact layout (tests/segment_fixtures.py), and on a layout no preset knows."""

from __future__ import annotations

import argparse
import os
from pathlib import Path

import numpy as np
import pytest
import scipy.io

from peers.errors import UsageError
from sim_sources.segments import (
    PRESETS,
    Layout,
    add_layout_arguments,
    import_segments,
    layout_from_args,
    open_imported,
    open_segments,
    parse_classes,
)
from tests import segment_fixtures as fx


def _equal_reads(ds, arrays, scale=1.0):
    seen = 0
    for seg in ds.iter_segments():  # one file = one segment, never glued
        np.testing.assert_array_equal(seg.emg, arrays[seg.info.relpath] * scale)
        assert seg.emg.dtype == np.float64 and seg.info.path.is_absolute() and seg.fs == ds.fs
        seen += 1
    return seen


def test_contraction_intensity(tmp_path):
    arrays = fx.contraction_intensity(tmp_path)
    ds = open_segments(tmp_path, PRESETS["contraction-intensity"])
    assert len(ds) == 2 * 2 * 7 * 2 and len(ds.excluded) == 2 * 7 * 2  # the MVC files left out, counted
    assert all("_MVC_" in rel for rel in ds.excluded)
    assert ds.subjects() == ["1", "2"] and ds.sessions() == ["20P", "Ramp"] == ds.sessions("2", field="split")
    assert ds.classes()["6"] == "chuck_grip" and ds.rest_class == "1"
    assert ds.kind == "raw" and ds.n_channels == 8 and ds.fs == 1000.0
    ramp = ds.select("1", split=["Ramp"])
    assert len(ramp) == 14 and {(i.fields["split"], i.subject) for i in ramp} == {("Ramp", "1")}
    assert {i.rep for i in ds.select(["1", "2"], split="20P", label="3")} == {"1", "2"}
    assert _equal_reads(ds, arrays) == len(ds)
    with pytest.raises(UsageError, match="no field 'posture'"):
        ds.select(posture="1")


def test_ciil_electrode_shift_and_minimal(tmp_path):
    arrays = fx.ciil(tmp_path)
    shift = open_segments(tmp_path, PRESETS["ciil-electrode-shift"])
    assert shift.classes() == {str(i): n for i, n in enumerate(fx.CIIL_NAMES)}  # from metadata.json
    assert shift.sessions("0") == ["training", "trial_1", "trial_2"] and shift.rest_class == "2"
    assert len(shift.select("1", split="training")) == 15 and _equal_reads(shift, arrays) == len(shift)
    minimal = open_segments(tmp_path, PRESETS["ciil-minimal"])  # {split:path}: train and test/trial_N
    assert minimal.sessions() == ["test/trial_0", "test/trial_1", "train"]
    assert len(minimal.select("0", split="train")) == 5 and minimal.classes()["4"] == "Wrist_Flexion"
    assert _equal_reads(minimal, arrays) == len(minimal)


def test_one_subject_myo_and_long_term(tmp_path):
    arrays = fx.one_subject_myo(tmp_path / "osm")
    ds = open_segments(tmp_path / "osm", PRESETS["one-subject-myo"])  # stream/raw_emg.csv is not a segment
    assert ds.subjects() == ["1"] and ds.sessions() == ["1", "2"] and len(ds) == 20
    assert _equal_reads(ds, arrays) == 20
    arrays = fx.long_term(tmp_path / "lt")
    lt = open_segments(tmp_path / "lt", PRESETS["long-term-30day"])  # {day} twice in one path
    assert lt.sessions(field="day") == ["1", "2"] and lt.subjects() == ["1", "2"] and len(lt) == 2 * 2 * 3 * 2
    assert lt.classes()["1"] == "rest" and {i.rep for i in lt.infos} == {"1", "2"}
    assert _equal_reads(lt, arrays) == len(lt)


def test_unibo_per_sample_labels(tmp_path):
    arrays = fx.unibo(tmp_path)
    ds = open_segments(tmp_path, PRESETS["unibo-inail"])
    assert ds.kind == "envelope" and ds.n_channels == 4 and ds.fs == 500.0
    lab = fx.unibo_labels(seed=100 * 1 + 10 * 1 + 2)
    infos = [i for i in ds.infos if i.relpath == "data/user_1_day_1_posture_2.mat"]
    # each run of one label is a segment, rep = its ordinal among that label's runs in the file
    assert [i.label for i in infos] == ["1", "6", "1", "6", "1", "5", "1", "5", "1"]
    assert [i.rep for i in infos] == ["1", "1", "2", "2", "3", "1", "4", "2", "5"]
    assert infos[0].start == 0 and infos[-1].stop == len(lab)
    assert all(a.stop == b.start for a, b in zip(infos, infos[1:], strict=False))
    assert all(np.all(lab[i.start:i.stop] == float(i.label)) for i in infos)
    assert infos[0].fields == {"subject": "1", "day": "1", "posture": "2", "class": "1", "rep": "1"}
    assert infos[0].session == "1-2" and ds.sessions(field="posture") == ["1", "2"]
    segs = list(ds.iter_segments(infos))
    for i, seg in zip(infos, segs, strict=True):
        np.testing.assert_array_equal(seg.emg, arrays[i.relpath][i.start:i.stop])
    np.testing.assert_array_equal(ds.read(infos[3]).emg, segs[3].emg)
    assert ds.classes()["5"] == "pointing_index"


def test_a_layout_no_preset_knows(tmp_path):
    """Another dataset of the family with --layout alone: header line, ';' delimiter, counts with a scale, a field
    the reader does not know by name, '*' ignored, a .txt of whitespace, .npy and .mat files."""
    rng = np.random.default_rng(3)
    arrays = {}
    for subj in ("A", "B"):
        for hand in ("left", "right"):
            for c in (0, 7):
                for r in (1, 2, 3):
                    rel = f"P{subj}/{hand}/grasp{c}-rep{r}_take{r * 7}.csv"
                    x = rng.integers(-2048, 2048, (25 + r, 10))
                    fx.write_csv(tmp_path / rel, x, fmt="%d", delimiter=";", header=";".join(f"ch{k}" for k in
                                                                                              range(10)))
                    arrays[rel] = x.astype(np.float64)
    ns = argparse.ArgumentParser()
    add_layout_arguments(ns)
    args = ns.parse_args(["--layout", "P{subject}/{hand}/grasp{class}-rep{rep}_take*.csv", "--fs", "1000",
                          "--units", "counts", "--scale", "0.5e-6", "--classes", "0=rest,7=power_grip",
                          "--rest-class", "0"])
    layout = layout_from_args(args)
    ds = open_segments(tmp_path, layout)
    assert ds.subjects() == ["A", "B"] and ds.n_channels == 10 and len(ds) == 24
    assert ds.classes() == {"0": "rest", "7": "power_grip"} and ds.sessions(field="hand") == ["left", "right"]
    assert len(ds.select("B", hand="left", label="7")) == 3
    assert _equal_reads(ds, arrays, scale=0.5e-6) == 24

    for kind in ("txt", "npy", "mat"):
        d = tmp_path / kind
        d.mkdir()
        x = rng.normal(size=(30, 5))
        name = f"s1_c2_r1.{kind}"
        if kind == "txt":
            np.savetxt(d / name, x, fmt="%.17g", delimiter=" ")
        elif kind == "npy":
            np.save(d / name, x.astype(np.float32))
            x = x.astype(np.float32).astype(np.float64)
        else:
            scipy.io.savemat(d / name, {"data": x})
        lay = Layout(f"s{{subject}}_c{{class}}_r{{rep}}.{kind}", fs=2000.0, variable="data" if kind == "mat" else None)
        got = open_segments(d, lay)
        np.testing.assert_array_equal(got.read(got.infos[0]).emg, x)


def test_csv_with_a_per_sample_label_column(tmp_path):
    lab = np.repeat([0, 3, 0, 3], [5, 7, 6, 4])
    x = np.c_[np.arange(22.0)[:, None] * np.ones(3), lab]
    fx.write_csv(tmp_path / "sub2_session1.csv", x, fmt="%g", header="a,b,c,stimulus")
    ds = open_segments(tmp_path, Layout("sub{subject}_session{session}.csv", fs=100.0, label_variable="stimulus"))
    assert [(i.label, i.rep, i.start, i.stop) for i in ds.infos] == [("0", "1", 0, 5), ("3", "1", 5, 12),
                                                                    ("0", "2", 12, 18), ("3", "2", 18, 22)]
    assert ds.n_channels == 3
    np.testing.assert_array_equal(ds.read(ds.infos[1]).emg, x[5:12, :3])


def test_import_reads_back_equal_and_keeps_the_kind(tmp_path):
    arrays = fx.unibo(tmp_path / "src", users=(1,), postures=(1,))
    ds = open_segments(tmp_path / "src", PRESETS["unibo-inail"])
    out = import_segments(ds, tmp_path / "out")
    back = open_segments(out)  # no layout: the imported folder
    assert back.kind == "envelope" and back.fs == ds.fs and back.n_channels == 4 and back.classes() == ds.classes()
    assert back.rest_class == "1" and len(back) == len(ds)
    for a, b in zip(ds.iter_segments(), back.iter_segments(), strict=True):
        np.testing.assert_array_equal(a.emg, b.emg)
        assert (a.info.subject, a.info.session, a.info.rep, a.info.label, dict(a.info.fields)) == \
               (b.info.subject, b.info.session, b.info.rep, b.info.label, dict(b.info.fields))
    assert sum(len(s.emg) for s in back.iter_segments()) == len(next(iter(arrays.values())))

    arrays = fx.ciil(tmp_path / "ciil", subjects=(0,))
    ds = open_segments(tmp_path / "ciil", PRESETS["ciil-electrode-shift"])
    sel = ds.select("0", split="training")
    back = open_imported(import_segments(ds, tmp_path / "ciil_out", sel))
    assert len(back) == len(sel) and back.select("0", split="training") == list(back.infos)
    assert _equal_reads(back, {i.relpath: arrays[s.relpath] for i, s in zip(back.infos, sel, strict=True)}) == 15


def test_train_test_class_check_helper(tmp_path):
    fx.contraction_intensity(tmp_path, subjects=(1,), classes=3, reps=1)
    ds = open_segments(tmp_path, PRESETS["contraction-intensity"])
    train = [i for i in ds.select("1", split="Ramp") if i.label != "3"]
    test = ds.select("1", split="20P")
    assert list(ds.missing_classes(train, test)) == ["3"]
    from edge.recording import RecordingError

    with pytest.raises(RecordingError, match=r"S1_20P_C3_R1.csv: class 3 \(wrist_extension\) is in the test split"):
        ds.require_classes(train, test)
    ds.require_classes(ds.select("1", split="Ramp"), test)


def test_classes_from_a_metadata_file_given_on_the_command_line(tmp_path):
    fx.one_subject_myo(tmp_path)
    ns = argparse.ArgumentParser()
    add_layout_arguments(ns)
    meta = tmp_path / "trial_1" / "metadata.json"
    layout = layout_from_args(ns.parse_args(["--layout", "trial_{session}/R_{rep}_C_{class}.csv", "--fs", "200",
                                             "--classes", str(meta)]))
    assert open_segments(tmp_path, layout).classes()["3"] == "Wrist_Extension"
    assert parse_classes("0=rest, 7=power_grip") == {"0": "rest", "7": "power_grip"}


@pytest.mark.skipif(not os.environ.get("GAZEGRASP_REAL_CI"), reason="set GAZEGRASP_REAL_CI to a clone of "
                    "LibEMG/ContractionIntensity")
def test_real_contraction_intensity_clone():
    ds = open_segments(Path(os.environ["GAZEGRASP_REAL_CI"]), PRESETS["contraction-intensity"])
    assert len(ds.subjects()) == 10 and len(ds) == 10 * 11 * 7 * 4 and len(ds.excluded) == 10 * 7 * 2
    seg = ds.read(ds.select("1", split="Ramp", label="1")[0])
    assert seg.emg.shape == (3008, 8) and np.all(np.abs(seg.emg) < 10)
