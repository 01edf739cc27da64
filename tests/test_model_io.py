"""Model save/load round trip and its errors; the online predictor against the batch classifier."""

import io
import json
import zipfile

import numpy as np
import pytest

from edge.kernels import CueKernel
from edge.krls import KRLSClassifier
from edge.model_io import GraspModel, ModelError
from edge.online_predictor import OnlinePredictor
from peers.runtime.model_files import load_model, save_model
from tests.learning_util import one_torch_thread  # noqa: F401  (autouse fixture)


def _model(seed=0, n=60):
    rng = np.random.default_rng(seed)
    y = rng.integers(0, 3, n) * 2
    emg = np.abs(rng.normal(size=(n, 8)) + y[:, None]) * 1e-3  # volts-like scale
    fix = rng.normal(size=(5, 16))
    cnn = fix[rng.integers(0, 5, n)]  # held features repeat
    scales = {"emg": 1e3, "cnn": 2.0}
    X = {"emg": emg * scales["emg"], "cnn": cnn * scales["cnn"]}
    main = KRLSClassifier([CueKernel("emg", "chi2", 0.5, 0.7), CueKernel("cnn", "rbf", 0.01, 0.3)], lam=2.0**-8)
    fallback = KRLSClassifier([CueKernel("emg", "chi2", 0.5, 1.0)], lam=2.0**-8)
    main.fit(X, y)
    fallback.fit({"emg": X["emg"]}, y)
    model = GraspModel(main, fallback, np.array([0, 2, 4]), ["rest", "lateral", "tripod"], {"emg": 8, "cnn": 16},
                       scales, {"mdwt": {"window_s": 0.2}}, "test-backbone", {"subject": "S1"})
    return model, emg, cnn


def test_save_load_round_trip(tmp_path):
    model, emg, cnn = _model()
    path = save_model(model, tmp_path / "m.npz")
    with np.load(path, allow_pickle=False) as npz:
        assert npz["main/cnn/rows"].shape == (5, 16)  # stored as unique rows + index
    loaded = load_model(path)
    assert loaded.class_names == model.class_names and loaded.backbone == "test-backbone"
    assert loaded.cue_scales == model.cue_scales and loaded.info["subject"] == "S1"
    assert loaded.info["model_id"] == model.info["model_id"] and len(model.info["model_id"]) == 16
    raw = {"emg": emg[:10], "cnn": cnn[:10]}
    np.testing.assert_allclose(loaded.main.decision_function(loaded.scale(raw)),
                               model.main.decision_function(model.scale(raw)), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(loaded.fallback.dual_coef_, model.fallback.dual_coef_)


def _rewrite(path, out, edit):
    with np.load(path, allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    meta = json.loads(arrays["meta"].tobytes())
    edit(arrays, meta)
    arrays["meta"] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(out, **arrays)
    return out


def test_load_errors(tmp_path):
    model, _, _ = _model()
    path = save_model(model, tmp_path / "m.npz")
    with pytest.raises(ModelError, match="no such"):
        load_model(tmp_path / "nope.npz")
    (tmp_path / "junk.npz").write_bytes(b"not a zip")
    with pytest.raises(ModelError, match="readable"):
        load_model(tmp_path / "junk.npz")
    with pytest.raises(ModelError, match="version"):
        load_model(_rewrite(path, tmp_path / "v.npz", lambda a, m: m.update(version=99)))
    with pytest.raises(ModelError, match="format"):
        load_model(_rewrite(path, tmp_path / "f.npz", lambda a, m: m.update(format="other")))

    def nan_dual(a, m):
        a["main/dual"] = a["main/dual"].copy()
        a["main/dual"][0, 0] = np.nan
    with pytest.raises(ModelError, match="NaN"):
        load_model(_rewrite(path, tmp_path / "n.npz", nan_dual))
    with pytest.raises(ModelError, match="index"):
        load_model(_rewrite(path, tmp_path / "i.npz",
                            lambda a, m: a.update({"main/cnn/index": a["main/cnn/index"] + 100})))
    with pytest.raises(ModelError, match="missing array"):
        load_model(_rewrite(path, tmp_path / "d.npz", lambda a, m: a.pop("fallback/dual")))
    with pytest.raises(ModelError, match="shape"):
        load_model(_rewrite(path, tmp_path / "s.npz", lambda a, m: m["cue_dims"].update(cnn=3)))
    # a pickled object array is refused, not executed
    buf = io.BytesIO()
    np.savez(buf, meta=np.array([{"a": 1}], dtype=object))
    (tmp_path / "p.npz").write_bytes(buf.getvalue())
    with pytest.raises(ModelError, match="Python objects") as err:
        load_model(tmp_path / "p.npz")
    assert "allow_pickle" not in str(err.value)
    # a truncated file
    data = path.read_bytes()
    (tmp_path / "t.npz").write_bytes(data[: len(data) // 2])
    with pytest.raises(ModelError):
        load_model(tmp_path / "t.npz")
    assert zipfile.is_zipfile(path)


def test_model_validation_errors():
    model, _, _ = _model()
    with pytest.raises(ModelError, match="fallback"):
        GraspModel(model.main, model.main, model.class_ids, model.class_names, model.cue_dims)
    with pytest.raises(ModelError, match="class names"):
        GraspModel(model.main, model.fallback, model.class_ids, ["a"], model.cue_dims)


def test_online_predictor_matches_batch_and_caches_visual():
    model, emg, cnn = _model(1)
    pred = OnlinePredictor(model)
    assert not pred.visual_active
    batch_fallback = model.fallback.decision_function(model.scale({"emg": emg}))
    batch_main = model.main.decision_function(model.scale({"emg": emg, "cnn": cnn}))
    for i in range(0, len(emg), 7):
        cls, scores = pred.predict(emg[i])
        np.testing.assert_allclose(scores, batch_fallback[i], rtol=1e-4, atol=1e-4)
        assert cls == model.class_ids[np.argmax(batch_fallback[i])]
    updates = 0
    for i in range(len(emg)):
        if i == 0 or not np.array_equal(cnn[i], cnn[i - 1]):
            pred.set_visual(cnn[i])  # only at "fixations"
            updates += 1
        cls, scores = pred.predict(emg[i])
        np.testing.assert_allclose(scores, batch_main[i], rtol=1e-4, atol=1e-4)
    assert pred.visual_updates == updates
    pred.set_visual(None)
    np.testing.assert_allclose(pred.predict(emg[3])[1], batch_fallback[3], rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="shape"):
        pred.predict(emg[0][:-1])
    with pytest.raises(ValueError, match="non-negative"):
        pred.predict(-emg[0])
    with pytest.raises(ValueError, match="finite"):
        pred.set_visual(np.full(16, np.nan))


def test_edge_model_io_does_no_file_io_and_its_bytes_round_trip(tmp_path):
    """edge.model_io turns models into bytes and back; files are the shell's (peers.runtime.model_files)."""
    import inspect

    import edge.model_io as core
    from edge.model_io import load_model_bytes, model_bytes

    source = inspect.getsource(core)
    for needle in ("open(", "read_bytes", "write_bytes", "os.replace", "mkdir"):
        assert needle not in source, needle
    model = load_model(save_model(_model()[0], tmp_path / "m.npz"))
    again = load_model_bytes(model_bytes(model), "bytes")
    assert again.info["model_id"] == model.info["model_id"]


def test_online_predictor_predict_many_equals_predict_bit_for_bit():
    """A chunk's ticks predicted in one call (a 300 ms chunk has 30) give the scores of one call per tick exactly,
    EMG-only and with a held visual feature, in blocks of rows when the block bound is small; a bad row is a
    ValueError (the pipeline then predicts tick by tick and counts it)."""
    import edge.online_predictor as op

    model, emg, cnn = _model(2, n=90)
    pred = OnlinePredictor(model)
    rows = np.abs(emg[:37] * 1.3).astype(np.float32)
    for visual in (None, cnn[0]):
        pred.set_visual(visual)
        one = [pred.predict(r) for r in rows]
        ids, scores = pred.predict_many(rows)
        np.testing.assert_array_equal(scores, np.stack([s for _, s in one]))
        np.testing.assert_array_equal(ids, [c for c, _ in one])
        default = op._BLOCK_ELEMENTS
        try:
            for bound in (3 * rows.shape[1] * len(emg), 1):  # blocks of 3 rows; row by row (a large model)
                op._BLOCK_ELEMENTS = bound
                np.testing.assert_array_equal(pred.predict_many(rows)[1], scores)
        finally:
            op._BLOCK_ELEMENTS = default
    bad = rows.copy()
    bad[5, 2] = np.nan
    with pytest.raises(ValueError, match="finite"):
        pred.predict_many(bad)
    with pytest.raises(ValueError, match="shape"):
        pred.predict_many(rows[:, :3])
