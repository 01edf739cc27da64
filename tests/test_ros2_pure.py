"""edge.ros2: CDR against rosbags' serializer, RIHS01 hashes against the published ones, rmw_zenoh names against the
examples of rmw_zenoh's design document."""

from __future__ import annotations

import numpy as np
import pytest

from edge.ros2 import cdr, rmw, types

rosbags_typesys = pytest.importorskip("rosbags.typesys")
STORE = rosbags_typesys.get_typestore(rosbags_typesys.Stores.ROS2_JAZZY)

STRING_HASH = "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"  # design doc
JOINT_STATE_HASH = "RIHS01_a13ee3a330e346c9d87b5aa18d24e11690752bd33a0350f11c5882bc9179260e"  # ros2 topic info


def test_type_hashes_equal_the_published_ones():
    assert types.type_hash("std_msgs/msg/String") == STRING_HASH
    assert types.type_hash("sensor_msgs/msg/JointState") == JOINT_STATE_HASH


@pytest.mark.parametrize("type_name", types.MESSAGE_TYPES)
def test_type_hashes_equal_rosbags(type_name):
    assert types.type_hash(type_name) == STORE.hash_rihs01(type_name)


def test_hash_depends_on_the_definition(monkeypatch):
    monkeypatch.setitem(types.DEFINITIONS, "std_msgs/msg/String", "string text\n")
    types.definition.cache_clear()
    types.type_hash.cache_clear()
    try:
        assert types.type_hash("std_msgs/msg/String") != STRING_HASH
    finally:
        monkeypatch.undo()
        types.definition.cache_clear()
        types.type_hash.cache_clear()
    assert types.type_hash("std_msgs/msg/String") == STRING_HASH


def test_dds_names_and_schema():
    assert types.dds_type_name("std_msgs/msg/String") == "std_msgs::msg::dds_::String_"
    assert types.dds_type_name("sensor_msgs/msg/JointState") == "sensor_msgs::msg::dds_::JointState_"
    schema = types.msg_schema("sensor_msgs/msg/JointState")
    assert schema.startswith("std_msgs/Header header\nstring[] name\n")
    assert "\nMSG: std_msgs/Header\n" in schema and "\nMSG: builtin_interfaces/Time\nint32 sec\n" in schema
    with pytest.raises(types.Ros2Error, match="unknown ROS 2 message type"):
        types.type_hash("nav_msgs/msg/Odometry")


def _t(sec, nsec):
    return {"sec": sec, "nanosec": nsec}


def _header(sec, nsec, frame):
    return {"stamp": _t(sec, nsec), "frame_id": frame}


def _rosbags(type_name, value):
    """The same message built as a rosbags object (nested dicts -> message classes)."""
    cls = STORE.types[type_name]
    from edge.ros2.types import definition

    kwargs = {}
    for name, ftype in definition(type_name).fields:
        v = value.get(name)
        if ftype.nested and ftype.array is None:
            v = _rosbags(ftype.base, v or {})
        elif ftype.nested:
            v = [_rosbags(ftype.base, x) for x in (v or [])]
        elif ftype.array is not None and ftype.base != "string":
            v = np.frombuffer(v, np.uint8) if isinstance(v, bytes) else np.asarray(
                v if v is not None else [], dtype=cdr._DTYPES[ftype.base])
        elif v is None:
            v = "" if ftype.base == "string" else (0.0 if ftype.base.startswith("float") else 0)
        kwargs[name] = v
    return cls(**kwargs)


CASES = [
    ("std_msgs/msg/String", {"data": "medium_wrap"}),
    ("std_msgs/msg/String", {"data": ""}),
    ("std_msgs/msg/String", {"data": "prise tripode \u00e0 trois doigts"}),
    ("builtin_interfaces/msg/Time", _t(-3, 999_999_999)),
    ("std_msgs/msg/Header", _header(12, 5, "hand")),
    ("sensor_msgs/msg/JointState", {"header": _header(1, 2, ""), "name": ["index", "middle", "ring", "pinky",
                                                                          "thumb_flexor", "thumb_rotator"],
                                    "position": [0.1, 0.2, 0.3, 0.4, 0.5, -0.6], "velocity": [],
                                    "effort": [1.5] * 6}),
    ("sensor_msgs/msg/JointState", {"header": _header(0, 0, "x"), "name": ["a"], "position": [3.0],
                                    "velocity": [1.0], "effort": [2.0]}),
    ("sensor_msgs/msg/CompressedImage", {"header": _header(7, 8, "scene"), "format": "jpeg",
                                         "data": b"\xff\xd8" + bytes(range(251)) + b"\xff\xd9"}),
    ("std_msgs/msg/Float32MultiArray", {"layout": {"dim": [{"label": "samples", "size": 3, "stride": 24},
                                                           {"label": "channels", "size": 8, "stride": 8}],
                                                   "data_offset": 0},
                                       "data": np.arange(24, dtype=np.float32) / 7}),
    ("geometry_msgs/msg/PointStamped", {"header": _header(1, 1, "scene"), "point": {"x": 0.25, "y": 0.75,
                                                                                  "z": 0.0}}),
]


@pytest.mark.parametrize("type_name,value", CASES)
def test_cdr_equals_rosbags_serializer(type_name, value):
    ours = cdr.encode(type_name, value)
    assert ours[:4] == b"\x00\x01\x00\x00"
    assert ours == bytes(STORE.serialize_cdr(_rosbags(type_name, value), type_name))
    theirs = STORE.deserialize_cdr(ours, type_name)  # and rosbags reads ours back to the same values
    back = cdr.decode(type_name, bytes(STORE.serialize_cdr(theirs, type_name)))
    assert cdr.encode(type_name, back) == ours


def test_cdr_known_bytes_of_a_string():
    # header, uint32 length 6 (5 characters + NUL), "hello", NUL
    assert cdr.encode("std_msgs/msg/String", {"data": "hello"}) == b"\x00\x01\x00\x00\x06\x00\x00\x00hello\x00"


def test_cdr_decode_refuses_bad_payloads():
    good = cdr.encode("sensor_msgs/msg/JointState", CASES[5][1])
    for cut in (0, 3, 10, len(good) - 1):
        with pytest.raises(types.Ros2Error):
            cdr.decode("sensor_msgs/msg/JointState", good[:cut])
    with pytest.raises(types.Ros2Error, match="encapsulation"):
        cdr.decode("sensor_msgs/msg/JointState", b"\x00\x00" + good[2:])  # big endian CDR
    huge = bytearray(cdr.encode("sensor_msgs/msg/JointState", {"name": []}))
    huge[20:24] = (0xFFFFFFF0).to_bytes(4, "little")  # name count (after stamp, frame_id ""): too many
    with pytest.raises(types.Ros2Error, match="more than the payload holds"):
        cdr.decode("sensor_msgs/msg/JointState", bytes(huge))
    no_nul = b"\x00\x01\x00\x00\x05\x00\x00\x00hello"
    with pytest.raises(types.Ros2Error, match="NUL"):
        cdr.decode("std_msgs/msg/String", no_nul)
    with pytest.raises(types.Ros2Error, match="UTF-8"):
        cdr.decode("std_msgs/msg/String", b"\x00\x01\x00\x00\x03\x00\x00\x00\xff\xfe\x00")
    with pytest.raises(types.Ros2Error, match="after the last field"):
        cdr.decode("std_msgs/msg/String", cdr.encode("std_msgs/msg/String", {"data": "a"}) + bytes(12))


def test_cdr_encode_refuses_bad_values():
    with pytest.raises(types.Ros2Error, match="no field"):
        cdr.encode("std_msgs/msg/String", {"text": "x"})
    with pytest.raises(types.Ros2Error, match="int32"):
        cdr.encode("builtin_interfaces/msg/Time", {"sec": 2**31})
    with pytest.raises(types.Ros2Error, match="str"):
        cdr.encode("std_msgs/msg/String", {"data": 5})


# ------------------------------------------------------------------------------------------- rmw_zenoh naming
DESIGN_HASH_ADD_TWO_INTS = "RIHS01_e118de6bf5eeb66a2491b5bda11202e7b68f198d6f67922cf30364858239c81a"


def test_topic_keyexpr_equals_the_design_examples():
    assert rmw.topic_keyexpr(0, "/chatter", "std_msgs/msg/String") == (
        "0/chatter/std_msgs::msg::dds_::String_/RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")
    assert rmw.topic_keyexpr(0, rmw.fully_qualified("/robot1", "chatter"), "std_msgs/msg/String") == (
        "0/robot1/chatter/std_msgs::msg::dds_::String_/"
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18")


def test_liveliness_tokens_equal_the_design_examples():
    listener = rmw.Entity(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 0, "NN", "/", "listener")
    assert listener.token == "@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/0/NN/%/%/listener"
    sub = rmw.Entity(2, "aac3178e146ba6f1fc6e6a4085e77f21", 0, 10, "MS", "/", "listener", "/chatter",
                     "std_msgs/msg/String", rmw.Qos(depth=10))
    assert sub.token == ("@ros2_lv/2/aac3178e146ba6f1fc6e6a4085e77f21/0/10/MS/%/%/listener/%chatter/"
                         "std_msgs::msg::dds_::String_/"
                         "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,10:,:,:,,")
    pub = rmw.Entity(2, "8b20917502ee955ac4476e0266340d5c", 0, 10, "MP", "/", "talker", "/chatter",
                     "std_msgs/msg/String", rmw.Qos(depth=7))
    assert pub.token == ("@ros2_lv/2/8b20917502ee955ac4476e0266340d5c/0/10/MP/%/%/talker/%chatter/"
                         "std_msgs::msg::dds_::String_/"
                         "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18/::,7:,:,:,,")
    info = rmw.parse_liveliness_token(pub.token)
    assert (info.kind, info.node_name, info.topic, info.dds_type, info.type_hash, info.qos) == (
        "MP", "talker", "/chatter", "std_msgs::msg::dds_::String_", STRING_HASH, "::,7:,:,:,,")
    assert rmw.parse_liveliness_token(listener.token).namespace == "/"


def test_namespaced_entity_mangles_names_and_qos_fields():
    e = rmw.Entity(0, "ab12", 0, 3, "MP", "/gazegrasp", "gazegrasp", "/gazegrasp/hand/joint_states",
                   "sensor_msgs/msg/JointState", rmw.Qos(reliability=rmw.BEST_EFFORT, durability=rmw.TRANSIENT_LOCAL,
                                                          history=rmw.KEEP_ALL, depth=42))
    assert e.token == ("@ros2_lv/0/ab12/0/3/MP/%/%gazegrasp/gazegrasp/%gazegrasp%hand%joint_states/"
                       "sensor_msgs::msg::dds_::JointState_/" + JOINT_STATE_HASH + "/2:1:2,:,:,:,,")
    assert e.keyexpr == "0/gazegrasp/hand/joint_states/sensor_msgs::msg::dds_::JointState_/" + JOINT_STATE_HASH
    assert len(e.gid) == 16 and e.gid != rmw.Entity(0, "ab12", 0, 4, "MP", "/gazegrasp", "gazegrasp",
                                                    "/gazegrasp/x", "std_msgs/msg/String").gid


def test_attachment_layout():
    gid = bytes(range(16))
    a = rmw.Attachment(0x0102030405060708, 1_700_000_000_123_456_789, gid)
    raw = a.encode()
    assert len(raw) == 33
    assert raw[:8] == bytes([8, 7, 6, 5, 4, 3, 2, 1])
    assert raw[8:16] == (1_700_000_000_123_456_789).to_bytes(8, "little")
    assert raw[16] == 16 and raw[17:] == gid
    assert rmw.Attachment.decode(raw) == a
    # what rmw_zenoh writes with zenoh's serializer (int64, int64, a length-prefixed byte vector): the same bytes
    import zenoh.ext as zext

    theirs = zext.z_serialize((zext.Int64(a.sequence_number), zext.Int64(a.source_timestamp), gid)).to_bytes()
    assert theirs == raw
    for bad in (raw[:-1], raw[:16] + b"\x08" + raw[17:], None):
        with pytest.raises(rmw.Ros2Error):
            rmw.Attachment.decode(bad)


@pytest.mark.parametrize("domain", [-1, 233, 1000, True, "0"])
def test_domain_outside_range_is_refused(domain):
    with pytest.raises(rmw.Ros2Error, match="0..232"):
        rmw.check_domain(domain)


def test_names_are_checked():
    assert rmw.check_domain(232) == 232
    assert rmw.fully_qualified("/", "grasp") == "/grasp"
    assert rmw.fully_qualified("/gazegrasp", "/robot/joint_states") == "/robot/joint_states"
    for ns in ("gazegrasp", "/gazegrasp/", "/1abc", "/a//b"):
        with pytest.raises(rmw.Ros2Error, match="namespace"):
            rmw.check_namespace(ns)
    for topic in ("", "a/", "/a b", "/2x"):
        with pytest.raises(rmw.Ros2Error, match="topic"):
            rmw.fully_qualified("/", topic)
    with pytest.raises(rmw.Ros2Error, match="node name"):
        rmw.Entity(0, "ab", 0, 0, "NN", "/", "my-node")
    with pytest.raises(rmw.Ros2Error, match="not an rmw_zenoh liveliness token"):
        rmw.parse_liveliness_token("gazegrasp/default/actuator/alive")


# ------------------------------------------------------------------------------------------- the node
def test_node_layout_numbers_entities_and_publications_count():
    from edge.ros2 import node

    layout = node.NodeLayout.build(0, "/gazegrasp", "gazegrasp", "ab12", [("grasp", "std_msgs/msg/String"),
                                                                        ("/abs/js", "sensor_msgs/msg/JointState")],
                                   [("hand/joint_states", "sensor_msgs/msg/JointState")])
    ents = layout.entities()
    assert [(e.kind, e.entity_id, e.topic) for e in ents] == [("NN", 0, None), ("MP", 1, "/gazegrasp/grasp"),
                                                              ("MP", 2, "/abs/js"),
                                                              ("MS", 3, "/gazegrasp/hand/joint_states")]
    pub = node.Publication(layout.publisher_entities[0])
    p1, a1 = pub.sample(node.string_message("tripod"), 1_000)
    p2, a2 = pub.sample(node.string_message("power"), 2_000)
    assert STORE.deserialize_cdr(p2, "std_msgs/msg/String").data == "power"
    assert [rmw.Attachment.decode(a).sequence_number for a in (a1, a2)] == [1, 2]
    assert rmw.Attachment.decode(a2) == rmw.Attachment(2, 2_000, layout.publisher_entities[0].gid)
    with pytest.raises(types.Ros2Error):
        pub.sample({"data": 3}, 3_000)
    assert pub.sequence_number == 2  # a sample that could not be encoded used no number


def test_joint_conversions():
    from edge import wire
    from edge.ros2 import node

    js = node.targets_joint_state(1_700_000_000_500_000_000, [10, 20, 30, 40, 50, -60])
    assert js["header"]["stamp"] == {"sec": 1_700_000_000, "nanosec": 500_000_000}
    assert np.allclose(np.degrees(js["position"]), [10, 20, 30, 40, 50, -60]) and js["name"][0] == "index"
    with pytest.raises(types.Ros2Error, match="6 finite angles"):
        node.targets_joint_state(0, [1, 2, 3])
    msg = cdr.decode("sensor_msgs/msg/JointState", cdr.encode("sensor_msgs/msg/JointState", js))
    fb = node.joint_feedback(msg)
    assert fb.stamp_ns == 1_700_000_000_500_000_000 and round(fb.degrees()["thumb_rotator"], 6) == -60
    back = wire.decode_hand_feedback(wire.encode_hand_feedback(node.feedback_wire(fb, 1, 2.0, "ros2:/x", 3, "tripod")))
    assert np.allclose(back.position, [10, 20, 30, 40, 50, -60], atol=1e-4) and back.grasp_name == "tripod"
    assert np.isnan(back.current).all() and len(back.touch) == 0
    for bad in ({**msg, "position": np.zeros(2)}, {**msg, "effort": np.zeros(3)}, {**msg, "name": []},
                {**msg, "position": np.array([np.nan] * 6)}):
        with pytest.raises(types.Ros2Error, match="joint feedback"):
            node.joint_feedback(bad)
    hand = node.hand_joint_state(back, 5)
    assert len(hand["velocity"]) == 0 and len(hand["effort"]) == 0  # not reported: left out
