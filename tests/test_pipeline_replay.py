"""The online pipeline object with the real stages (front end, KRLS predictor) replaying a synthetic recording:
it reproduces the offline (vectorized, paper-style) predictions exactly at zero vision latency, its result does
not depend on how the data is chunked, vision latency only delays the visual cue, and scoring works."""

from __future__ import annotations

import numpy as np
import pytest

from edge.frontend import FrontEnd, FrontEndParams, process_recording
from edge.majority_vote import MajorityVoteParams
from edge.online_evaluation import RunParams, evaluate_online, run_recording, score_run
from edge.online_predictor import OnlinePredictor
from edge.pipeline import PipelineParams

SIZE = (160, 90)


def colour_describe(frame: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """A small real visual descriptor: mean RGB of the 9x9 neighbourhood of the gaze point and of the frame."""
    h, w = frame.shape[:2]
    x, y = int(np.clip(xy[0], 0, 1) * (w - 1)), int(np.clip(xy[1], 0, 1) * (h - 1))
    patch = frame[max(y - 4, 0):y + 5, max(x - 4, 0):x + 5].reshape(-1, 3).mean(0)
    return np.concatenate([patch, frame.reshape(-1, 3).mean(0)]).astype(np.float32) / 255.0


@pytest.fixture(scope="module")
def trained(small_recording):
    """A multi-cue model trained on repetitions 1-3 with the colour descriptor as the visual cue."""
    from edge.evaluation import TrainParams, train_model
    from edge.model_selection import GridSpec

    rec = small_recording
    fixes = [f for f in process_recording(rec, FrontEndParams()).fixations if not f.ended]
    times = np.array([f.t for f in fixes])
    feats = np.array([colour_describe(rec.frame_at(f.t, SIZE), np.array([f.x, f.y])) for f in fixes])
    keep = np.r_[True, np.diff(times) > 0]
    model = train_model(rec, TrainParams(grid=GridSpec.small()), times[keep], feats[keep], backbone="colour",
                        repetitions=[1, 2, 3])
    return rec, model, times[keep], feats[keep]


def _run(rec, model, chunk_s=0.1, latency=0.0, k=1, describe=colour_describe, segments=None, commands_first=None):
    params = RunParams(chunk_s=chunk_s, vision_latency_s=latency, frame_size=SIZE,
                       pipeline=PipelineParams(vote=MajorityVoteParams(k), commands_first=commands_first))
    return run_recording(rec, OnlinePredictor(model), FrontEnd(rec.emg_fs, rec.n_channels, FrontEndParams()),
                         describe, params, segments)


def test_zero_latency_replay_equals_offline_predictions(trained):
    from edge.datasets import build_samples

    rec, model, times, feats = trained
    assert model.visual_cues == ["cnn"]
    run = _run(rec, model, segments=((0.0, 60.0),))  # causal: the first minute is the offline's first minute
    s = build_samples(rec, rec.labels, times, feats)
    s = s.take(np.flatnonzero(s.t < 60.0))
    cues = model.scale({"emg": s.emg, "cnn": s.visual_table[np.maximum(s.visual_index, 0)]})
    offline = np.where(s.has_visual, model.main.predict(cues), model.fallback.predict({"emg": cues["emg"]}))
    assert len(run.t) == len(s.t) and np.allclose(run.t, s.t)
    assert s.has_visual.any() and (~s.has_visual).any()
    assert np.array_equal(run.visual, s.has_visual)  # the feature is held from the fixation's own tick
    assert np.array_equal(run.raw, offline)
    assert run.rejected == 0


def test_commands_before_tracking_change_nothing_once_vision_takes_longer_than_a_chunk(trained):
    """The live order (a chunk's commands first, its onset/fixation tracking after) gives the same commands and
    fixations as the strict order whenever the CNN needs more than one chunk; at zero latency it can only start
    the visual cue one chunk later (why data-clock replays keep the strict order)."""
    rec, model, _, _ = trained
    part = ((0.0, 40.0),)
    strict = _run(rec, model, chunk_s=0.01, latency=0.03, segments=part, commands_first=False)
    live = _run(rec, model, chunk_s=0.01, latency=0.03, segments=part, commands_first=True)
    assert strict.visual.any()
    assert np.array_equal(strict.t, live.t) and np.array_equal(strict.raw, live.raw)
    assert np.array_equal(strict.visual, live.visual)
    assert [(f.id, f.t) for f in strict.fixations] == [(f.id, f.t) for f in live.fixations]
    z_strict = _run(rec, model, chunk_s=0.01, latency=0.0, segments=part, commands_first=False)
    z_live = _run(rec, model, chunk_s=0.01, latency=0.0, segments=part, commands_first=True)
    assert not np.any(z_live.visual & ~z_strict.visual) and z_live.visual.sum() < z_strict.visual.sum()


def test_push_size_never_changes_the_result_and_latency_only_delays_vision(trained):
    rec, model, _, _ = trained
    part = ((0.0, 45.0),)
    a = _run(rec, model, chunk_s=0.01, latency=0.25, k=5, segments=part)
    b = _run(rec, model, chunk_s=0.1, latency=0.25, k=5, segments=part)
    assert np.array_equal(a.grasp, b.grasp) and np.array_equal(a.visual, b.visual)
    zero = _run(rec, model, latency=0.0, k=5, segments=part)
    assert np.array_equal(zero.t, b.t)
    # the visual cue starts 0.25 s later after each fixation, never earlier
    assert b.visual.sum() < zero.visual.sum() and not np.any(b.visual & ~zero.visual)
    fix_t = np.array([f.t for f in b.fixations])
    first = b.t[np.argmax(b.visual)]
    assert first >= fix_t.min() + 0.25 - 1e-9
    assert np.allclose(b.vision_latency_s, 0.25)


def test_scores_and_online_vs_offline_report(trained):
    from sim_sources.replay_plan import repetition_segments

    rec, model, _, _ = trained
    held_out = repetition_segments(rec.labels.repetition, rec.emg_t, 4)  # played back to back, as in the demo
    run = _run(rec, model, segments=held_out)
    s = score_run(rec, run, repetition=4)
    assert s["n"] > 2000 and s["n"] == len(run.t)  # every command of the stretches belongs to repetition 4
    assert s["accuracy"] > s["baseline_accuracy"] + 0.2
    assert set(s["mer"]) == {"1", "3", "5", "11", "25", "50", "100", "150", "250"}
    report = evaluate_online(rec, model, colour_describe, 4,
                             lambda: FrontEnd(rec.emg_fs, rec.n_channels, FrontEndParams()),
                             RunParams(frame_size=SIZE), segments=held_out)
    assert report["offline_zero_latency"]["accuracy"] == pytest.approx(s["accuracy"])
    assert report["vision_latency_ms"]["n"] > 0 and report["vision_latency_ms"]["p50"] > 0
    assert report["online"]["visual_share"] <= report["offline_zero_latency"]["visual_share"]
    assert report["emg_only"]["visual_share"] == 0.0
    assert report["offline_realtime_factor_cached"] > 0  # measured and reported (its size is for benchmarks)
