"""XDF in: a file written per the XDF specification (tests/xdf_writer.py) with an EMG stream in microvolts, a gaze
stream in Pupil Capture's LSL layout (with a clock offset) and a marker stream of labels loads as a Recording
(units, y flip, confidence, pyxdf's clock offset, labels and movements) and replays through the real
``gazegrasp armband --data FILE.xdf`` and ``gazegrasp glasses --data FILE.xdf --frames off`` peers."""

import json

import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from edge.recording import RecordingError
from edge.taxonomy import grasp_id, object_id
from peers.runtime.loopback import Router, open_test_session, spawn_peer, wait_for
from sim_sources import load_recording
from tests.xdf_writer import XdfStream, write_xdf

pytest.importorskip("pyxdf")
KEYS = Keys()
FS, GFS, DUR = 1000.0, 100.0, 3.0
GAZE_OFFSET = 0.25  # the gaze source's clock is 0.25 s behind the recorder's


def _emg_uv():
    n = int(DUR * FS)
    return ((np.arange(n)[:, None] * 4 + np.arange(4)) % 2000 - 1000).astype(np.float32)  # µV


def _gaze_rows():
    t = np.arange(int(DUR * GFS)) / GFS
    conf = np.where(np.arange(len(t)) % 9 == 4, 0.2, 0.95)
    return t, np.column_stack([conf, 0.5 + 0.3 * np.sin(t), 0.4 + 0.2 * np.cos(t), np.zeros_like(t)])


@pytest.fixture(scope="module")
def xdf_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("xdf") / "session.xdf"
    emg_t = 100.0 + np.arange(int(DUR * FS)) / FS
    g_t, g_rows = _gaze_rows()
    markers = [(100.0, "rest"), (100.5, "grasp=tripod;object=bottle"), (101.5, "rest"), (101.8, "trial 3 starts"),
               (102.0, "medium_wrap"), (102.6, "0")]
    write_xdf(path, [
        XdfStream("Trigno", "EMG", "float32", FS, [f"emg{i}" for i in range(1, 5)], ["microvolts"] * 4, emg_t,
                  _emg_uv(), [(100.0, 0.0), (103.0, 0.0)]),
        XdfStream("pupil_capture", "Gaze", "double64", GFS, ["confidence", "norm_pos_x", "norm_pos_y", "diameter"],
                  [], 100.0 - GAZE_OFFSET + g_t, g_rows, [(100.0, GAZE_OFFSET), (103.0, GAZE_OFFSET)]),
        XdfStream("labels", "Markers", "string", 0.0, ["label"], [], np.asarray([t for t, _ in markers]),
                  [[m] for _, m in markers], [(100.0, 0.0), (103.0, 0.0)]),
    ])
    return path


def test_xdf_loads_as_a_recording(xdf_file, tmp_path):
    rec = load_recording(xdf_file)
    assert rec.subject == "session" and rec.emg_fs == FS and rec.n_channels == 4
    np.testing.assert_allclose(rec.emg, _emg_uv() * 1e-6, rtol=1e-6)
    np.testing.assert_allclose(rec.emg_t, 100.0 + np.arange(int(DUR * FS)) / FS, atol=1e-6)
    g_t, rows = _gaze_rows()
    np.testing.assert_allclose(rec.gaze_t, 100.0 + g_t, atol=1e-6)  # pyxdf applied the clock offset
    valid = rows[:, 0] >= 0.6
    np.testing.assert_array_equal(rec.gaze_valid, valid)
    np.testing.assert_allclose(rec.gaze_xy[:, 0], rows[:, 1], atol=1e-6)
    np.testing.assert_allclose(rec.gaze_xy[:, 1], 1.0 - rows[:, 2], atol=1e-6)  # bottom-left -> top-left
    lab = rec.labels
    at = lambda t: int(round((t - 100.0) * FS))  # noqa: E731
    assert lab.grasp[at(100.2)] == 0 and lab.grasp[at(100.7)] == grasp_id("tripod")
    assert lab.object[at(100.7)] == object_id("bottle") and lab.repetition[at(100.7)] == 1
    assert lab.grasp[at(102.3)] == grasp_id("medium_wrap") and lab.grasp[at(102.8)] == 0
    assert [(m.grasp, round(m.stimulus_start, 3), round(m.stimulus_end, 3)) for m in rec.movements] == [
        (grasp_id("tripod"), 100.5, 101.5), (grasp_id("medium_wrap"), 102.0, 102.6)]
    assert rec.meta["markers_skipped"] == 1 and rec.meta["gaze_layout"] == "pupil-capture"

    broken = tmp_path / "broken.xdf"
    broken.write_bytes(xdf_file.read_bytes()[:200])
    with pytest.raises(RecordingError):
        load_recording(broken)
    gaze_only = tmp_path / "gaze_only.xdf"
    write_xdf(gaze_only, [XdfStream("g", "Gaze", "double64", GFS, ["x", "y"], [], g_t, rows[:, :2])])
    with pytest.raises(RecordingError, match="needs an EMG and a Gaze stream"):
        load_recording(gaze_only)


def test_xdf_replays_through_the_device_peers(xdf_file):
    rec = load_recording(xdf_file)
    emg, gaze = [], []
    with Router() as router, open_test_session(router.endpoint) as s:
        subs = [s.declare_subscriber(KEYS.emg, lambda m: emg.append(wire.decode_emg(m.payload.to_bytes()))),
                s.declare_subscriber(KEYS.gaze, lambda m: gaze.append(wire.decode_gaze(m.payload.to_bytes())))]
        procs = [spawn_peer("armband", "--data", str(xdf_file), "--speed", "4", "--wait-subscribers", "10",
                            "--json", endpoint=router.endpoint),
                 spawn_peer("glasses", "--data", str(xdf_file), "--frames", "off", "--speed", "4",
                            "--wait-subscribers", "10", "--json", endpoint=router.endpoint)]
        outs = [p.communicate(timeout=30) for p in procs]
        for p, (_, err) in zip(procs, outs, strict=True):
            assert p.returncode == 0, err[-2000:]
        sent = [json.loads(out.strip().splitlines()[-1]) for out, _ in outs]
        wait_for(lambda: len(emg) >= sent[0]["sent.emg"] and len(gaze) >= sent[1]["sent.gaze"], 5, what="all")
        for sub in subs:
            sub.undeclare()
    assert [c.seq for c in emg] == list(range(len(emg)))
    np.testing.assert_allclose(np.concatenate([c.samples for c in emg]), rec.emg, rtol=1e-6)
    np.testing.assert_allclose(np.concatenate([c.times() for c in emg]), rec.emg_t, atol=1e-6)
    np.testing.assert_allclose(np.concatenate([g.t for g in gaze]), rec.gaze_t, atol=1e-9)
    np.testing.assert_array_equal(np.concatenate([g.valid for g in gaze]), rec.gaze_valid)
