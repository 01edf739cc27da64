"""Live replay of a real subject (issue 25 item 5): the segment replay driver, the front end online == offline on
it at 200 Hz and 1 kHz, the armband peer on loopback (every file's samples published, gaps between files), bad
arguments, and the whole demo loop (fusion with a model trained on the fixture's training files)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from edge.frontend import FrontEnd, config_from_json
from edge.real_evaluation import RealEvalParams, WindowParams, method_features, window_ends
from peers.runtime.loopback import Router, wait_for
from sim_sources.replay import ReplayParams
from sim_sources.segment_replay import SegmentReplayArmband, locate, segment_starts, select_replay
from sim_sources.segments import PRESETS, open_segments
from tests import segment_fixtures as fx
from tests.armband_watch import ArmbandWatch


@pytest.fixture(scope="module")
def ci_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("ci")
    fx.contraction_intensity(root, subjects=(1,), classes=3, reps=2, n=600)  # 0.6 s files at 1 kHz
    return root


@pytest.fixture(scope="module")
def ciil_root(tmp_path_factory) -> Path:
    """CIIL's ElectrodeShift layout (Myo int8 counts, 200 Hz, metadata.json) with files long enough for 200 ms
    windows (the shared fixture's are 30-34 samples)."""
    root = tmp_path_factory.mktemp("ciil")
    for folder in ("training", "trial_1"):
        names = []
        for r in range(2):
            for c in range(5):
                rel = f"ElectrodeShift/subject0/{folder}/R_{r}_C_{c}.csv"
                x = np.random.default_rng([r, c, len(folder)]).integers(-128, 128, (100 + 7 * c, 8))
                fx.write_csv(root / rel, x, fmt="%d")
                names.append(rel)
        fx._ciil_metadata(root / f"ElectrodeShift/subject0/{folder}", names)
    return root


def _chunks(driver) -> list:
    out = []
    while not driver.done:
        c = driver.read(0.05)
        if c is not None:
            out.append(c)
    return out


def test_segment_starts_and_locate():
    starts = segment_starts([100, 50, 70], 100.0, gap_s=0.5)
    np.testing.assert_allclose(starts, [0.0, 1.5, 2.5])  # 1 s + 0.5 s gap, 0.5 s + 0.5 s gap
    from sim_sources.segment_replay import PlacedSegment

    placed = [PlacedSegment(str(i), "1", float(s), n)
              for i, (s, n) in enumerate(zip(starts, [100, 50, 70], strict=True))]
    # a window's last sample at file 1's sample 19 (end 20), with 3 ms of clock error either way
    k, end = locate(placed, 100.0, np.array([1.5 + 19 / 100 + 0.003, 1.5 + 19 / 100 - 0.003, 1.2, 10.0]),
                    tick_s=0.02)
    assert k.tolist() == [1, 1, -1, -1] and end.tolist() == [20, 20, -1, -1]


def test_driver_publishes_every_file_with_gaps(ci_root):
    ds = open_segments(ci_root, PRESETS["contraction-intensity"])
    infos = select_replay(ds, "1", {"split": ["20P"]})
    drv = SegmentReplayArmband(ds, infos, ReplayParams(speed=1e4, emg_chunk_s=0.01), gap_s=0.1)
    chunks = _chunks(drv)
    lengths = [len(ds.read(i).emg) for i in infos]
    assert drv.counters() == {"segments.published": len(infos), "samples.published": sum(lengths)}
    assert sum(c.n_samples for c in chunks) == sum(lengths)
    assert {c.fs for c in chunks} == {1000.0} and {c.n_channels for c in chunks} == {8}
    starts = segment_starts(lengths, 1000.0, 0.1)
    assert [p.start_t for p in drv.placed] == pytest.approx(starts.tolist())
    # each file's samples in order, its chunks contiguous, a gap of 0.1 s (far above 2.5 samples) before the next
    t0 = np.array([c.t0 for c in chunks])
    ends = t0 + (np.array([c.n_samples for c in chunks]) - 1) / 1000.0
    gaps = t0[1:] - ends[:-1]
    assert np.sum(gaps > 0.05) == len(infos) - 1
    np.testing.assert_allclose(np.sort(gaps)[:-(len(infos) - 1)], 1e-3, atol=1e-9)
    glued = np.concatenate([c.samples for c in chunks])
    np.testing.assert_array_equal(glued, np.concatenate([ds.read(i).emg for i in infos]).astype(np.float32))


@pytest.mark.parametrize("preset,root_name,split", [("contraction-intensity", "ci_root", "20P"),
                                                      ("ciil-electrode-shift", "ciil_root", "trial_1")])
def test_frontend_online_equals_offline_on_the_replay(preset, root_name, split, request):
    """The fusion's front end (the model's feature settings: notch, mDWT) fed the replay's chunks restarts at every
    file and yields, at every offline window end, the offline features of that file (200 Hz and 1 kHz, 8 ch)."""
    root = request.getfixturevalue(root_name)
    ds = open_segments(root, PRESETS[preset])
    subject = ds.subjects()[0]
    infos = select_replay(ds, subject, {"split": [split]})
    params = RealEvalParams(windows=WindowParams(0.2, 0.05))
    frontend = config_from_json(json.loads(json.dumps(params.to_json()["frontend"])))  # as a model carries it
    fe = FrontEnd(ds.fs, ds.n_channels, frontend)
    drv = SegmentReplayArmband(ds, infos, ReplayParams(speed=1e4))
    feats, times = [], []
    for c in _chunks(drv):
        out = fe.push_emg(c.t0, c.samples)
        feats.append(out.features)
        times.append(out.feature_t)
    feats, times = np.concatenate(feats), np.concatenate(times)
    assert fe.resets == len(infos) - 1
    k, end = locate(drv.placed, ds.fs, times)
    assert (k >= 0).all() and (end >= frontend.mdwt.window_len(ds.fs)).all()  # no window crosses a file start
    checked = 0
    for f, info in enumerate(infos):
        emg = ds.read(info).emg
        ends = window_ends(len(emg), ds.fs, params.windows)
        offline = method_features(emg.astype(np.float32), ds.fs, ends, frontend)
        for j, e in enumerate(ends):
            row = np.flatnonzero((k == f) & (end == e))
            assert len(row) == 1
            np.testing.assert_allclose(feats[row[0]], offline[j], rtol=1e-9, atol=1e-12)
            checked += 1
    assert checked > 0


def _cli(*argv: str, timeout: float = 60) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "peers.cli", *argv], capture_output=True, text=True,
                          timeout=timeout)


@pytest.mark.parametrize("extra,needle", [(["--subject", "9"], "no subject '9'"),
                                          (["--subject", "1", "--split", "99P"], "no split '99P'"),
                                          (["--split", "20P"], "--subject S is required")])
def test_armband_bad_arguments(ci_root, extra, needle):
    r = _cli("armband", "--data", str(ci_root), "--preset", "contraction-intensity", *extra,
             "-e", "tcp/127.0.0.1:9", "--no-multicast-scouting")
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and needle in lines[0] and "Traceback" not in r.stderr


def test_demo_bad_arguments(ci_root, tmp_path):
    r = _cli("demo", "--data", str(ci_root), "--preset", "contraction-intensity", "--subject", "1",
             "--train", "Ramp", "--test", "nope", "--cache", str(tmp_path))
    assert r.returncode == 2 and "no split 'nope'" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not any(tmp_path.rglob("*.npz"))  # checked before any training


def test_armband_replays_subject_on_loopback(ci_root):
    """Every file's samples arrive over Zenoh, in order, each file one run of contiguous chunks with a gap before
    the next; the peer's summary counts the files and samples it published."""
    ds = open_segments(ci_root, PRESETS["contraction-intensity"])
    infos = select_replay(ds, "1", {"split": ["20P"]})
    total = sum(len(ds.read(i).emg) for i in infos)
    with Router() as router, ArmbandWatch(router.endpoint) as watch:
        proc = watch.spawn("--data", str(ci_root), "--preset", "contraction-intensity", "--subject", "1",
                           "--split", "20P", "--speed", "4", "--gap-ms", "100", "--wait-subscribers", "30",
                           "--json")
        wait_for(lambda: proc.poll() is not None, 120, what="the armband replay to end")
        out, _ = proc.communicate()
        assert proc.returncode == 0, watch.peer_stderr()[-2000:]
        summary = json.loads(out.strip().splitlines()[-1])
        wait_for(lambda: sum(c.n_samples for c in watch.chunks) >= total, 10, what="all samples")
        with watch.lock:
            chunks = sorted(watch.chunks, key=lambda c: c.seq)
    assert summary["segments.published"] == len(infos) and summary["samples.published"] == total
    assert sum(c.n_samples for c in chunks) == total
    t0 = np.array([c.t0 for c in chunks])
    ends = t0 + (np.array([c.n_samples for c in chunks]) - 1) / 1000.0
    gaps = t0[1:] - ends[:-1]
    assert np.sum(gaps > 0.05) == len(infos) - 1 and (gaps > 0).all()


def test_demo_real_subject_live_equals_offline(ci_root, tmp_path):
    """The whole loop on loopback: router, fusion (a model trained on the fixture's Ramp files), actuator, armband
    replaying the 20P files; the live commands are the offline predictions of the same windows."""
    r = _cli("demo", "--data", str(ci_root), "--preset", "contraction-intensity", "--subject", "1",
             "--train", "Ramp", "--test", "20P", "--speed", "2", "--cache", str(tmp_path), "--json", timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    s = json.loads(r.stdout.strip().splitlines()[-1])
    assert s["real"] and s["fs"] == 1000.0 and s["n_channels"] == 8
    assert s["samples_published"] == s["samples"] and s["files_published"] == s["files"] == 6
    assert s["emg_gaps"] == s["files"] - 1  # the front end restarted at every file, and nowhere else
    assert s["commands_straddling_file_start"] == 0 and s["commands_outside_files"] == 0
    assert s["commands_scored_windows"] > 0 and s["live_equals_offline"] == 1.0
    assert s["accuracy_live"] == s["accuracy_offline_same_windows"]
    assert s["actuator"]["accepted"] > 0
