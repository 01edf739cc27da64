"""Unsupervised adaptation (edge.adaptation): the pseudo-label rule, the rate and flood bounds, the guard refusing a
deliberately wrong update and keeping a good one, determinism; the model file's held-back set."""

from __future__ import annotations

import numpy as np
import pytest

from edge.adaptation import (
    AdaptationError,
    AdaptationParams,
    Adapter,
    ModelUpdater,
    guard,
    guard_set,
    holdout_accuracy,
    pseudo_label,
)
from edge.kernels import CueKernel
from edge.krls import KRLSClassifier
from edge.model_io import GraspModel, HeldBack, ModelError, load_model_bytes, model_bytes
from edge.online_predictor import OnlinePredictor

CLASSES = np.array([0, 2, 4])  # rest and two grasps


def _data(rng, n, shift=0.0, gain=1.0):
    """Raw rows of the 3 classes: 8-d EMG (volts-like scale; the class sets the level) and one object feature per
    grasp class (rest holds the last grasp's object: its feature says nothing about rest)."""
    y = CLASSES[rng.integers(0, 3, n)]
    emg = (np.abs(rng.normal(size=(n, 8)) * 0.6 + y[:, None] + shift) * 1e-3 * gain).astype(np.float32)
    objects = np.array([[1.0, 0, 0, 0], [0, 1.0, 0, 0]], np.float32)
    held = np.where(y == 0, rng.integers(0, 2, n), (y // 2) - 1)
    return emg, y, objects, held


def _model(seed=0, n=240, holdout=True) -> GraspModel:
    rng = np.random.default_rng(seed)
    emg, y, objects, held = _data(rng, n)
    scales = {"emg": 1e3, "cnn": 1.0}
    X = {"emg": emg * 1e3, "cnn": objects[held]}
    main = KRLSClassifier([CueKernel("emg", "chi2", 0.5, 0.7), CueKernel("cnn", "rbf", 0.5, 0.3)], lam=2.0**-8)
    fallback = KRLSClassifier([CueKernel("emg", "chi2", 0.5, 1.0)], lam=2.0**-8)
    main.fit(X, y)
    fallback.fit({"emg": X["emg"]}, y)
    hb = None
    if holdout:
        e, yh, obj, hh = _data(np.random.default_rng(seed + 100), 90)
        hb = HeldBack(e, yh, hh, obj)
    return GraspModel(main, fallback, CLASSES, ["rest", "lateral", "tripod"], {"emg": 8, "cnn": 4}, scales,
                      {"sampling": {"test_step_s": 0.01, "train_step_s": 0.1}}, "test-backbone", {"subject": "S1"},
                      holdout=hb)


def test_params_validation_and_options():
    p = AdaptationParams().with_options({"margin": "0.5", "min_rows": "20", "budget": "none"})
    assert p.margin == 0.5 and p.min_rows == 20 and p.budget is None and p.source == "vision"
    for bad in ({"nope": "1"}, {"margin": "x"}, {"margin": "-1"}, {"min_rows": "0"}, {"source": "confidence"}):
        with pytest.raises(AdaptationError):
            AdaptationParams().with_options(bad)
    with pytest.raises(AdaptationError, match="source"):
        AdaptationParams(source="emg")
    with pytest.raises(AdaptationError, match="max_pending"):
        AdaptationParams(min_rows=50, max_pending=10)


def test_pseudo_label_rule():
    vision = AdaptationParams("vision", margin=1.0, vision_margin=0.0)
    conf = AdaptationParams("confidence", margin=1.0)
    sure_grasp = np.array([-1.0, 0.9, -0.9])  # EMG says 2 with margin 1.8
    unsure_grasp = np.array([-0.2, 0.3, 0.0])  # EMG says 2 with margin 0.3
    sure_rest = np.array([1.0, -0.8, -1.0])
    obj_2, obj_4 = np.array([0.5, 0.4, -0.3]), np.array([0.6, -0.2, 0.1])  # visual term: best grasp 2 / 4
    # rest: EMG confidence in both sources (vision has no opinion about rest), even with a feature held
    assert pseudo_label(vision, CLASSES, sure_rest, True, obj_4) == (0, "rest")
    assert pseudo_label(conf, CLASSES, sure_rest, False) == (0, "rest")
    assert pseudo_label(vision, CLASSES, np.array([0.2, 0.1, -1]), True, obj_2) == (None, "low_margin")
    # confidence: the margin alone
    assert pseudo_label(conf, CLASSES, sure_grasp, False) == (2, "confident")
    assert pseudo_label(conf, CLASSES, unsure_grasp, True, obj_2) == (None, "low_margin")
    # vision: agreement of the object's grasp (rest excluded from its opinion) with the EMG decision
    assert pseudo_label(vision, CLASSES, unsure_grasp, True, obj_2) == (2, "vision")
    assert pseudo_label(vision, CLASSES, sure_grasp, True, obj_4) == (None, "disagree")
    assert pseudo_label(vision, CLASSES, sure_grasp, False, None) == (None, "no_fixation")
    # without the visual term the main (EMG+CNN) scores stand in
    assert pseudo_label(vision, CLASSES, unsure_grasp, True, None, obj_2) == (2, "vision")
    strict = AdaptationParams("vision", vision_margin=0.5)
    assert pseudo_label(strict, CLASSES, unsure_grasp, True, obj_2) == (None, "low_margin")


def test_step_rate_and_flood_bounds_are_counted():
    emg = np.ones(8, np.float32)
    sure = np.array([-1.0, 1.0, -1.0])
    a = Adapter(AdaptationParams("confidence", step_s=0.1, min_rows=5, max_rows_per_min=30, max_pending=1000),
                CLASSES)
    out = [a.offer(i * 0.01, emg, None, sure)[0] for i in range(100)]  # 1 s of ticks: one row per 100 ms
    assert out.count("accepted") == 10 and out.count("not_due") == 90
    assert a.ready() and a.pending == 10
    # rate: at most 30 rows in any 60 s; after the window slides, rows are accepted again
    out = [a.offer(1.0 + i * 0.1, emg, None, sure)[0] for i in range(100)]
    assert out.count("accepted") == 20 and out.count("refused_rate") == 80
    assert a.offer(61.5, emg, None, sure)[0] == "accepted"
    batch = a.take()
    assert len(batch) == 31 and a.pending == 0 and not a.ready() and set(batch.grasp) == {2}
    assert a.snapshot()["taken"] == 31 and a.counters.refused_rate == 80
    # flood: an updater that never takes: beyond max_pending every new row is refused and counted
    f = Adapter(AdaptationParams("confidence", min_rows=5, max_pending=8, max_rows_per_min=10**6), CLASSES)
    outs = [f.offer(i * 0.1, emg, None, sure)[0] for i in range(50)]
    assert outs.count("accepted") == 8 and outs.count("refused_flood") == 42 and f.pending == 8
    assert f.snapshot()["refused_flood"] == 42
    # a tick without a label is counted by reason
    assert f.offer(10.0, emg, None, np.array([0.0, 0.1, 0.0]))[0] == "no_label:low_margin"
    assert f.counters.by_reason["low_margin"] == 1


def test_batch_holds_the_visual_rows_for_the_main_classifier():
    a = Adapter(AdaptationParams("vision", min_rows=2, vision_margin=0.0), CLASSES)
    feat = np.array([0, 1.0, 0, 0], np.float32)
    a.offer(0.0, np.ones(8), feat, np.array([-1.0, -0.2, 0.1]), np.array([0.0, -0.5, 0.7]))
    a.offer(0.1, np.ones(8), None, np.array([1.0, -1.0, -1.0]))
    b = a.take()
    assert b.grasp.tolist() == [4, 0] and b.visual_index.tolist() == [0, -1]
    np.testing.assert_array_equal(b.visual_table, feat[None])


def _stream(model: GraspModel, adapter: Adapter, emg, held, objects):
    """Offer rows as the fusion peer does: the predictor's visual term and its EMG-only opinion."""
    p = OnlinePredictor(model)
    for i, (x, h) in enumerate(zip(emg, held, strict=True)):
        p.set_visual(objects[h])
        adapter.offer(i * 0.1, x, objects[h], p.emg_only_scores(x[None])[0], p.visual_scores)


def test_guard_refuses_a_wrong_update_and_keeps_a_good_one():
    model = load_model_bytes(model_bytes(_model()))  # with a model id
    params = AdaptationParams("vision", min_rows=20, max_pending=2000, max_rows_per_min=10**6, guard_tolerance=1.0)
    updater = ModelUpdater(model, params)
    assert updater.guard_kind == "held_back" and updater.accuracy > 90
    n0 = model.fallback.dual_coef_.shape[0]
    # a good batch: drifted EMG (gain 1.3), vision-confirmed labels
    emg, y, objects, held = _data(np.random.default_rng(3), 200, gain=1.3)
    a = Adapter(params, CLASSES)
    _stream(model, a, emg, held, objects)
    batch = a.take()
    truth = y[np.rint(batch.t / 0.1).astype(int)]
    assert len(batch) > 50 and np.mean(batch.grasp == truth) > 0.9  # vision-confirmed pseudo-labels are right
    good = updater.update(batch)
    assert good.accepted, good.reason
    assert good.model.info["parent_model_id"] == model.info["model_id"]
    assert good.model.fallback.dual_coef_.shape[0] == n0 + len(batch)
    assert updater.counters.updates == 1 and good.model.info["adaptation"][-1]["rows"] == len(batch)
    running = updater.model
    # a deliberately wrong batch: the calibration's own rows with their labels rotated (0 -> 2 -> 4 -> 0), twice
    emg_w, y_w, objects_w, held_w = _data(np.random.default_rng(0), 240)
    wrong = Adapter(params, CLASSES)
    for i in range(2 * len(emg_w)):
        j = i % len(emg_w)
        scores = -np.ones(3)
        scores[(list(CLASSES).index(y_w[j]) + 1) % 3] = 1.0  # a confident, wrong EMG opinion
        vis = np.zeros(3)
        vis[(list(CLASSES).index(y_w[j]) + 1) % 3] = 1.0
        wrong.offer(100.0 + i * 0.1, emg_w[j], objects_w[held_w[j]], scores, vis)
    bad = updater.update(wrong.take())
    assert not bad.accepted and bad.guard is not None and bad.guard.new < bad.guard.old - 1.0, bad.reason
    assert "refused by the guard" in bad.reason and updater.counters.refused_by_guard == 1
    # the running model and the update state are unchanged: the next good batch updates from the kept model
    assert updater.model is running
    again = updater.update(batch)
    assert again.accepted and again.model.fallback.dual_coef_.shape[0] == n0 + 2 * len(batch)
    # an update that cannot be done (a class the model lacks) is refused, counted, state unchanged
    batch.grasp[:] = 9
    err = updater.update(batch)
    assert not err.accepted and err.guard is None and updater.counters.update_errors == 1
    assert updater.model is again.model


def test_determinism():
    def run():
        model = _model()
        params = AdaptationParams("vision", min_rows=20, max_pending=2000, max_rows_per_min=10**6)
        a = Adapter(params, CLASSES)
        emg, _, objects, held = _data(np.random.default_rng(3), 150, gain=1.2)
        _stream(model, a, emg, held, objects)
        out = ModelUpdater(model, params).update(a.take())
        return a.snapshot(), out.model.fallback.dual_coef_, model_bytes(out.model)

    (s1, c1, b1), (s2, c2, b2) = run(), run()
    assert s1 == s2
    np.testing.assert_array_equal(c1, c2)
    m1, m2 = load_model_bytes(b1), load_model_bytes(b2)
    np.testing.assert_array_equal(m1.main.dual_coef_, m2.main.dual_coef_)


def test_guard_set_without_held_back_rows_uses_the_training_rows():
    model = _model(holdout=False)
    updater = ModelUpdater(model, AdaptationParams("confidence"))
    assert updater.guard_kind == "training_rows" and len(updater.held) == model.fallback.dual_coef_.shape[0]
    held, kind = guard_set(model, updater.recalibrator)
    assert kind == "training_rows" and held.visual_index.max() == -1
    assert holdout_accuracy(model, held) > 95  # training accuracy
    r = guard(model, model, held, 0.0)
    assert r.accepted and r.old == r.new


def test_held_back_set_round_trips_and_is_validated():
    model = _model()
    loaded = load_model_bytes(model_bytes(model))
    np.testing.assert_array_equal(loaded.holdout.emg, model.holdout.emg)
    np.testing.assert_array_equal(loaded.holdout.visual_index, model.holdout.visual_index)
    assert holdout_accuracy(loaded, loaded.holdout) == holdout_accuracy(model, model.holdout)
    old = load_model_bytes(model_bytes(_model(holdout=False)))  # a file without it: holdout None
    assert old.holdout is None
    model.holdout = HeldBack(model.holdout.emg, np.full(90, 7), model.holdout.visual_index,
                             model.holdout.visual_table)
    with pytest.raises(ModelError, match="holdout labels"):
        model_bytes(model)


def test_held_back_rows_are_not_training_rows():
    from edge.datasets import SampleSet
    from edge.evaluation import held_back

    n = 2000
    tick = np.arange(n)
    rng = np.random.default_rng(0)
    table = rng.normal(size=(3, 4)).astype(np.float32)
    s = SampleSet(t=tick * 0.01, tick=tick, emg=rng.random((n, 8)).astype(np.float32), grasp=tick % 3,
                  repetition=np.ones(n, np.int64), segment=np.zeros(n, np.int64),
                  visual_index=np.where(tick < 500, -1, tick % 3), visual_table=table)
    h = held_back(s, 10, rows=50)
    assert len(h) == 50
    picked = [int(np.flatnonzero((s.emg == row).all(1))[0]) for row in h.emg]
    assert all(p % 10 == 5 for p in picked) and picked == sorted(picked)  # half a step off, in time order
    for p, k in zip(picked, h.visual_index, strict=True):
        assert (k == -1) == (p < 500)
        if k >= 0:
            np.testing.assert_array_equal(h.visual_table[k], table[p % 3])
