"""``gazegrasp recalibrate`` with real files (synthetic recordings of one subject, the second session with the
armband rotated by one electrode), its refusals, and the recalibrated model swapped into a running fusion peer
and rolled back to its parent with push-model (real processes)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from peers.runtime.loopback import Router, open_test_session, spawn_peer, stop_peer, wait_for, wait_present
from tests.test_calibration_peers import Collector, _cli, _flags

KEYS = Keys()


@pytest.fixture(scope="module")
def sessions(tmp_path_factory):
    """Day 1 (trained, EMG-only) and day 2 of subject S001 (other timeline and noise; armband rotated)."""
    from peers.runtime.model_files import save_model
    from peers.runtime.training import train_recording
    from sim_sources import generate_subject, save_recording

    d = tmp_path_factory.mktemp("recal")
    day1 = generate_subject("S001", seed=1, subject_seed=7, tasks=(0, 9), repetitions=3)
    day2 = generate_subject("S001", seed=2, subject_seed=7, tasks=(0, 9), repetitions=3)
    day2.emg[:] = day2.emg[:, [*range(1, day2.n_channels), 0]]  # the band donned one electrode further round
    save_recording(day1, d / "day1")
    save_recording(day2, d / "day2")
    save_model(train_recording(day1, "small", vision=False), d / "day1.npz")
    return d


def test_recalibrate_writes_a_child_model(sessions, tmp_path):
    from peers.runtime.model_files import load_model

    d = sessions
    out = _cli("recalibrate", "--model", str(d / "day1.npz"), "--data", str(d / "day2"), "--out",
               str(tmp_path / "day2.npz"), "--json", timeout=300)
    assert out.returncode == 0, out.stderr
    s = json.loads(out.stdout)
    parent, child = load_model(d / "day1.npz"), load_model(tmp_path / "day2.npz")
    assert s["model_id"] == child.info["model_id"] != parent.info["model_id"]
    assert child.info["parent_model_id"] == s["parent_model_id"] == parent.info["model_id"]
    assert child.info["lineage"] == [parent.info["model_id"]]
    n0 = parent.fallback.dual_coef_.shape[0]
    assert s["n_update"] > 0 and child.fallback.dual_coef_.shape[0] == n0 + s["n_update"]
    assert child.info["recalibration"]["generations"]["fallback"] == [n0, s["n_update"]]
    assert s["accuracy_after"] > s["accuracy_before"]  # the rotated band: the update recovers accuracy
    # a budget: the rule applies and is reported
    out = _cli("recalibrate", "--model", str(d / "day1.npz"), "--data", str(d / "day2"), "--out",
               str(tmp_path / "small.npz"), "--budget", str(n0), "--reps", "2")
    assert out.returncode == 0, out.stderr
    assert "dropped" in out.stdout and f"old rows (budget {n0})" in out.stdout, out.stdout
    assert load_model(tmp_path / "small.npz").fallback.dual_coef_.shape[0] == n0


def test_recalibrate_refusals_one_line(sessions, tmp_path, capsys):
    from peers.cli import main
    from peers.runtime.model_files import load_model, save_model

    d = sessions
    base = ["--data", str(d / "day2"), "--out", str(tmp_path / "x.npz")]
    cases = [
        (["--model", str(tmp_path / "none.npz"), *base], 2, "no such model file"),
        (["--model", str(d / "day1.npz"), "--data", str(d / "day2"), "--out", str(d / "day1.npz")], 2,
         "--out must differ"),
        (["--model", str(d / "day1.npz"), *base, "--reps", "0"], 2, "integer >= 1"),
        (["--model", str(d / "day1.npz"), "--data", str(tmp_path / "nowhere"), "--out", str(tmp_path / "x.npz")], 2,
         "no such file"),
        (["--model", str(d / "day1.npz"), *base, "--reps", "9"], 2, "fewer than the 9"),
    ]
    other = load_model(d / "day1.npz")
    other.feature_settings = {**other.feature_settings, "n_channels": 8}
    save_model(other, tmp_path / "eight.npz")
    other.feature_settings = {**other.feature_settings, "n_channels": 12, "emg_fs": 1926.0}
    save_model(other, tmp_path / "rate.npz")
    cases += [(["--model", str(tmp_path / "eight.npz"), *base], 1, "12 EMG channels, the model was trained on 8"),
              (["--model", str(tmp_path / "rate.npz"), *base], 1, "EMG rate is 2000 Hz, the model's 1926 Hz")]
    for argv, code, text in cases:  # in-process (the script's main): the same exit codes and messages
        returned = main(["recalibrate", *argv])
        err = capsys.readouterr().err
        assert returned == code and text in err, (argv, returned, err)
        assert len(err.strip().splitlines()) == 1
        assert not (tmp_path / "x.npz").exists()


def test_recalibrated_model_swaps_live_and_rolls_back(sessions, tmp_path):
    from peers.runtime.model_files import load_model

    d = sessions
    child = tmp_path / "day2.npz"
    assert _cli("recalibrate", "--model", str(d / "day1.npz"), "--data", str(d / "day2"), "--out", str(child),
                timeout=300).returncode == 0
    id_parent, id_child = load_model(d / "day1.npz").info["model_id"], load_model(child).info["model_id"]
    with Router() as router:
        ep = router.endpoint
        fusion = spawn_peer("fusion", "--model", str(d / "day1.npz"), "--no-vision", "--json", endpoint=ep)
        session = open_test_session(ep)
        arm = None
        try:
            grasps = Collector(session, KEYS.grasp, wire.decode_grasp)
            wait_present(session, "fusion", 60, KEYS)
            arm = spawn_peer("armband", "--data", str(d / "day2"), "--duration", "40", endpoint=ep)
            wait_for(lambda: len(grasps.snapshot()) > 50, 30, what="commands")
            for path, model_id in ((child, id_child), (d / "day1.npz", id_parent)):  # swap in, then roll back
                pushed = _cli("push-model", str(path), *_flags(ep))
                assert pushed.returncode == 0 and pushed.stdout.strip() == f"accepted {model_id}", pushed.stderr
                n = len(grasps.snapshot())
                wait_for(lambda n=n, m=model_id: len(grasps.snapshot()) > n + 20
                         and grasps.snapshot()[-1][1].model_id == m, 20, what=f"commands of {model_id}")
            ids = [m.model_id for _, m in grasps.snapshot()]
            first_child = ids.index(id_child)
            assert ids[first_child:].index(id_parent) > 0 and set(ids[:first_child]) == {id_parent}
            assert np.all(np.diff([m.seq for _, m in grasps.snapshot()]) == 1), "commands lost across the swaps"
        finally:
            session.close()
            if arm is not None:
                stop_peer(arm)
            assert stop_peer(fusion) == 0
