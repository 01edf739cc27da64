"""Calibration day with real processes: a recorded protocol session loads labelled, the fusion peer swaps models
live (push-model and --model-watch), bad models are refused and counted, the actuator's --expected-model, and
only the admin certificate may push models in the secure profile."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from edge import wire
from edge.keys import Keys
from peers.runtime.loopback import PEER_ENV, Router, open_test_session, spawn_peer, stop_peer, wait_for, wait_present
from peers.runtime.supervision import spawn

KEYS = Keys()


def _cli(*args: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "peers.cli", *args], capture_output=True, text=True, env=PEER_ENV,
                          timeout=timeout)


def _flags(endpoint: str) -> list[str]:
    return ["-m", "peer", "-e", endpoint, "--no-multicast-scouting", "-l", "tcp/127.0.0.1:0"]


class Collector:
    """Decoded messages of one key with their receive times (thread-safe)."""

    def __init__(self, session, key, decode) -> None:
        self.items: list[tuple[float, object]] = []
        self.lock = threading.Lock()

        def cb(sample):
            try:
                msg = decode(sample.payload.to_bytes())
            except wire.WireError:
                return
            with self.lock:
                self.items.append((time.monotonic(), msg))

        self.sub = session.declare_subscriber(key, cb)

    def snapshot(self):
        with self.lock:
            return list(self.items)


@pytest.fixture(scope="module")
def models(tmp_path_factory):
    """A short synthetic recording and two EMG-only models of it (different repetitions: different ids)."""
    from peers.runtime.model_files import save_model
    from peers.runtime.training import train_recording
    from sim_sources import generate_subject, save_recording

    d = tmp_path_factory.mktemp("calib")
    rec = generate_subject("S001", seed=1, emg_fs=2000.0, tasks=(0, 9), repetitions=3)
    save_recording(rec, d / "rec")
    a = save_model(train_recording(rec, "small", vision=False, repetitions=[1, 2]), d / "a.npz")
    b = save_model(train_recording(rec, "small", vision=False, repetitions=[2, 3]), d / "b.npz")
    return d, a, b


def _model_id(path) -> str:
    from peers.runtime.model_files import load_model

    return load_model(path).info["model_id"]


def test_live_model_swap_push_watch_and_bad_models(models, tmp_path):
    from tests.test_model_io import _model

    d, a, b = models
    id_a, id_b = _model_id(a), _model_id(b)
    assert id_a != id_b
    live = tmp_path / "live.npz"
    shutil.copy(a, live)
    wrong = tmp_path / "wrong_shape.npz"
    from peers.runtime.model_files import save_model

    save_model(_model()[0], wrong)  # a valid model file of 8-d EMG features: the running front end makes 48
    (tmp_path / "corrupt.npz").write_bytes(os.urandom(5000))
    (tmp_path / "truncated.npz").write_bytes(b.read_bytes()[: b.stat().st_size // 2])
    with Router() as router:
        ep = router.endpoint
        err = open(tmp_path / "fusion.err", "w")
        fusion = spawn_peer("fusion", "--model", str(live), "--model-watch", "--model-watch-interval", "0.2",
                            "--no-vision", "--json", endpoint=ep, stderr=err)
        session = open_test_session(ep)
        try:
            grasps = Collector(session, KEYS.grasp, wire.decode_grasp)
            health = Collector(session, KEYS.health("fusion"), wire.decode_health)
            wait_present(session, "fusion", 60, KEYS)
            arm = spawn_peer("armband", "--data", str(d / "rec"), "--duration", "40", endpoint=ep)
            wait_for(lambda: len(grasps.snapshot()) > 100, 30, what="commands")
            assert {m.model_id for _, m in grasps.snapshot()} == {id_a}
            pushed = _cli("push-model", str(b), *_flags(ep))
            assert pushed.returncode == 0 and pushed.stdout.strip() == f"accepted {id_b}", pushed.stderr
            n_swap = len(grasps.snapshot())
            for bad, why in ((tmp_path / "corrupt.npz", "readable"), (tmp_path / "truncated.npz", "readable"),
                             (wrong, "EMG feature size")):
                out = _cli("push-model", str(bad), "--no-check", "--json", *_flags(ep))
                answer = json.loads(out.stdout)
                assert out.returncode == 1 and not answer["accepted"] and why in answer["reason"], out.stdout
                assert answer["model_id"] == id_b  # the old model stays
            # a bad file is refused by push-model itself before sending (an unusable file: exit 1)
            assert _cli("push-model", str(tmp_path / "corrupt.npz"), *_flags(ep)).returncode == 1
            wait_for(lambda: len(grasps.snapshot()) > n_swap + 100, 20, what="commands after the swap")
            # --model-watch: the file replaced atomically -> back to model A, no restart
            tmp = tmp_path / "live.tmp"
            shutil.copy(a, tmp)
            os.replace(tmp, live)
            wait_for(lambda: grasps.snapshot()[-1][1].model_id == id_a, 10, what="watched model")
            n_watched = len(grasps.snapshot())
            wait_for(lambda: len(grasps.snapshot()) >= n_watched + 50, 20, what="commands after the reload")
            items = grasps.snapshot()
            ids = [m.model_id for _, m in items]
            seqs = np.array([m.seq for _, m in items])
            first_b = ids.index(id_b)
            assert set(ids[first_b:ids.index(id_a, first_b)]) == {id_b}  # B from its swap to the watched reload
            assert np.all(np.diff(seqs) == 1), "commands lost across the swaps"
            last = wait_for(lambda: [m for _, m in health.snapshot() if m.counters.get("model.accepted", 0) >= 2],
                            5, what="health")[-1]
            assert last.counters["model.accepted"] == 2 and last.counters["model.refused"] == 3
            assert json.loads(last.message)["model_id"] == id_a
        finally:
            session.close()
            stop_peer(arm)
            assert stop_peer(fusion) == 0
        summary = json.loads(fusion.stdout.read().strip().splitlines()[-1])
        assert summary["models"] == {"accepted": 2, "refused": 3} and summary["model_id"] == id_a



def _recorded_cues(out) -> list:
    """The protocol cues in the recorder's ``events.log`` so far (each record is one ``os.write``)."""
    from peers.recorder import read_event_log

    path = out / "events.log"
    return [wire.decode_cue(p) for _, k, p in read_event_log(path) if k == KEYS.cue] if path.exists() else []

def test_recorded_protocol_session_loads_labelled(tmp_path):
    """Router, closed-loop armband and glasses, recorder started after the protocol (missed start), the protocol
    restarted mid-way: the session loads labelled (gaze recorded too), the affected spans marked, counted and left
    out of training."""
    from edge.cue_labels import excluded_mask
    from sim_sources import load_recording

    out = tmp_path / "session"
    short = ["--tasks", "0", "9", "--repetitions", "1", "--grasp-s", "1.5", "--rest-s", "1.5", "--pause-s", "0",
             "--lead-in-s", "1", "--json"]
    with Router() as router:
        ep = router.endpoint
        arm = spawn_peer("armband", "--driver", "subject", "--driver-opt", f"connect={ep}", endpoint=ep)
        glasses = spawn_peer("glasses", "--driver", "subject", "--driver-opt", f"connect={ep}", "--driver-opt",
                             "frame_size=320x180", endpoint=ep)
        watch = open_test_session(ep)
        cues = Collector(watch, KEYS.cue, wire.decode_cue)
        first = spawn_peer("protocol", *short, "--wait-for", "armband", endpoint=ep)
        rec = None
        try:
            wait_for(lambda: len(cues.snapshot()) >= 2, 60, what="first cues")  # the recorder misses them
            rec = spawn_peer("record", "--out", str(out), "--json", endpoint=ep)
            wait_for(lambda: os.path.exists(out / "meta.json"), 20, what="recorder")
            # the recorder has written a cue of the first run: the second starts on a recorded first
            wait_for(lambda: _recorded_cues(out), 30, what="a cue of the first run recorded")
            stop_peer(first, timeout=10)  # interrupted: publishes an abort
            # restarted on a machine whose clock is 50 s ahead: the new run's cue times map through their own offset
            second = _cli("protocol", *short, *_flags(ep), "--wait-for", "recorder", "armband", "--clock-offset", "50",
                          timeout=60)
            assert second.returncode == 0, second.stderr
            last = cues.snapshot()[-1][1]  # the second run's last cue, recorded before the recorder stops
            wait_for(lambda: last in _recorded_cues(out), 20, what="the last cue recorded")
            from peers.glasses import fetch_frame
            from sim_sources.replay import decode_jpeg

            frame = fetch_frame(watch, KEYS.frame_query, time.monotonic() - 0.2, "before")
            assert decode_jpeg(frame.jpeg).shape == (180, 320, 3)  # the subject's scene, served by the glasses
        finally:
            watch.close()
            if rec is not None:
                stop_peer(rec)
            stop_peer(first)
            stop_peer(arm)
            stop_peer(glasses)
    session = load_recording(out)
    assert len(session.gaze_t) > 100 and session.gaze_valid.mean() > 0.5
    cl = session.meta["cue_labels"]
    assert len(cl["runs"]) == 2
    assert cl["excluded_spans"].get("missed_start") == 1
    assert cl["excluded_spans"].get("interrupted", 0) + cl["excluded_spans"].get("paused", 0) \
        + cl["excluded_spans"].get("protocol_restart", 0) <= 2
    # on one host every clock is CLOCK_MONOTONIC: the EMG-axis movement times equal the cues' own times
    runs = list(dict.fromkeys(c.run_id for _, c in cues.snapshot()))
    observed = [(c.t - (50.0 if c.run_id == runs[-1] else 0.0), c) for _, c in cues.snapshot() if c.phase == "grasp"]
    for m in session.movements:
        t_cue, nearest = min(observed, key=lambda tc: abs(tc[0] - m.stimulus_start))
        assert (nearest.grasp, nearest.repetition) == (m.grasp, m.repetition)
        assert abs(t_cue - m.stimulus_start) < 0.05
    grasp_ids = {m.grasp for m in session.movements}
    assert grasp_ids >= {1, 4}  # the second run's two movements (medium wrap, tripod) are complete
    spans = session.meta["excluded_spans"]
    keep = ~excluded_mask(session.emg_t, spans)
    labelled = session.labels.grasp > 0
    assert labelled.any() and not (labelled & ~keep).any()  # never a grasp label inside an excluded span
    # the inspect command reports it
    info = json.loads(_cli("inspect", "--data", str(out), "--json").stdout)
    assert info["cue_labels"]["runs"] == cl["runs"] and info["movements"] == len(session.movements)


@pytest.mark.slow  # ~30 s: a TLS deployment with router, fusion, actuator, armband
def test_secure_push_only_by_admin_and_the_actuator_expects_the_new_model(models, tmp_path):
    """Only the admin certificate may push models; the actuator (``--expected-model B``) rejects, counted, the
    signed commands of model A and obeys those of B once B was pushed."""
    from tests.secure_util import SecureRouter, make_deployment, open_device, spawn_secure

    _, a, b = models
    id_b = _model_id(b)
    dep = make_deployment(tmp_path / "dep", devices=("router", "fusion", "monitor", "admin", "actuator", "armband"))
    act_dir = dep.out / "actuator"
    keys = Keys(user="alice")
    with SecureRouter(dep):
        procs = [spawn_secure(dep, "actuator", "actuator", "--verify-cert", str(act_dir / "fusion-cert.pem"),
                              "--ca", str(act_dir / "ca.pem"), "--expected-model", id_b),
                 spawn_secure(dep, "fusion", "fusion", "--model", str(a), "--no-vision", "--quiet", "--sign-key",
                              str(dep.out / "fusion" / "key.pem")),
                 spawn_secure(dep, "armband", "armband", "--driver", "replay_fixtures:armband",
                              GG_TEST_DURATION="120")]
        monitor = open_device(dep, "monitor")
        try:
            health = Collector(monitor, keys.health("actuator"), wire.decode_health)

            def counters():
                items = health.snapshot()
                return items[-1][1].counters if items else {}

            wait_for(lambda: counters().get("rejected.grasp", 0) > 50, 60, interval=0.2, what="rejected commands")
            assert counters().get("received.grasp", 0) == 0  # model A's commands: wrong model, never obeyed
            denied = _cli("push-model", str(b), "-c", str(dep.config_path("monitor")), "--user", "alice",
                          "--timeout", "3")
            assert denied.returncode == 1 and "no answer" in denied.stderr  # the access rules dropped the query
            ok = _cli("push-model", str(b), "-c", str(dep.config_path("admin")), "--user", "alice", "--timeout", "10")
            assert ok.returncode == 0 and ok.stdout.strip() == f"accepted {id_b}", ok.stderr
            wait_for(lambda: counters().get("received.grasp", 0) > 50, 10, interval=0.2, what="obeyed commands")
        finally:
            monitor.close()
            for p in procs:
                stop_peer(p)


def test_protocol_peer_keyboard_file_and_usage_errors(tmp_path):
    """Pause / resume / skip / abort from the keyboard (lines on a pipe), each published as a cue; the clock
    queryable and presence; a protocol file; a bad option is one line and exit 2."""
    (tmp_path / "p.json").write_text(json.dumps({"tasks": [0, 9], "repetitions": 2, "grasp_s": 1.0, "rest_s": 1.0,
                                                 "lead_in_s": 0.5, "block_pause_s": 0.0}))
    bad = _cli("protocol", "--tasks", "99", "-m", "peer", "--no-multicast-scouting")
    assert bad.returncode == 2 and bad.stderr.count("\n") == 1 and "task indices" in bad.stderr
    with Router() as router:
        ep = router.endpoint
        watch = open_test_session(ep)
        cues = Collector(watch, KEYS.cue, wire.decode_cue)
        proc = spawn(["protocol", *_flags(ep), "--protocol", str(tmp_path / "p.json"), "--grasp-s", "2", "--json"],
                     env=PEER_ENV, stdin=subprocess.PIPE)
        try:
            wait_for(lambda: len(cues.snapshot()) >= 1, 30, what="first cue")
            probe = wire.encode_clock_probe(wire.ClockProbe(1, time.monotonic()))
            replies = list(watch.get(KEYS.clock("protocol"), payload=probe, timeout=2.0))
            assert replies and replies[0].ok is not None
            wait_present(watch, "protocol", 10, KEYS)
            for word in ("pause", "resume", "skip", "abort"):
                proc.stdin.write(word + "\n")
                proc.stdin.flush()
                n = len(cues.snapshot())
                wait_for(lambda n=n: len(cues.snapshot()) > n, 10, what=f"cue after {word}")
            out, _ = proc.communicate(timeout=20)
        finally:
            watch.close()
            if proc.poll() is None:
                stop_peer(proc)
    events = [m.event for _, m in cues.snapshot()]
    assert "pause" in events and "resume" in events and "skip" in events and events[-1] == "abort"
    grasps = [m for _, m in cues.snapshot() if m.phase == "grasp"]
    assert all(m.duration == 2.0 for m in grasps)  # the command line overrides the file
    summary = json.loads(out.strip().splitlines()[-1])
    assert summary["aborted"] and summary["pause"] == 1 and summary["skip"] == 1 and proc.returncode == 0
