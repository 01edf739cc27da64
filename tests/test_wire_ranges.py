"""Encoders enforce the decoders' ranges: for every kind and every checked field, ``encode(msg)`` raises exactly
when ``decode`` rejects the same value put straight into a valid payload (bypassing the encoder)."""

import dataclasses
import math

import msgpack
import numpy as np
import pytest

from edge import wire
from edge.wire import (
    ClockProbe,
    ClockReply,
    EmgChunk,
    FixationEvent,
    FrameQuery,
    GazeSamples,
    GraspCommand,
    HandFeedback,
    Health,
    PostureEvent,
    ProtocolCue,
    SceneFrame,
    SegmentResult,
    WireError,
)

NAN, INF = math.nan, math.inf
BIG = 2**63  # one past the largest id (still a msgpack uint64, so a sender can put it on the wire)
JPEG = b"\xff\xd8\xff\xe0" + b"x" * 100 + b"\xff\xd9"
RNG = np.random.default_rng(0)
EMG = EmgChunk(7, 12.5, 2000.0, RNG.standard_normal((20, 12)).astype(np.float32) * 1e-4)
GAZE = GazeSamples(3, np.array([1.0, 1.01, 1.02]), np.array([[0.1, 0.2], [NAN, NAN], [0.5, 1.2]], np.float32),
                   np.array([True, False, True]))
J6 = ("index", "middle", "ring", "pinky", "thumb_flexor", "thumb_rotator")
HAND = HandFeedback(4, 12.0, "ability-hand", J6, np.arange(6, dtype=np.float32), np.full(6, NAN, np.float32),
                    np.zeros(6, np.float32), np.ones(30, np.float32), np.full(6, 10.0, np.float32), 3, 1, 2, "lateral")
RING = np.stack([np.cos(np.linspace(0, 6, 8)), np.sin(np.linspace(0, 6, 8))], 1).astype(np.float32)


def _f32(a):
    return np.asarray(a, "<f4").tobytes()


def _nan_at(a, index):
    out = np.array(a, dtype=np.float32)
    out[index] = np.nan
    return out


# (message, dataclass field, wire key, values, wire representation of a value (None: the value itself))
TIMES = [0.0, -3.5, 1e9, NAN, INF, -INF]
IDS = [0, 1, BIG - 1, -1, BIG]
CASES = [
    (EMG, "seq", "seq", IDS, None),
    (EMG, "t0", "t0", TIMES, None),
    (EMG, "fs", "fs", [2000.0, 1e-9, 1e7, 0.0, -1.0, 2e7, NAN, INF], None),
    (EMG, "samples", "x", [EMG.samples, _nan_at(EMG.samples, (3, 4)), np.where(EMG.samples > 0, np.inf, 0)], _f32),
    (GAZE, "seq", "seq", IDS, None),
    (GAZE, "t", "t", [GAZE.t, GAZE.t[::-1].copy(), np.array([1.0, NAN, 1.02]), np.array([1.0, 1.0, 1.0])],
     lambda t: np.asarray(t, "<f8").tobytes()),
    (GAZE, "xy", "xy", [GAZE.xy, _nan_at(GAZE.xy, (0, 0)), _nan_at(GAZE.xy, (1, 1)), _nan_at(GAZE.xy, (2, 1))], _f32),
    (SceneFrame(5, 2.04, 1920, 1080, JPEG), "seq", "seq", IDS, None),
    (SceneFrame(5, 2.04, 1920, 1080, JPEG), "t", "t", TIMES, None),
    (SceneFrame(5, 2.04, 1920, 1080, JPEG), "width", "w", [1, 8192, 0, -5, 8193], None),
    (SceneFrame(5, 2.04, 1920, 1080, JPEG), "height", "h", [1, 8192, 0, 8193], None),
    (SceneFrame(5, 2.04, 1920, 1080, JPEG), "jpeg", "jpeg", [JPEG, b"nope" + JPEG, b""], None),
    (FrameQuery(2.0, "before"), "t", "t", TIMES, None),
    (FrameQuery(2.0, "before"), "mode", "mode", ["nearest", "before", "after", ""], None),
    (FixationEvent(4, 10.0, 0.35, 0.4, 0.6, 0.01, 2), "id", "id", IDS, None),
    (FixationEvent(4, 10.0, 0.35, 0.4, 0.6, 0.01, 2), "t", "t", TIMES, None),
    (FixationEvent(4, 10.0, 0.35, 0.4, 0.6, 0.01, 2), "duration", "dur", [0.0, 2.5, -0.01, NAN, INF], None),
    # normalized coordinates may leave [0, 1] (the eye looks past the camera's field) but must be finite
    (FixationEvent(4, 10.0, 0.35, 0.4, 0.6, 0.01, 2), "x", "x", [0.0, 1.0, -0.2, 1.7, NAN, INF], None),
    (FixationEvent(4, 10.0, 0.35, 0.4, 0.6, 0.01, 2), "y", "y", [0.5, -3.0, NAN, -INF], None),
    (FixationEvent(4, 10.0, 0.35, 0.4, 0.6, 0.01, 2), "dispersion", "disp", [0.0, 0.3, -1e-6, NAN, INF], None),
    (FixationEvent(4, 10.0, 0.35, 0.4, 0.6, 0.01, 2), "onset_id", "onset", [-1, 0, BIG - 1, -2, BIG], None),
    (GraspCommand(9, 11.0, 3, "tripod", np.zeros(11, np.float32)), "seq", "seq", IDS, None),
    (GraspCommand(9, 11.0, 3, "tripod", np.zeros(11, np.float32)), "t", "t", TIMES, None),
    (GraspCommand(9, 11.0, 3, "tripod", np.zeros(11, np.float32)), "grasp", "g", [0, 10, 255, -1, 256], None),
    (GraspCommand(9, 11.0, 3, "tripod", np.zeros(11, np.float32)), "name", "name", ["", "x" * 128, "x" * 129], None),
    (GraspCommand(9, 11.0, 3, "tripod", np.zeros(11, np.float32)), "scores", "sc",
     [np.zeros(0), np.ones(64), np.ones(65), np.array([0.5, NAN]), np.array([INF])], _f32),
    (GraspCommand(9, 11.0, 3, "tripod", np.zeros(11, np.float32)), "cues", "cues",
     [("emg", "cnn"), (), ("c",) * 256, ("c",) * 257, ("x" * 129,)], list),
    (GraspCommand(9, 11.0, 3, "tripod", np.zeros(11, np.float32)), "model_id", "model", ["m", "m" * 129], None),
    (GraspCommand(9, 11.0, 3, "tripod", np.zeros(11, np.float32)), "source_t", "src",
     [{}, {"emg": 1.0, "local": 2.0}, {"emg": NAN}, {"local": INF}, {f"s{i}": 1.0 for i in range(257)},
      {"x" * 129: 1.0}], None),
    (ClockProbe(1, 5.0), "id", "id", IDS, None),
    (ClockProbe(1, 5.0), "t0", "t0", TIMES, None),
    (ClockReply(1, 5.0, 1005.0, 1005.0001), "id", "id", IDS, None),
    (ClockReply(1, 5.0, 1005.0, 1005.0001), "t1", "t1", TIMES, None),
    (ClockReply(1, 5.0, 1005.0, 1005.0001), "t2", "t2", TIMES, None),
    (PostureEvent(12.0, 0, "rest", "deadman", 9), "t", "t", TIMES, None),
    (PostureEvent(12.0, 0, "rest", "deadman", 9), "grasp", "g", [0, 255, -1, 256], None),
    (PostureEvent(12.0, 0, "rest", "deadman", 9), "reason", "why", ["command", "r" * 129], None),
    (PostureEvent(12.0, 0, "rest", "deadman", 9), "command_seq", "cseq", [-1, 0, BIG - 1, -2, BIG], None),
    (ProtocolCue(3, 40.0, 5.0, "grasp"), "seq", "seq", IDS, None),
    (ProtocolCue(3, 40.0, 5.0, "grasp"), "t", "t", TIMES, None),
    (ProtocolCue(3, 40.0, 5.0, "grasp"), "duration", "dur", [0.0, 5.0, -0.5, NAN, INF], None),
    (ProtocolCue(3, 40.0, 5.0, "grasp"), "phase", "ph", ["rest", "grasp", "end", "nap"], None),
    (ProtocolCue(3, 40.0, 5.0, "grasp"), "task", "task", [-1, 0, 2**31 - 1, -2, 2**31], None),
    (ProtocolCue(3, 40.0, 5.0, "grasp"), "grasp", "g", [0, 255, -1, 256], None),
    (ProtocolCue(3, 40.0, 5.0, "grasp"), "repetition", "rep", [0, 6, 2**31 - 1, -1, 2**31], None),
    (ProtocolCue(3, 40.0, 5.0, "grasp"), "event", "ev", ["cue", "abort", "jump"], None),
    (ProtocolCue(3, 40.0, 5.0, "grasp"), "object", "obj", ["", "o" * 128, "o" * 129], None),
    (Health("armband", 3.0, 2.5), "t", "t", TIMES, None),
    (Health("armband", 3.0, 2.5), "uptime", "up", [0.0, 99.0, -0.1, NAN, INF], None),
    (Health("armband", 3.0, 2.5), "status", "st", ["ok", "degraded", "error", "panic"], None),
    (Health("armband", 3.0, 2.5), "counters", "cnt",
     [{"a": 0, "b": 2**64 - 1}, {"a": -1}, {f"c{i}": 1 for i in range(257)}, {"k" * 129: 1}], None),
    (Health("armband", 3.0, 2.5), "rates", "rate", [{"emg": 100.0}, {"emg": NAN}, {"emg": -INF}], None),
    (SegmentResult(4, 10.0, 9.96, 640, 480, RING, (0.2, 0.3, 0.55, 0.75), 0.4), "fixation_id", "id", IDS, None),
    (SegmentResult(4, 10.0, 9.96, 640, 480, RING, (0.2, 0.3, 0.55, 0.75), 0.4), "frame_t", "ft", TIMES, None),
    (SegmentResult(4, 10.0, 9.96, 640, 480, RING, (0.2, 0.3, 0.55, 0.75), 0.4), "width", "w", [1, 0, 8193], None),
    (SegmentResult(4, 10.0, 9.96, 640, 480, RING, (0.2, 0.3, 0.55, 0.75), 0.4), "box", "box",
     [(0.0, 0.0, 1.0, 1.0), (-0.5, -0.5, 1.5, 1.5), (0.1, NAN, 0.5, 0.5), (0.1, 0.2, 0.3)], list),
    (SegmentResult(4, 10.0, 9.96, 640, 480, RING, (0.2, 0.3, 0.55, 0.75), 0.4), "cost", "cost", [0.0, -2.0, NAN],
     None),
    (SegmentResult(4, 10.0, 9.96, 640, 480, RING, (0.2, 0.3, 0.55, 0.75), 0.4), "contour", "ct",
     [RING, _nan_at(RING, (2, 0))], _f32),
    (HAND, "seq", "seq", IDS, None),
    (HAND, "t", "t", TIMES, None),
    (HAND, "position", "pos", [np.zeros(6), _nan_at(np.zeros(6), 2), np.full(6, INF), np.zeros(5)], _f32),
    (HAND, "current", "cur", [np.full(6, NAN), np.ones(6), np.full(6, -INF), np.ones(7)], _f32),
    (HAND, "velocity", "vel", [np.zeros(6), np.full(6, NAN), np.full(6, INF)], _f32),
    (HAND, "touch", "touch", [np.zeros(30), np.zeros(0), np.zeros(64), np.zeros(65), _nan_at(np.zeros(30), 0)], _f32),
    (HAND, "target", "tgt", [np.full(6, NAN), np.zeros(6), np.full(6, INF)], _f32),
    (HAND, "hot_cold", "hc", [0, 255, -1, 256], None),
    (HAND, "limited", "lim", [0, 2**32 - 1, -1, 2**32], None),
    (HAND, "grasp", "g", [0, 255, -1, 256], None),
    (HAND, "joints", "j", [J6, ("j",), ("j",) * 33, ()], list),
]


def _encodes(msg) -> bool:
    try:
        wire.encode(msg)
    except WireError:
        return False
    return True


def _decodes(valid, key: str, value) -> bool:
    """Put ``value`` into a valid payload of ``valid``'s kind (adjusting declared lengths), then decode."""
    obj = msgpack.unpackb(wire.encode(valid))
    obj[key] = value
    if key in ("sc", "ct", "x", "xy", "t") and isinstance(value, bytes):  # declared lengths follow the data
        if obj["k"] == "segment":
            obj["n"] = len(value) // 8
        elif obj["k"] == "emg":
            obj["n"] = len(value) // (4 * obj["ch"])
    try:
        wire.decode(msgpack.packb(obj, use_bin_type=True))
    except WireError:
        return False
    return True


@pytest.mark.parametrize("valid, field, key, values, to_wire", CASES,
                         ids=[f"{type(c[0]).__name__}.{c[1]}" for c in CASES])
def test_encoder_refuses_exactly_what_the_decoder_rejects(valid, field, key, values, to_wire):
    outcomes = []
    for value in values:
        enc = _encodes(dataclasses.replace(valid, **{field: value}))
        dec = _decodes(valid, key, value if to_wire is None else to_wire(value))
        assert enc == dec, f"{type(valid).__name__}.{field}={value!r:.80}: encode {'ok' if enc else 'raises'}, " \
                           f"decode {'ok' if dec else 'rejects'}"
        outcomes.append(enc)
    assert outcomes[0] and not all(outcomes), "each case needs an accepted and a rejected value"


def test_every_kind_and_every_range_checked_field_is_covered():
    kinds = {type(c[0]) for c in CASES}
    assert kinds == set(wire.ENCODERS)


def test_encoder_refuses_payloads_the_decoder_would_find_too_large():
    # 256 source times with 128-character names fit the entry limits but not the 64 KiB payload limit
    src = {f"{i:03d}" + "s" * 125: 1.0 for i in range(256)}
    msg = GraspCommand(1, 1.0, 0, "rest", np.zeros(11, np.float32), ("c" * 128,) * 256, "m", src)
    with pytest.raises(WireError, match="exceeds the limit"):
        wire.encode(msg)
    obj = msgpack.unpackb(wire.encode(dataclasses.replace(msg, cues=(), source_t={})))
    obj["cues"], obj["src"] = list(msg.cues), src
    with pytest.raises(WireError, match="exceeds the limit"):
        wire.decode(msgpack.packb(obj, use_bin_type=True))


def test_old_cue_name_is_read_as_the_canonical_one():
    """Commands from before the cue vocabulary was unified called the visual cue "vision": they decode to
    "cnn", and an encoder given the old name writes the canonical one."""
    old = wire.encode(GraspCommand(1, 1.0, 3, "tripod", np.zeros(11, np.float32)))
    obj = msgpack.unpackb(old)
    obj["cues"] = ["emg", "vision"]
    assert wire.decode(msgpack.packb(obj, use_bin_type=True)).cues == ("emg", "cnn")
    again = wire.encode(GraspCommand(1, 1.0, 3, "tripod", np.zeros(11, np.float32), ("emg", "vision")))
    assert msgpack.unpackb(again)["cues"] == ["emg", "cnn"]


def _fast_hand(msg: HandFeedback) -> bytes:
    """``msg`` through HandFeedbackEncoder, its vectors given as plain float lists (as the driver does)."""
    def seq(a):
        return [float(v) for v in np.asarray(a).reshape(-1)]

    return wire.HandFeedbackEncoder(msg.hand, msg.joints).encode(
        msg.seq, msg.t, seq(msg.position), seq(msg.current), seq(msg.velocity), seq(msg.touch), seq(msg.target),
        msg.hot_cold, msg.limited, msg.grasp, msg.grasp_name)


@pytest.mark.parametrize("field, values", [(c[1], c[3]) for c in CASES if c[0] is HAND],
                         ids=[c[1] for c in CASES if c[0] is HAND])
def test_hand_feedback_encoder_gives_the_bytes_and_refusals_of_encode(field, values):
    for value in [*values, 1e39] if field in ("position", "current") else values:  # 1e39: past float32
        msg = dataclasses.replace(HAND, **{field: np.full(6, value) if np.isscalar(value) else value})
        try:
            with np.errstate(over="ignore"):  # (numpy warns on the cast to float32 before the check refuses it)
                expected = wire.encode_hand_feedback(msg)
        except WireError:
            expected = None
        try:
            got = _fast_hand(msg)
        except WireError:
            got = None
        assert got == expected, f"{field}={value!r:.80}"


def test_hand_feedback_encoder_absent_vectors_are_nan_or_empty():
    enc = wire.HandFeedbackEncoder("ability-hand", J6)
    got = enc.encode(4, 12.0, list(range(6)), None, [0.0] * 6, None, None, 3, 1, 2, "lateral")
    nan6 = np.full(6, NAN, np.float32)
    assert got == wire.encode_hand_feedback(dataclasses.replace(HAND, current=nan6, touch=np.zeros(0, np.float32),
                                                                target=nan6))
    with pytest.raises(WireError):
        enc.encode(4, 12.0, None, None, None, None, None, 3, 1, 2, "lateral")
