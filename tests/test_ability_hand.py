"""edge.ability_hand against the vendor wrapper's own bytes (tests/data/ability_hand_vectors.json, written by
tests/ability_hand_vectors.py from ability-hand 0.2.2 in a separate venv) and property tests of its framing."""

import json
import math
import struct
from pathlib import Path

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from edge import ability_hand as ah

VECTORS = json.loads((Path(__file__).parent / "data" / "ability_hand_vectors.json").read_text())
BUILDERS = {"position": ah.position_command, "velocity": ah.velocity_command, "current": ah.current_command}


@pytest.mark.parametrize("case", VECTORS["commands"], ids=lambda c: c["kind"])
def test_commands_are_byte_identical_to_the_vendor_wrapper(case):
    if case["kind"] in BUILDERS:
        got = BUILDERS[case["kind"]](case["values"], case["variant"], case["address"])
    elif case["kind"] == "grip":
        got = ah.grip_command(case["grip"], case["speed"], case["address"])
    else:
        got = ah.misc_command(case["header"], case["address"])
    assert got.hex() == case["bytes"]


def test_read_only_command_is_the_misc_frame_of_its_header():
    refs = {c["header"]: c["bytes"] for c in VECTORS["commands"] if c["kind"] == "misc"}
    for variant in (0, 1, 2):
        assert ah.read_only_command(variant).hex() == refs[0xA0 + variant]
    assert ah.misc_command(ah.EXIT_API_HEADER).hex() == refs[0x7C]


@pytest.mark.parametrize("case", VECTORS["stuffing"])
def test_stuffing_matches_the_vendor_and_unstuffs_back(case):
    payload = bytes.fromhex(case["payload"])
    assert ah.stuff(payload).hex() == case["stuffed"]
    assert ah.unstuff(ah.stuff(payload)[1:-1]) == payload


def test_reply_stream_parses_as_the_vendor_parser_does():
    ref = VECTORS["replies"]
    stream = bytes.fromhex(ref["stream"])
    parser = ah.ReplyParser()
    replies = []
    for i in range(0, len(stream), 7):  # arbitrary chunks, frames split across them
        replies += parser.feed(stream[i:i + 7])
    assert len(replies) == len(ref["parsed"]) == 30
    assert parser.counters == {"frames": 30, "replies": 30, "checksum_errors": 0, "malformed": 0, "garbage_bytes": 0}
    vel_wrapper = 3000 / 32767 / 4  # the wrapper's rotor velocity scale (this module follows the ICD: raw / 4)
    for reply, frame, want in zip(replies, ref["frames"], ref["parsed"], strict=True):
        assert reply.variant == {"Type1Packet": 0, "Type2Packet": 1, "Type3Packet": 2}[want["type"]]
        assert reply.hot_cold == want["hot_cold"] & 0xFF
        assert reply.position == pytest.approx(want["pos"], abs=1e-9)
        if reply.current is not None:
            assert reply.current == pytest.approx(want["cur"], abs=1e-9)
        if reply.velocity is not None:
            raw = reply.raw[12:] if reply.variant == 2 else reply.raw[1::2]
            assert [r * vel_wrapper for r in raw] == pytest.approx(want["vel"], abs=1e-9)
            assert reply.velocity == pytest.approx([r / 4 for r in raw])
        if reply.touch is not None:
            assert [ah.touch_newtons(t) for t in reply.touch] == pytest.approx(want["fsr"], rel=1e-9)
        assert ah.decode_reply(bytes.fromhex(frame)) == reply


def test_touch_packing_is_the_icd_unpacker():
    values = [(i * 137) % 4096 for i in range(30)]
    packed = ah.pack_touch(values)
    assert len(packed) == 45

    def icd_unpack(arr, valsize=30):  # the ICD's C unpack_8bit_into_12bit, transcribed
        vals = [0] * valsize
        for bidx in range(valsize * 12 - 4, -1, -4):
            vals[bidx // 12] |= ((arr[bidx // 8] >> (bidx % 8)) & 0x0F) << (bidx % 12)
        return vals

    assert icd_unpack(packed) == values == list(ah.unpack_touch(packed))
    assert ah.touch_newtons(0) == 0.0 and 6.9 < ah.touch_newtons(4095) < 7.0


def test_scalings_and_clamping():
    payload = ah.unstuff(ah.position_command([150, 0, -150, 300, 1e9, -1e9])[1:-1])
    assert struct.unpack_from("<6h", payload, 2) == (32767, 0, -32767, 32767, 32767, -32767)
    assert ah.checksum(payload[:-1]) == payload[-1] and sum(payload) & 0xFF == 0
    with pytest.raises(ValueError, match="not finite"):
        ah.position_command([math.nan] * 6)
    with pytest.raises(ValueError, match="6 joints"):
        ah.position_command([1, 2, 3])
    with pytest.raises(ValueError, match="variant"):
        ah.position_command([0] * 6, variant=3)
    with pytest.raises(ValueError, match="address"):
        ah.grip_command(1, 200, address=0)
    with pytest.raises(ValueError, match="speed"):
        ah.grip_command(1, 256)


finite = st.floats(-149, 149, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=120))
def test_stuff_unstuff_round_trip(payload):
    s = ah.stuff(payload)
    assert s[0] == s[-1] == ah.FRAME and ah.FRAME not in s[1:-1]
    assert ah.unstuff(s[1:-1]) == payload


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2), st.lists(finite, min_size=6, max_size=6), st.lists(st.floats(-40, 40), min_size=6,
       max_size=6), st.lists(st.floats(-8000, 8000), min_size=6, max_size=6),
       st.lists(st.integers(0, 4095), min_size=30, max_size=30), st.integers(0, 255))
def test_reply_round_trip_through_the_stream_parser(variant, pos, cur, vel, touch, hot):
    payload = ah.encode_reply(variant, pos, cur, vel, touch, hot)
    assert len(payload) == ah.REPLY_LENGTHS[variant]
    parser = ah.ReplyParser()
    wire = ah.stuff(payload)
    (reply,) = parser.feed(wire[:5]) + parser.feed(wire[5:])
    assert reply.variant == variant and reply.hot_cold == hot
    assert reply.position == pytest.approx(pos, abs=1 / ah.DEG_SCALE)
    if variant in (0, 2):
        assert reply.current == pytest.approx(cur, abs=1 / ah.CURRENT_SCALE)
    if variant in (1, 2):
        assert reply.velocity == pytest.approx(vel, abs=1 / ah.ROTOR_VEL_SCALE)
    assert reply.touch == (tuple(touch) if variant < 2 else None)


@settings(max_examples=300, deadline=None)
@given(st.lists(st.one_of(st.binary(max_size=80), st.sampled_from([b"\x7e", b"\x7d", b"\x7d\x7e", b"\x7e\x7e"])),
                max_size=12))
def test_parser_never_raises_and_accounts_for_garbage(chunks):
    parser = ah.ReplyParser()
    good = ah.stuff(ah.encode_reply(2, [10.0] * 6))
    for chunk in chunks:
        parser.feed(chunk)
    c = parser.counters
    assert c["frames"] == c["replies"] + c["checksum_errors"] + c["malformed"]
    # after any garbage, a flag resynchronizes: a good frame that follows is decoded
    replies = parser.feed(b"\x7e" + good)
    assert replies and replies[-1].position == pytest.approx([10.0] * 6, abs=1 / ah.DEG_SCALE)


def test_corrupt_frames_are_counted_by_kind():
    good = ah.encode_reply(0, [20.0] * 6, touch=[100] * 30)
    bad_sum = bytearray(good)
    bad_sum[5] ^= 0x01
    short = ah.encode_reply(2, [1.0] * 6)[:-3]
    short += bytes([ah.checksum(short)])
    header = bytes([0x13]) + good[1:-1]
    header += bytes([ah.checksum(header)])
    parser = ah.ReplyParser()
    stream = (b"\x00\x01" + ah.stuff(bytes(bad_sum)) + ah.stuff(short) + ah.stuff(header) + b"\x7e\x7d\x7e"
              + b"\xaa" * 500 + ah.stuff(good))
    replies = parser.feed(stream)
    assert [r.position[0] for r in replies] == pytest.approx([20.0], abs=1 / ah.DEG_SCALE)
    c = parser.counters
    assert c["checksum_errors"] == 1 and c["malformed"] == 2 and c["replies"] == 1
    assert c["garbage_bytes"] >= 2 + len(bad_sum) + len(short) + len(header) + 500
