"""Calibration day, pure parts: protocol runner, cue-derived labels (bad input included), model ids, the
closed-loop subject's response to cues."""

from __future__ import annotations

import json

import numpy as np
import pytest

from edge.cue_labels import excluded_mask, labels_from_cues
from edge.protocol import ProtocolError, ProtocolRunner, ProtocolSpec, plan_steps, planned_duration
from edge.taxonomy import protocol_tasks
from edge.wire import decode_cue, encode_cue

SPEC = ProtocolSpec(tasks=(0, 9), repetitions=2, grasp_s=1.0, rest_s=1.0, block_pause_s=0.5, lead_in_s=0.5)
FS = 100.0


def _run(runner: ProtocolRunner, events: dict[float, str], t_end: float = 100.0, dt: float = 0.01):
    """Drive the runner at ``dt`` steps; ``events`` maps a time to a keyboard event."""
    cues = runner.start(0.0)
    for t in np.arange(dt, t_end, dt):
        t = round(float(t), 6)
        if t in events:
            cues += getattr(runner, events[t])(t)
        cues += runner.poll(t)
        if runner.finished:
            break
    return cues


def _records(cues, delay=0.001, offset=0.0):
    """Cues as a recorder receives them: receive time = protocol time + offset + delay."""
    return [(c.t + offset + delay, c) for c in cues]


def test_default_protocol_is_the_papers():
    spec = ProtocolSpec()
    assert len(spec.task_list) == len(protocol_tasks()) == 75 and spec.repetitions == 4
    assert (spec.grasp_s, spec.rest_s) == (4.5, 3.5)  # 4-5 s grasp, 3-4 s rest: ~8 s per repetition
    assert 40 * 60 < planned_duration(spec) < 45 * 60
    steps = plan_steps(SPEC)
    assert [s.phase for s in steps] == ["rest"] + ["grasp", "rest"] * 4
    assert steps[0].task == 0 and steps[0].repetition == 1  # the rest announces the next movement
    assert steps[4].duration == pytest.approx(1.5)  # block pause after a task's last repetition


def test_protocol_spec_errors(tmp_path):
    with pytest.raises(ProtocolError, match="task indices"):
        ProtocolSpec(tasks=(0, 99))
    with pytest.raises(ProtocolError, match="repetitions"):
        ProtocolSpec(repetitions=0)
    (tmp_path / "p.json").write_text(json.dumps({"tasks": [1, 2], "grasp_s": 2.0, "oops": 1}))
    with pytest.raises(ProtocolError, match="unknown field"):
        ProtocolSpec.from_file(tmp_path / "p.json")
    (tmp_path / "p.json").write_text(json.dumps({"tasks": [1, 2], "grasp_s": 2.0}))
    assert ProtocolSpec.from_file(tmp_path / "p.json").tasks == (1, 2)


def test_runner_cues_and_keyboard_events():
    cues = _run(ProtocolRunner(SPEC), {2.2: "pause", 3.0: "resume", 3.1: "skip"})
    assert [c.seq for c in cues] == list(range(len(cues)))
    assert cues[-1].phase == "end" and cues[-1].event == "end"
    events = [c.event for c in cues]
    assert events.count("pause") == events.count("resume") == events.count("skip") == 1
    pause = cues[events.index("pause")]
    assert pause.phase == "rest" and pause.duration == 0 and pause.t == pytest.approx(2.2)
    for c in cues:  # every cue survives the wire
        assert decode_cue(encode_cue(c)) == c
    aborted = _run(ProtocolRunner(SPEC), {1.2: "abort"})
    assert aborted[-1].event == "abort" and aborted[-1].phase == "end" and aborted[-1].t == pytest.approx(1.2)


def _session(cues, t0=-2.0, t1=None, **kw):
    t1 = t1 if t1 is not None else max(c.t for c in cues) + 2.0
    emg_t = np.arange(t0, t1, 1.0 / FS)
    return emg_t, labels_from_cues(_records(cues, **kw), emg_t)


def test_labels_follow_the_cues():
    cues = _run(ProtocolRunner(SPEC), {})
    emg_t, cl = _session(cues)
    grasps = [c for c in cues if c.phase == "grasp"]
    assert len(cl.movements) == 4
    for m, c in zip(cl.movements, grasps, strict=True):
        assert m.grasp == c.grasp and m.repetition == c.repetition
        assert m.stimulus_start == pytest.approx(c.t + 0.001)  # offset = min delay (1 ms here)
        inside = (emg_t >= m.stimulus_start + 0.02) & (emg_t < m.stimulus_end - 0.02)
        assert np.all(cl.labels.grasp[inside] == c.grasp) and np.all(cl.labels.repetition[inside] == c.repetition)
    assert cl.counts == {"outside": 2} and cl.summary()["excluded_s"] == 0


def test_aborted_session_is_labelled_up_to_the_abort():
    cues = _run(ProtocolRunner(SPEC), {5.3: "abort"})  # during the 3rd grasp (5.0-6.0 s)
    emg_t, cl = _session(cues, t1=10.0)
    assert len(cl.movements) == 2 and cl.counts.get("interrupted") == 1
    assert np.all(cl.labels.grasp[emg_t > 5.0] == 0)
    assert excluded_mask(np.array([5.2, 7.0]), cl.spans).all()  # interrupted grasp, then after the end


def test_bad_input_spans_are_marked_never_mislabelled():
    cues = _run(ProtocolRunner(SPEC), {2.2: "pause", 3.0: "resume"})
    # cues while the recorder was down: seq 3..4 never arrived
    gap = [c for c in cues if c.seq not in (3, 4)]
    emg_t, cl = _session(gap)
    assert cl.counts.get("missing_cues") == 1
    # recorder started mid-protocol: the first cues are missing
    late = [c for c in cues if c.seq >= 3]
    _, cl2 = _session(late)
    assert cl2.counts.get("missed_start") == 1
    # the protocol restarted: a new run begins before the old one ended
    first = [c for c in _run(ProtocolRunner(SPEC, run_id="a"), {}) if c.t < 2.0]
    second = _run(ProtocolRunner(SPEC, run_id="b"), {})
    second = [type(c)(**{**c.__dict__, "t": c.t + 2.0}) for c in second]
    _, cl3 = _session(first + second)
    assert cl3.counts.get("protocol_restart") == 1 and cl3.runs == ["a", "b"]
    assert len(cl3.movements) == 4 + 1  # run a's one complete grasp stays; its cut-short rest is excluded
    # a clock step of the protocol peer (+50 s from seq 5 on): times stay right, the phase is excluded
    stepped = [(c.t + 0.001 + (0.0 if c.seq < 5 else -50.0), type(c)(**{**c.__dict__, "t": c.t + (50.0 if c.seq >= 5
                                                                                                 else 0.0)}))
               for c in cues]
    emg_t = np.arange(-2.0, 12.0, 1.0 / FS)
    cl4 = labels_from_cues(stepped, emg_t)
    assert cl4.clock_steps == 1 and cl4.counts.get("clock_step") == 1
    ref = labels_from_cues(_records(cues), emg_t)
    for spans, labels in ((cl.spans, cl.labels), (cl2.spans, cl2.labels), (cl4.spans, cl4.labels)):
        keep = ~excluded_mask(emg_t[: len(labels.grasp)], spans)
        n = min(len(labels.grasp), len(ref.labels.grasp))
        # wherever a span is not excluded, the labels equal those of the clean session
        np.testing.assert_array_equal(labels.grasp[:n][keep[:n]], ref.labels.grasp[:n][keep[:n]])
    # a late delivery (busy recorder) is not a clock step
    delays = [0.001] * len(cues)
    delays[4] = 0.4
    cl5 = labels_from_cues([(c.t + d, c) for c, d in zip(cues, delays, strict=True)], emg_t)
    assert cl5.clock_steps == 0


def test_model_id_is_a_content_hash(tmp_path):
    from edge.model_io import ModelError, model_card
    from peers.runtime.model_files import load_model, save_model
    from tests.test_model_io import _model, _rewrite

    model, _, _ = _model()
    path = save_model(model, tmp_path / "m.npz")
    loaded = load_model(path)
    card = model_card(loaded)
    assert card["model_id"] == model.info["model_id"] and set(card) >= {"model_id", "subject", "created", "grid",
                                                                        "cv_accuracy", "cues"}
    assert card["cues"] == ["emg", "cnn"] and card["subject"] == "S1"

    def edit(a, m):
        a["main/dual"] = a["main/dual"] * 1.01

    with pytest.raises(ModelError, match="model_id"):
        load_model(_rewrite(path, tmp_path / "e.npz", edit))
    data = path.read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError, match="readable"):
        load_model(tmp_path / "t.npz")


def test_closed_loop_subject_follows_the_cues():
    from sim_sources.closed_loop import ClosedLoopSubject

    spec = ProtocolSpec(tasks=(0,), repetitions=2, grasp_s=3.0, rest_s=3.0, lead_in_s=2.0)
    cues = _run(ProtocolRunner(spec), {})
    subj = ClosedLoopSubject("S001", seed=3, emg_fs=2000.0, grasp_s=3.0)
    subj.rest(-5.0)
    for c in cues:
        subj.on_cue(c, c.t)
    assert subj.counts["kept"] == 2  # grasp cues came when the rest cues announced them
    fs = 2000.0
    t = np.arange(-1.0, 12.0, 1.0 / fs)
    emg = subj.emg(t[0], len(t))
    rms = np.sqrt(np.convolve((emg ** 2).mean(1), np.ones(200) / 200, "same"))
    for c in (c for c in cues if c.phase == "grasp"):
        before = rms[(t > c.t - 0.6) & (t < c.t)].mean()
        during = rms[(t > c.t + 1.0) & (t < c.t + c.duration)].mean()
        assert during > 10 * before  # activity after the cue (reaction delay), rest before
        onset = t[np.argmax((t > c.t) & (rms > 5 * before))]
        assert 0.1 < onset - c.t < 1.2
    # gaze: a target fixation starts before the EMG onset (eye leads hand); the glasses driver gets the same gaze
    g = ClosedLoopSubject("S001", seed=3, emg=False, grasp_s=3.0)
    g.rest(-5.0)
    for c in cues:
        g.on_cue(c, c.t)
    tg = np.arange(0.0, 10.0, 0.01)
    np.testing.assert_array_equal(np.nan_to_num(g.gaze(tg)[0]), np.nan_to_num(subj.gaze(tg)[0]))
    video, index = g.frame_source(3.0)
    assert video.frame(index, (64, 36)).shape == (36, 64, 3)


def test_swappable_predictor_equals_a_fresh_one_and_refuses_misfits():
    """After a swap the predictor answers exactly as a fresh predictor of the new model holding the same visual
    feature (the offline twin); models that do not fit the running front end are refused with a reason."""
    from edge.online_predictor import OnlinePredictor, SwappablePredictor, swap_compatible
    from tests.test_model_io import _model

    a, emg, cnn = _model()
    b, _, _ = _model()
    b.main.dual_coef_ = b.main.dual_coef_ * -1.0  # a different model of the same shapes
    live = SwappablePredictor(OnlinePredictor(a))
    live.set_visual(cnn[0])
    prepared = live.prepare(b)
    live.set_visual(cnn[1])  # a feature arriving between prepare and swap is not lost
    live.swap(prepared)
    fresh = OnlinePredictor(b)
    fresh.set_visual(cnn[1])
    for x in emg[:5]:
        assert live.predict(x)[0] == fresh.predict(x)[0]
        np.testing.assert_allclose(live.predict(x)[1], fresh.predict(x)[1], rtol=1e-6)
    assert swap_compatible(a, b) is None
    other = _model()[0]
    other.backbone = "another-backbone"
    assert "backbone" in swap_compatible(a, other)
    other = _model()[0]
    other.cue_dims = {**other.cue_dims, "emg": 12}
    assert "EMG feature size" in swap_compatible(a, other)


def test_protocol_screen_shows_phase_countdown_and_task():
    from peers.protocol import cue_line, render_screen

    runner = ProtocolRunner(SPEC)
    cues = runner.start(0.0) + runner.poll(0.6)
    screen = render_screen(runner, 0.9, {"recorder": True})
    assert "G R A S P" in screen and "medium wrap" in screen and "0.7 s" in screen and "recorder:up" in screen
    runner.pause(1.0)
    assert "P A U S E D" in render_screen(runner, 1.2, {})
    assert "medium_wrap / bottle" in cue_line(cues[1])


def test_closed_loop_table_stays_within_a_task():
    from sim_sources.closed_loop import ClosedLoopSubject

    cues = _run(ProtocolRunner(SPEC), {})
    g = ClosedLoopSubject("S001", seed=3, emg=False, grasp_s=1.0)
    layouts = {}
    for c in cues:
        g.on_cue(c, c.t)
        if c.task >= 0 and c.phase == "rest":
            layouts.setdefault(c.task, set()).add(json.dumps(g.segments[-1].video.desc.layouts[0], default=str))
    assert all(len(v) == 1 for v in layouts.values()) and len(layouts) == 2
    assert layouts[0] != layouts[9]
