"""``gazegrasp fusion --adapt``: a running fusion peer (real processes on loopback) adapts its model from a replayed
synthetic session, swaps the adapted model in under a new model id whose parent is the original, keeps every
model it used by id, reports it in health, and rolls back with push-model of the kept original; usage errors."""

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
    """Day 1 of subject S001 (trained EMG-only; the file carries its held-back windows) and day 2 (another
    timeline and noise, the same anatomy)."""
    from peers.runtime.model_files import save_model
    from peers.runtime.training import train_recording
    from sim_sources import generate_subject, save_recording

    d = tmp_path_factory.mktemp("adapt")
    day1 = generate_subject("S001", seed=1, subject_seed=7, tasks=(0, 9), repetitions=3)
    day2 = generate_subject("S001", seed=2, subject_seed=7, tasks=(0, 9), repetitions=3)
    save_recording(day2, d / "day2")
    save_model(train_recording(day1, "small", vision=False), d / "day1.npz")
    return d


def test_fusion_adapts_swaps_keeps_models_and_rolls_back(sessions, tmp_path):
    from peers.runtime.model_files import load_model

    d = sessions
    original = load_model(d / "day1.npz")
    assert original.holdout is not None and len(original.holdout) > 50
    id0 = original.info["model_id"]
    store = tmp_path / "models"
    with Router() as router:
        ep = router.endpoint
        fusion = spawn_peer("fusion", "--model", str(d / "day1.npz"), "--no-vision", "--json", "--adapt", "confidence",
                            "--adapt-opt", "min_rows=30", "--adapt-opt", "margin=0.5", "--adapt-opt",
                            "guard_tolerance=5", "--adapt-dir", str(store), endpoint=ep)
        session = open_test_session(ep)
        arm = None
        try:
            grasps = Collector(session, KEYS.grasp, wire.decode_grasp)
            health = Collector(session, KEYS.health("fusion"), wire.decode_health)
            wait_present(session, "fusion", 60, KEYS)
            arm = spawn_peer("armband", "--data", str(d / "day2"), "--duration", "60", endpoint=ep)

            def adapted_ids():
                return [m.model_id for _, m in grasps.snapshot() if m.model_id != id0]

            wait_for(lambda: len(adapted_ids()) > 10, 50, what="commands of an adapted model")
            id1 = adapted_ids()[0]
            child = load_model(store / f"{id1}.npz")  # kept by id, before it was used
            assert child.info["model_id"] == id1 and child.info["parent_model_id"] == id0
            assert child.info["lineage"] == [id0] and child.info["adaptation"][0]["source"] == "confidence"
            assert child.fallback.dual_coef_.shape[0] > original.fallback.dual_coef_.shape[0]
            assert (store / f"{id0}.npz").is_file()  # the model the peer started with
            wait_for(lambda: any(h.counters.get("adapt.updates", 0) >= 1 for _, h in health.snapshot()), 10,
                     what="adaptation counters in health")
            last = [h for _, h in health.snapshot() if "adapt.updates" in h.counters][-1]
            assert last.counters["adapt.accepted"] >= 30 and last.counters["adapt.refused_flood"] == 0
            assert json.loads(last.message)["adapt"]["guard_set"] == "held_back"
            # roll back: push the kept original; commands carry its id again, and it is adapted from there
            pushed = _cli("push-model", str(store / f"{id0}.npz"), *_flags(ep))
            assert pushed.returncode == 0 and pushed.stdout.strip() == f"accepted {id0}", pushed.stderr
            n = len(grasps.snapshot())
            # 20 commands of it after the push (adaptation may swap in its next child soon after: not the last one)
            wait_for(lambda: sum(m.model_id == id0 for _, m in grasps.snapshot()[n:]) >= 20, 30,
                     what="commands of the rolled-back model")
            seqs = [m.seq for _, m in grasps.snapshot()]
            assert np.all(np.diff(seqs) == 1), "commands lost across the swaps"
        finally:
            session.close()
            if arm is not None:
                stop_peer(arm)
            code = stop_peer(fusion, timeout=30)
        out, err = fusion.communicate()
        assert code == 0, err
        summary = json.loads(out.strip().splitlines()[-1])
        assert summary["adapt"]["updates"] >= 1 and summary["models"]["accepted"] >= 2
        used = {m.model_id for _, m in grasps.snapshot()}
        kept = {p.stem for p in store.glob("*.npz")}
        assert used <= kept, "a model the peer used was not kept"
        log = [json.loads(line) for line in (store / "models.jsonl").read_text().splitlines()]
        assert log[0]["model_id"] == id0 and log[0]["source"] == "start"
        assert any(e["model_id"] == id1 and e["parent_model_id"] == id0 for e in log)


def test_adapt_usage_errors(sessions, capfd):  # capfd: the peer registers faulthandler on the real stderr
    from peers.cli import main

    model = str(sessions / "day1.npz")
    cases = [(["--adapt", "vision"], "--adapt vision needs a model with a visual cue"),
             (["--adapt", "confidence", "--adapt-opt", "nope=1"], "unknown adaptation option 'nope'"),
             (["--adapt", "confidence", "--adapt-opt", "margin"], "expected KEY=VALUE"),
             (["--adapt-opt", "margin=1"], "need --adapt")]
    for extra, text in cases:
        code = main(["fusion", "--model", model, "--no-vision", "-e", "tcp/127.0.0.1:9", *extra])
        err = capfd.readouterr().err
        assert code == 2 and text in err, (extra, code, err)
