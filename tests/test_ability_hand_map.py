"""The grasp map (TOML -> grip or joint targets) and the hand_feedback wire message."""

import math

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge import wire
from edge.grasp_map import (
    ABILITY_HAND,
    GraspMapError,
    GripTarget,
    JointTarget,
    default_grasp_map,
    load_grasp_map,
    parse_grasp_map,
)
from edge.keys import Keys
from edge.taxonomy import GRASPS

HEAD = 'version = 1\nhand = "ability-hand"\n'


def test_default_map_covers_the_taxonomy_and_resolves_both_kinds():
    m = default_grasp_map()
    m.require(GRASPS, "the taxonomy")
    assert m.resolve("lateral") == GripTarget(0x02, 200, "key")
    rest = m.resolve("rest")
    assert isinstance(rest, JointTarget) and len(rest.degrees) == 6 and rest.degrees[5] <= 0
    with pytest.raises(GraspMapError, match="no entry for grasp 'fly'"):
        m.resolve("fly")


def test_grip_by_id_and_joint_targets(tmp_path):
    path = tmp_path / "m.toml"
    path.write_text(HEAD + "[grasps.rest]\ngrip = 0\nspeed = 1\n"
                    "[grasps.tripod]\njoints = [10, 20.5, 30, 40, 50, -60]\nspeed = 3000\n")
    m = load_grasp_map(path)
    assert m.resolve("rest") == GripTarget(0, 1, "open")
    assert m.resolve("tripod") == JointTarget((10.0, 20.5, 30.0, 40.0, 50.0, -60.0), 3000.0)
    assert m.missing(["rest", "tripod", "lateral", "lateral"]) == ["lateral"]
    with pytest.raises(GraspMapError, match=r"no entry for grasps 'lateral', 'key_grip' of the model"):
        m.require(["rest", "lateral", "key_grip"])


@pytest.mark.parametrize("body, match", [
    ('[grasps.rest]\ngrip = "claw"\nspeed = 200\n', r"grasp 'rest': unknown grip 'claw' of the ability-hand"),
    ("[grasps.rest]\ngrip = 99\nspeed = 200\n", r"unknown grip id 99"),
    ('[grasps.rest]\ngrip = "open"\nspeed = 0\n', r"grip speed must be an integer 1..255, got 0"),
    ('[grasps.rest]\ngrip = "open"\nspeed = 256\n', r"grip speed"),
    ('[grasps.rest]\ngrip = "open"\n', r"speed is missing"),
    ("[grasps.rest]\njoints = [1, 2, 3]\nspeed = 10\n", r"joints must be a list of 6 angles"),
    ("[grasps.rest]\njoints = [1, 2, 3, 4, 120, -5]\nspeed = 10\n",
     r"joint thumb_flexor target 120 deg out of range \[0, 100\]"),
    ("[grasps.rest]\njoints = [1, 2, 3, 4, 5, 5]\nspeed = 10\n", r"joint thumb_rotator target 5 deg out of range"),
    ("[grasps.rest]\njoints = [-1, 2, 3, 4, 5, -5]\nspeed = 10\n", r"joint index target -1 deg"),
    ('[grasps.rest]\njoints = [1, 2, 3, 4, "x", -5]\nspeed = 10\n', r"joint thumb_flexor: expected a finite number"),
    ("[grasps.rest]\njoints = [1, 2, 3, 4, nan, -5]\nspeed = 10\n", r"expected a finite number"),
    ("[grasps.rest]\njoints = [1, 2, 3, 4, 5, -5]\nspeed = 0.5\n", r"joint speed 0.5 deg/s out of range"),
    ('[grasps.rest]\ngrip = "open"\njoints = [1, 2, 3, 4, 5, -5]\nspeed = 1\n', r"exactly one of grip"),
    ('[grasps.rest]\ngrip = "open"\nspeed = 1\nforce = 3\n', r"unknown key force"),
    ("[grasps]\n", r"no \[grasps.NAME\] entries"),
])
def test_bad_entries_are_refused_naming_grasp_and_field(body, match):
    with pytest.raises(GraspMapError, match=match):
        parse_grasp_map(HEAD + body, "m.toml")


@pytest.mark.parametrize("text, match", [
    ("version = 2\nhand = 'ability-hand'\n", r"version must be 1"),
    ("version = 1\nhand = 'robot'\n", r"hand must be one of ability-hand"),
    ("version = 1\nhand = 'ability-hand'\ncolour = 1\n", r"unknown top-level key colour"),
    ("version = = 1", r"not valid TOML"),
])
def test_bad_files_are_refused(text, match, tmp_path):
    with pytest.raises(GraspMapError, match=match):
        parse_grasp_map(text, "m.toml")
    with pytest.raises(GraspMapError, match="no such file"):
        load_grasp_map(tmp_path / "absent.toml")
    (tmp_path / "bin.toml").write_bytes(b"\xff\xfe\x00")
    with pytest.raises(GraspMapError, match="not UTF-8"):
        load_grasp_map(tmp_path / "bin.toml")


def test_map_for_another_hand_is_refused():
    with pytest.raises(GraspMapError, match="not the shadow"):
        parse_grasp_map(HEAD + '[grasps.rest]\ngrip = "open"\nspeed = 1\n', "m.toml", hand="shadow")


# ------------------------------------------------------------------------------------------- hand_feedback
def _feedback(**kw):
    base = dict(seq=3, t=10.5, hand="ability-hand", joints=ABILITY_HAND.joints,
                position=np.array([1, 2, 3, 4, 5, -6], np.float32), current=np.full(6, np.nan, np.float32),
                velocity=np.linspace(-1, 1, 6).astype(np.float32), touch=np.arange(30, dtype=np.float32) / 10,
                target=np.full(6, np.nan, np.float32), hot_cold=0x21, limited=0b100, grasp=2, grasp_name="lateral")
    base.update(kw)
    return wire.HandFeedback(**base)


def test_hand_feedback_round_trip_key_and_dispatch():
    msg = _feedback()
    payload = wire.encode(msg)
    out = wire.decode(payload)
    assert isinstance(out, wire.HandFeedback) and out.joints == ABILITY_HAND.joints
    for name in ("position", "current", "velocity", "touch", "target"):
        np.testing.assert_array_equal(getattr(out, name), getattr(msg, name))
    assert (out.seq, out.t, out.hand, out.hot_cold, out.limited, out.grasp, out.grasp_name) == \
        (3, 10.5, "ability-hand", 0x21, 4, 2, "lateral")
    assert len(payload) < 600  # 100 Hz of these is ~60 kB/s
    assert Keys(user="u").hand == "gazegrasp/u/actuator/hand"
    assert Keys().parse(Keys().hand) == ("actuator", "hand")
    empty = wire.decode_hand_feedback(wire.encode(_feedback(touch=np.zeros(0, np.float32))))
    assert empty.touch.shape == (0,)


def test_hand_feedback_schema_version_is_checked():
    obj = msgpack.unpackb(wire.encode(_feedback()))
    obj["hv"] = 2
    with pytest.raises(wire.WireError, match="unsupported schema hv=2"):
        wire.decode_hand_feedback(msgpack.packb(obj, use_bin_type=True))
    del obj["hv"]
    with pytest.raises(wire.WireError, match="schema"):
        wire.decode_hand_feedback(msgpack.packb(obj, use_bin_type=True))
    obj = msgpack.unpackb(wire.encode(_feedback()))
    obj["pos"] = obj["pos"][:-1]
    with pytest.raises(wire.WireError, match="hand_feedback.pos"):
        wire.decode_hand_feedback(msgpack.packb(obj, use_bin_type=True))


@settings(max_examples=150, deadline=None)
@given(st.binary(max_size=400))
def test_hand_feedback_decoder_raises_only_wire_error_on_garbage(data):
    try:
        wire.decode_hand_feedback(data)
    except wire.WireError:
        pass


@settings(max_examples=100, deadline=None)
@given(st.lists(st.floats(-200, 200, width=32), min_size=6, max_size=6),
       st.lists(st.floats(0, 10, width=32), max_size=64), st.integers(0, 255))
def test_hand_feedback_round_trips_any_valid_values(pos, touch, hot):
    msg = _feedback(position=np.array(pos, np.float32), touch=np.array(touch, np.float32), hot_cold=hot)
    out = wire.decode_hand_feedback(wire.encode_hand_feedback(msg))
    assert out.position.tolist() == msg.position.tolist() and out.touch.tolist() == msg.touch.tolist()
    assert out.hot_cold == hot and all(math.isnan(v) for v in out.current)
