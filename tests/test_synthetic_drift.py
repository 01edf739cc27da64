"""Drift in the synthetic generator (sim_sources.synthetic_drift): none = the plain generator bit for bit; an
electrode shift rotates the channel pattern; fatigue lowers the median frequency and raises the amplitude;
``synth --sessions --drift --segments`` feeds the cross-session evaluation, labelled synthetic."""

import json

import numpy as np
import pytest
from scipy import signal

from peers.cli import main
from sim_sources import generate_subject
from sim_sources.segments import open_imported
from sim_sources.synthetic_drift import Drift, parse_drift, session_drifts

TASKS = (0, 9)


@pytest.fixture(scope="module")
def fresh():
    return generate_subject("S001", seed=1, tasks=TASKS, repetitions=2)


def _moving(rec):
    return rec.labels.grasp > 0


def test_no_drift_is_the_plain_generator_bit_for_bit(fresh):
    same = generate_subject("S001", seed=1, tasks=TASKS, repetitions=2, drift=Drift())
    np.testing.assert_array_equal(same.emg, fresh.emg)
    assert "drift" not in same.meta


def test_a_45_degree_shift_moves_the_pattern_by_one_electrode(fresh):
    shifted = generate_subject("S001", seed=1, tasks=TASKS, repetitions=2, drift=Drift(shift_deg=45.0))
    mv = _moving(fresh)
    ring = slice(0, 8)  # the 8 electrodes of the upper ring, 45 deg apart
    a = np.sqrt((fresh.emg[mv, ring] ** 2).mean(0))
    b = np.sqrt((shifted.emg[mv, ring] ** 2).mean(0))
    rolled = max(np.corrcoef(np.roll(a, k), b)[0, 1] for k in (-1, 1))
    assert rolled > 0.8 and rolled > np.corrcoef(a, b)[0, 1] + 0.3
    assert shifted.meta["drift"]["shift_deg"] == 45.0
    # same anatomy, same timeline: only the electrodes moved
    np.testing.assert_array_equal(shifted.labels.grasp, fresh.labels.grasp)


def _median_hz(x, fs):
    f, p = signal.welch(x, fs, nperseg=1024, axis=0)
    c = np.cumsum(p.mean(axis=1))
    return f[np.searchsorted(c, c[-1] / 2)]


def test_fatigue_lowers_the_median_frequency_and_raises_the_amplitude(fresh):
    tired = generate_subject("S001", seed=1, tasks=TASKS, repetitions=2, drift=Drift(fatigue=1.0))
    n = len(fresh.emg)
    early, late = _moving(fresh).copy(), _moving(fresh).copy()
    early[n // 3:] = False
    late[: 2 * n // 3] = False
    fs = fresh.emg_fs
    assert _median_hz(fresh.emg[late], fs) == pytest.approx(_median_hz(fresh.emg[early], fs), rel=0.05)
    assert _median_hz(tired.emg[late], fs) < 0.9 * _median_hz(fresh.emg[late], fs)
    rms = lambda r, m: float(np.sqrt((r.emg[m] ** 2).mean()))  # noqa: E731
    assert rms(tired, late) / rms(fresh, late) > 1.25 > rms(tired, early) / rms(fresh, early)


def test_drift_spec_and_session_draws():
    d = parse_drift("shift=20,contact=0.15,posture=0.1,fatigue=0.3")
    assert (d.shift_deg, d.contact_sigma, d.posture_sigma, d.fatigue) == (20.0, 0.15, 0.1, 0.3)
    for bad in ("shift", "nope=1", "fatigue=2", "contact=-1", "shift=x"):
        with pytest.raises(ValueError):
            parse_drift(bad)
    s = session_drifts(d, 4, seed=7)
    assert s == session_drifts(d, 4, seed=7)
    assert s[0].shift_deg == 0 and s[0].contact_sigma == 0 and s[0].fatigue == 0.3
    assert all(10.0 <= abs(x.shift_deg) <= 20.0 for x in s[1:]) and len({x.seed for x in s[1:]}) == 3


def test_synth_sessions_feed_the_cross_session_evaluation(tmp_path, capsys):
    seg = tmp_path / "seg"
    rc = main(["synth", "--out", str(tmp_path / "rec"), "--tasks", "0,9", "--repetitions", "2", "--sessions", "2",
               "--drift", "shift=25,contact=0.15", "--segments", str(seg), "--json"])
    out = json.loads(capsys.readouterr().out)
    assert rc == 0 and [s["subject"] for s in out["subjects"]] == ["S001_s1", "S001_s2"]
    assert (tmp_path / "rec" / "S001_s2" / "meta.json").exists()
    ds = open_imported(seg)
    assert ds.origin == "synthetic" and ds.sessions() == ["s1", "s2"] and ds.rest_class == "0"
    assert {i.label for i in ds.infos} == {"0", "1", "4"} and out["segments"]["count"] == len(ds.infos)
    rc = main(["evaluate", "--data", str(seg), "--train", "s1", "--test", "s2", "--adapt", "none,recalibrate",
               "--out", str(tmp_path / "ev"), "--no-progress"])
    printed = capsys.readouterr().out
    report = json.loads((tmp_path / "ev" / "sessions.json").read_text())
    assert rc == 0 and report["synthetic"] and not report["real"] and printed.startswith("SYNTHETIC data")
    assert set(report["summary"]["overall"]) == {"none", "recalibrate"}
    # an argument error is one line before any work
    rc = main(["synth", "--out", str(tmp_path / "x"), "--sessions", "2", "--drift", "tilt=3"])
    assert rc == 2 and "--drift tilt=3" in capsys.readouterr().err
