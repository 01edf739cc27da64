import math

import msgpack
import numpy as np
import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

from edge import wire
from edge.wire import (
    ClockProbe,
    ClockReply,
    EmgChunk,
    FixationEvent,
    FrameQuery,
    GazeSamples,
    GraspCommand,
    Health,
    PostureEvent,
    ProtocolCue,
    SceneFrame,
    SegmentResult,
    WireError,
)

JPEG = b"\xff\xd8\xff\xe0" + b"x" * 100 + b"\xff\xd9"


def examples():
    rng = np.random.default_rng(0)
    return [
        EmgChunk(7, 1234.5, 1926.0, rng.standard_normal((20, 12)).astype(np.float32) * 1e-4),
        GazeSamples(3, np.array([1.0, 1.01, 1.02]), np.array([[0.1, 0.2], [np.nan, np.nan], [0.5, 1.2]], np.float32),
                    np.array([True, False, True])),
        SceneFrame(5, 2.04, 1920, 1080, JPEG),
        FrameQuery(2.0, "before"),
        FixationEvent(4, 10.0, 0.35, 0.4, 0.6, 0.01, 2),
        GraspCommand(9, 11.0, 3, "power_sphere", np.linspace(-1, 1, 11).astype(np.float32), ("emg", "cnn"),
                     "S001-krls", {"emg": 10.99, "fixation": 10.2}),
        ClockProbe(1, 5.0),
        ClockReply(1, 5.0, 1005.0, 1005.0001),
        PostureEvent(12.0, 0, "rest", "deadman", 9),
        ProtocolCue(3, 40.0, 5.0, "grasp", 9, 4, "tripod", "bottle", 2, "cue", "run-1"),
        Health("armband", 3.0, 2.5, "ok", {"sent.emg": 100, "rejected.clock": 1}, {"emg": 100.0}, "fine"),
        SegmentResult(4, 10.0, 9.96, 640, 480, rng.random((64, 2)).astype(np.float32), (0.2, 0.3, 0.55, 0.75), 0.4),
    ]


def _same(a, b):
    assert type(a) is type(b)
    for name, va in vars(a).items():
        vb = getattr(b, name)
        if isinstance(va, np.ndarray):
            np.testing.assert_array_equal(np.asarray(va), vb)
        else:
            assert va == vb, name


@pytest.mark.parametrize("msg", examples(), ids=lambda m: type(m).__name__)
def test_round_trip_every_kind(msg):
    payload = wire.encode(msg)
    _same(msg, wire.decode(payload))
    kind = msgpack.unpackb(payload)["k"]
    _same(msg, wire.DECODERS[kind](payload))


def test_emg_values_and_times_exact():
    x = (np.arange(24, dtype=np.float32).reshape(4, 6) - 3) * 1e-5
    out = wire.decode_emg(wire.encode_emg(EmgChunk(0, 100.0, 2000.0, x)))
    assert out.samples.dtype == np.float32 and out.samples.shape == (4, 6)
    np.testing.assert_array_equal(out.samples, x)
    np.testing.assert_allclose(out.times(), 100.0 + np.arange(4) / 2000.0)


def _tamper(message, /, **changes):
    obj = msgpack.unpackb(wire.encode(message))
    obj.update(changes)
    return msgpack.packb(obj, use_bin_type=True)


@pytest.mark.parametrize("msg", examples(), ids=lambda m: type(m).__name__)
def test_wrong_version_and_kind_rejected(msg):
    kind = msgpack.unpackb(wire.encode(msg))["k"]
    dec = wire.DECODERS[kind]
    for bad in (2, 0, "1", None, True):
        with pytest.raises(WireError, match="version"):
            dec(_tamper(msg, v=bad))
    with pytest.raises(WireError, match="kind"):
        dec(_tamper(msg, k="nope"))
    with pytest.raises(WireError):
        wire.decode(_tamper(msg, k="nope"))


@pytest.mark.parametrize("msg", examples(), ids=lambda m: type(m).__name__)
def test_every_field_type_checked(msg):
    obj = msgpack.unpackb(wire.encode(msg))
    dec = wire.DECODERS[obj["k"]]
    for name in obj:
        if name in ("v", "k"):
            continue
        for bad in ([1, 2], {"a": 1}, "str" * 50, True, float("nan")):
            is_map = isinstance(obj[name], dict)
            if (is_map and bad == {"a": 1}) or (isinstance(bad, str) and name == "msg"):
                continue  # a valid value for that field
            with pytest.raises(WireError):
                dec(_tamper(msg, **{name: bad}))
        missing = dict(obj)
        del missing[name]
        with pytest.raises(WireError):
            dec(msgpack.packb(missing, use_bin_type=True))


def test_shape_and_size_limits():
    chunk = examples()[0]
    with pytest.raises(WireError, match="declared shape"):
        wire.decode_emg(_tamper(chunk, n=21))
    with pytest.raises(WireError, match="outside"):
        wire.decode_emg(_tamper(chunk, n=10**9, ch=12))
    with pytest.raises(WireError, match="outside"):
        wire.decode_emg(_tamper(chunk, ch=0))
    with pytest.raises(WireError, match="exceeds"):
        wire.decode_emg(b"\x00" * (wire.MAX_EMG_SAMPLES * wire.MAX_EMG_CHANNELS * 4 + 2048))
    with pytest.raises(WireError, match="JPEG"):
        wire.decode_frame(_tamper(examples()[2], jpeg=b"PNG....."))
    with pytest.raises(WireError, match="outside"):
        wire.decode_frame(_tamper(examples()[2], w=100000))
    with pytest.raises(WireError):
        wire.encode_emg(EmgChunk(0, 0.0, 2000.0, np.zeros((3,), np.float32)))
    with pytest.raises(WireError):
        wire.encode_frame(SceneFrame(0, 0.0, 2, 2, b"nope"))


def test_non_finite_rejected():
    chunk = examples()[0]
    bad = chunk.samples.copy()
    bad[3, 4] = np.inf
    with pytest.raises(WireError, match="NaN or inf"):
        wire.encode_emg(EmgChunk(0, 1.0, 2000.0, bad))
    with pytest.raises(WireError, match="NaN or inf"):
        wire.decode_emg(_tamper(chunk, x=bad.astype("<f4").tobytes()))
    with pytest.raises(WireError, match="finite"):
        wire.decode_emg(_tamper(chunk, t0=float("nan")))
    with pytest.raises(WireError, match="finite"):
        wire.encode_emg(EmgChunk(0, float("inf"), 2000.0, chunk.samples))
    gaze = examples()[1]
    xy = gaze.xy.copy()
    xy[0, 0] = np.nan  # sample 0 is valid
    for encoded_or_not in (lambda m: wire.encode_gaze(m), lambda m: _tamper(gaze, t=np.asarray(m.t, "<f8").tobytes(),
                                                                            xy=np.asarray(m.xy, "<f4").tobytes())):
        with pytest.raises(WireError, match="valid sample"):
            wire.decode_gaze(encoded_or_not(GazeSamples(0, gaze.t, xy, gaze.valid)))
        with pytest.raises(WireError, match="backwards"):
            wire.decode_gaze(encoded_or_not(GazeSamples(0, gaze.t[::-1].copy(), gaze.xy, gaze.valid)))
    g = examples()[5]
    with pytest.raises(WireError):
        wire.decode_grasp(_tamper(g, src={"emg": float("inf")}))
    with pytest.raises(WireError):
        wire.decode_grasp(_tamper(g, sc=np.array([np.nan], "<f4").tobytes()))


def test_health_rejects_negative_counters_and_bad_status():
    h = examples()[-1]
    with pytest.raises(WireError):
        wire.decode_health(_tamper(h, cnt={"x": -1}))
    with pytest.raises(WireError):
        wire.decode_health(_tamper(h, st="panic"))
    with pytest.raises(WireError):
        wire.decode_health(_tamper(h, rate={"x": "fast"}))


def test_decoded_arrays_are_read_only_views():
    out = wire.decode_emg(wire.encode(examples()[0]))
    assert not out.samples.flags.writeable


# --------------------------------------------------------------------------------------------- fuzz
msgpack_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**63), 2**64 - 1) | st.floats(allow_nan=True) | st.text(max_size=20)
    | st.binary(max_size=64),
    lambda children: st.lists(children, max_size=5) | st.dictionaries(st.text(max_size=8), children, max_size=5),
    max_leaves=20)


def _only_wire_errors(payload):
    for decoder in wire.DECODERS.values():
        try:
            decoder(payload)
        except WireError:
            pass
    try:
        wire.decode(payload)
    except WireError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=300))
def test_fuzz_random_bytes(payload):
    _only_wire_errors(payload)


@settings(max_examples=300, deadline=None)
@given(msgpack_values)
@example({"k": []})  # an unhashable kind tag once raised TypeError (found by this test)
@example({"k": {"a": 1}})
def test_fuzz_random_msgpack(value):
    _only_wire_errors(msgpack.packb(value, use_bin_type=True))


@settings(max_examples=400, deadline=None)
@given(st.sampled_from(examples()), st.data())
def test_fuzz_field_mutations(msg, data):
    """Replace one field of a valid message by an arbitrary value: decoded cleanly or a WireError."""
    obj = msgpack.unpackb(wire.encode(msg))
    name = data.draw(st.sampled_from(sorted(obj)))
    obj[name] = data.draw(msgpack_values)
    payload = msgpack.packb(obj, use_bin_type=True)
    try:
        out = wire.DECODERS[msgpack.unpackb(wire.encode(msg))["k"]](payload)
    except WireError:
        return
    # whatever got through is well-formed: finite floats, ints not bools
    for field_value in vars(out).values():
        if isinstance(field_value, float):
            assert math.isfinite(field_value)
        assert not isinstance(field_value, bool)


@settings(max_examples=200, deadline=None)
@given(st.sampled_from(examples()), st.data())
def test_fuzz_truncated_and_flipped(msg, data):
    payload = bytearray(wire.encode(msg))
    cut = data.draw(st.integers(0, len(payload)))
    _only_wire_errors(bytes(payload[:cut]))
    i = data.draw(st.integers(0, len(payload) - 1))
    payload[i] ^= data.draw(st.integers(1, 255))
    _only_wire_errors(bytes(payload))


def test_huge_declared_lengths_rejected_without_allocation():
    # a bin32 header claiming 4 GiB followed by nothing
    with pytest.raises(WireError):
        wire.decode_emg(b"\x81\xa1x\xc6\xff\xff\xff\xff")
    with pytest.raises(WireError):
        wire.decode_grasp(b"\xdf\xff\xff\xff\xff")
    with pytest.raises(WireError):
        wire.decode(b"\xdd\xff\xff\xff\xff")


def test_cue_rejects_bad_fields():
    good = ProtocolCue(0, 1.0, 5.0, "rest")
    assert wire.decode_cue(wire.encode_cue(good)) == good
    for bad in (ProtocolCue(0, 1.0, 5.0, "dance"), ProtocolCue(0, 1.0, -1.0, "rest"),
                ProtocolCue(0, math.nan, 5.0, "rest"), ProtocolCue(0, 1.0, 5.0, "grasp", grasp=300),
                ProtocolCue(0, 1.0, 5.0, "rest", event="jump")):
        with pytest.raises(WireError):
            wire.encode_cue(bad)
    obj = msgpack.unpackb(wire.encode_cue(good))
    obj["ph"] = "nap"
    with pytest.raises(WireError, match="cue.ph"):
        wire.decode_cue(msgpack.packb(obj))


def test_segment_rejects_bad_fields():
    ring = np.stack([np.cos(np.linspace(0, 6, 8)), np.sin(np.linspace(0, 6, 8))], 1).astype(np.float32)
    good = SegmentResult(1, 2.0, 1.9, 320, 240, ring, (0.1, 0.1, 0.5, 0.5))
    back = wire.decode_segment(wire.encode_segment(good))
    np.testing.assert_array_equal(back.contour, ring)
    assert back.box == good.box and back.frame_t == 1.9
    for contour in (ring[:2], np.zeros((wire.MAX_CONTOUR + 1, 2), np.float32), ring[:, :1],
                    np.where(np.arange(16).reshape(8, 2) == 3, np.nan, ring)):
        with pytest.raises(WireError, match="segment.contour"):
            wire.encode_segment(SegmentResult(1, 2.0, 1.9, 320, 240, contour, good.box))
    for bad in (SegmentResult(1, 2.0, math.inf, 320, 240, ring, good.box),
                SegmentResult(1, 2.0, 1.9, 0, 240, ring, good.box),
                SegmentResult(-1, 2.0, 1.9, 320, 240, ring, good.box),
                SegmentResult(1, 2.0, 1.9, 320, 240, ring, (0.1, 0.2, 0.3))):
        with pytest.raises(WireError):
            wire.encode_segment(bad)
    obj = msgpack.unpackb(wire.encode_segment(good))
    obj["n"] = 9  # declared length does not match the contour bytes
    with pytest.raises(WireError, match="segment.ct"):
        wire.decode_segment(msgpack.packb(obj))
    obj["n"] = 8
    obj["box"] = [0.1, 0.2, "x", 0.4]
    with pytest.raises(WireError, match="segment.box"):
        wire.decode_segment(msgpack.packb(obj))
