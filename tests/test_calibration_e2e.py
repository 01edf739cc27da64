"""Calibration day end to end, real processes (slow, ~2-3 min on 2 busy cores).

Router, closed-loop synthetic armband and glasses (``--driver subject``), recorder and a fusion peer running a
generic model (another synthetic subject's); ``gazegrasp protocol`` runs a short calibration (3 tasks x 3
repetitions) -> ``gazegrasp train --data SESSION`` (EMG-only, small grid) -> ``gazegrasp push-model`` to the
running fusion peer -> a later cued repetition of every task: its commands carry the new model_id and their
accuracy against the cues beats the baseline (always "rest", the paper's Baseline).
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from edge import wire
from peers.runtime.loopback import PEER_ENV, Router, open_test_session, spawn_peer, stop_peer
from tests.test_calibration_peers import KEYS, Collector, _cli, _flags

TASKS = ["0", "3", "9"]  # medium wrap / bottle, lateral / cup, tripod / bottle (seated)


def _protocol(ep: str, repetitions: int, *wait: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "peers.cli", "protocol", *_flags(ep), "--tasks", *TASKS,
                           "--repetitions", str(repetitions), "--grasp-s", "3", "--rest-s", "3", "--pause-s", "1",
                           "--lead-in-s", "2", "--wait-for", "armband", "glasses", "fusion", *wait, "--json"],
                          capture_output=True, text=True, env=PEER_ENV, timeout=300)


def _truth(cues: list[wire.ProtocolCue], t: np.ndarray) -> np.ndarray:
    """Stimulus grasp at local times ``t`` from the cues (phase start to the next cue), -1 outside."""
    cues = sorted(cues, key=lambda c: c.t)
    starts = np.array([c.t for c in cues])
    grasp = np.array([c.grasp if c.phase == "grasp" else 0 for c in cues])
    i = np.searchsorted(starts, t, side="right") - 1
    out = np.where(i >= 0, grasp[np.clip(i, 0, None)], -1)
    out[(i >= len(cues) - 1)] = -1  # after the end cue
    return out


@pytest.mark.slow
def test_calibration_day_end_to_end(tmp_path):
    from peers.runtime.model_files import save_model
    from peers.runtime.training import train_recording
    from sim_sources import generate_subject

    generic = save_model(train_recording(generate_subject("S900", seed=7, tasks=(0, 3, 9), repetitions=2),
                                         "small", vision=False), tmp_path / "generic.npz")
    session_dir = tmp_path / "S001-day1"
    with Router() as router:
        ep = router.endpoint
        opts = ["--driver", "subject", "--driver-opt", f"connect={ep}", "--driver-opt", "grasp_s=3"]
        procs = {"armband": spawn_peer("armband", *opts, endpoint=ep),
                 "glasses": spawn_peer("glasses", *opts, "--frames", "query", endpoint=ep),
                 "fusion": spawn_peer("fusion", "--model", str(generic), "--no-vision", "--quiet", endpoint=ep),
                 "record": spawn_peer("record", "--out", str(session_dir), "--subject", "S001", endpoint=ep)}
        watch = open_test_session(ep)
        try:
            grasps = Collector(watch, KEYS.grasp, wire.decode_grasp)
            cues = Collector(watch, KEYS.cue, wire.decode_cue)
            calib = _protocol(ep, 3, "recorder")
            assert calib.returncode == 0, calib.stderr
            assert stop_peer(procs.pop("record")) == 0
            trained = _cli("train", "--data", str(session_dir), "--out", str(tmp_path / "S001.npz"), "--grid", "small",
                           "--no-vision", "--json", timeout=600)
            assert trained.returncode == 0, trained.stderr
            summary = json.loads(trained.stdout)
            new_id = summary["model_id"]
            inspect = json.loads(_cli("inspect", "--model", str(tmp_path / "S001.npz"), "--json").stdout)
            assert inspect["model_id"] == new_id and inspect["subject"] == "S001" and inspect["grid"] == "small"
            assert inspect["cv_accuracy"] > 0.5 and inspect["cues"] == ["emg"]
            pushed = _cli("push-model", str(tmp_path / "S001.npz"), *_flags(ep))
            assert pushed.returncode == 0 and pushed.stdout.strip() == f"accepted {new_id}", pushed.stderr
            n_before = len(cues.snapshot())
            evaluation = _protocol(ep, 1)
            assert evaluation.returncode == 0, evaluation.stderr
        finally:
            watch.close()
            for p in procs.values():
                stop_peer(p)
    eval_cues = [m for _, m in cues.snapshot()[n_before:]]
    cmds = [m for _, m in grasps.snapshot() if "local" in m.source_t]
    t = np.array([m.source_t["local"] for m in cmds])
    in_eval = (t >= min(c.t for c in eval_cues)) & (t < max(c.t for c in eval_cues))
    assert in_eval.sum() > 1000
    assert {cmds[i].model_id for i in np.flatnonzero(in_eval)} == {new_id}  # every command carries the new id
    truth = _truth(eval_cues, t[in_eval])
    pred = np.array([cmds[i].grasp for i in np.flatnonzero(in_eval)])
    ok = truth >= 0
    accuracy = float(np.mean(pred[ok] == truth[ok]))
    baseline = float(np.mean(truth[ok] == 0))
    print(f"live accuracy {accuracy:.3f} vs baseline (always rest) {baseline:.3f}")
    assert accuracy > baseline + 0.1
