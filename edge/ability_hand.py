"""PSYONIC Ability Hand extended UART protocol: framing, command builders, reply parser (pure, no I/O).

Followed: the vendor's "Ability Hand Interface Control Document" v1.8 (11/08/2024, firmware v2.0+), section 3
(Extended Mode API over UART/RS485), cross-checked against the vendor's Python wrapper ``ability-hand`` 0.2.2
(``ah_wrapper.ah_api`` builders, ``ah_wrapper.ah_parser``, ``ah_wrapper.ppp_stuffing``) and its C++ wrapper.

Link: UART 8N1, 460800 baud by default, hand address 0x50. Frames are PPP/HDLC byte-stuffed (toggles 46 and 47
on the hand): a 0x7E flag before and after, and a 0x7E or 0x7D byte inside sent as 0x7D followed by the byte
XOR 0x20. The last byte of every frame (both directions) is the checksum ``-sum(preceding bytes) & 0xFF``, so a
good frame sums to 0 mod 256.

Commands (to the hand; address first, then the format header):

- grip ``[addr, 0x1D, grip id, speed, checksum]`` (ICD 2.2: grip ids 0x00..0x20, speed 1..255);
- position / velocity / current targets ``[addr, 0x10|0x20|0x30 + r, 6 x int16 LE, checksum]`` for index,
  middle, ring, pinky, thumb flexor, thumb rotator: degrees x 32767/150, deg/s x 32767/3000, A x 620.606079
  (values clamped to +-32767 and truncated toward zero, as the wrapper does); ``r`` the reply variant;
- read only ``[addr, 0xA0 + r, checksum]`` (a reply without taking control of the hand), and miscellaneous
  commands such as exit API mode ``[addr, 0x7C, checksum]``.

Replies (from the hand; no address): format header, then by variant ``r = header & 0x0F`` (the wrapper's
numbering 0..2 = the ICD's variants 1..3):

- 0: 6 x (position, current) int16, 30 touch sensors packed as 12-bit pairs in 45 bytes, hot/cold byte;
- 1: 6 x (position, rotor velocity) int16, touch as in 0, hot/cold byte;
- 2: 6 x (position, current) int16, 6 rotor velocities int16, hot/cold byte;

then the checksum: 72 bytes (variants 0, 1) or 39 bytes (variant 2) unstuffed. Rotor velocity is rad/s x 4
(ICD 3.4.3; the vendor wrapper scales it by 3000/32767/4 instead: this module follows the ICD). The hot/cold
byte is the per-joint protection bitmask (ICD 3.4.7: bit i = joint i, bits 6, 7 unused). Touch values are raw
12-bit FSR counts; :func:`touch_newtons` applies the ICD's rough calibration (3.4.6).

:class:`ReplyParser` takes the byte stream from the hand in arbitrary chunks and returns decoded
:class:`Reply` objects; it never raises on bad input but counts it (``counters``): ``frames`` (candidate frames
between flags), ``replies`` (decoded), ``checksum_errors``, ``malformed`` (checksum right but the header or
length is not a reply, or a broken escape), ``garbage_bytes`` (bytes thrown away: inside rejected frames, runs
too short to be a frame, or longer than any frame with no flag).
"""

from __future__ import annotations

import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass

from edge.grasp_map import ABILITY_HAND

FRAME, ESC, MASK = 0x7E, 0x7D, 0x20
DEFAULT_ADDRESS = 0x50
DEFAULT_BAUD = 460800
JOINTS = ABILITY_HAND.joints
N_JOINTS = 6
N_TOUCH = 30
TOUCH_BYTES = 45
DEG_SCALE = 32767 / 150  # raw per degree
VEL_SCALE = 32767 / 3000  # raw per deg/s (velocity targets)
CURRENT_SCALE = 620.606079  # raw per ampere (ICD: the hand's ratio C, read with the BLE command Rv)
ROTOR_VEL_SCALE = 4.0  # raw per rad/s (rotor velocity in replies)
LIMIT = 32767
GRIP_HEADER = 0x1D
POSITION_HEADER, VELOCITY_HEADER, CURRENT_HEADER, READ_ONLY_HEADER = 0x10, 0x20, 0x30, 0xA0
EXIT_API_HEADER = 0x7C
REPLY_LENGTHS = {0: 72, 1: 72, 2: 39}  # unstuffed, with the checksum
MAX_FRAME = 2 * max(REPLY_LENGTHS.values()) + 2  # longest stuffed reply (every byte escaped)
FSR_C1, FSR_C2 = 121591.0, 0.878894  # ICD 3.4.6 placeholder calibration (newtons)
_FLAG, _ESC = bytes([FRAME]), bytes([ESC])


class ReplyError(ValueError):
    """A frame is not a valid reply; ``reason`` is ``checksum`` or ``malformed``."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(message)
        self.reason = reason


# --------------------------------------------------------------------------------------------- framing
def checksum(data: bytes | bytearray | Sequence[int]) -> int:
    """The 8-bit checksum appended to a frame: the two's complement of the byte sum."""
    return -sum(data) & 0xFF


def stuff(payload: bytes | bytearray) -> bytes:
    """One frame on the wire: flag, payload with 0x7E/0x7D escaped (0x7D, byte ^ 0x20), flag."""
    body = bytes(payload)
    if FRAME in body or ESC in body:
        body = body.replace(_ESC, b"\x7d\x5d").replace(_FLAG, b"\x7d\x5e")
    return _FLAG + body + _FLAG


def unstuff(body: bytes | bytearray) -> bytes:
    """The payload of one frame's bytes between its flags (ReplyError ``malformed`` on a broken escape)."""
    body = bytes(body)
    if ESC not in body:
        return body
    parts = body.split(_ESC)
    out = bytearray(parts[0])
    for part in parts[1:]:
        if not part:
            raise ReplyError("malformed", "escape byte not followed by an escaped byte")
        out.append(part[0] ^ MASK)
        out += part[1:]
    return bytes(out)


def framed(payload: bytes | bytearray) -> bytes:
    """``payload`` + its checksum, stuffed: a complete frame for the wire."""
    return stuff(bytes(payload) + bytes([checksum(payload)]))


# --------------------------------------------------------------------------------------------- commands
def _check_variant(variant: int) -> int:
    if variant not in REPLY_LENGTHS:
        raise ValueError(f"reply variant {variant!r} is not 0, 1 or 2")
    return variant


def _check_address(address: int) -> int:
    if isinstance(address, bool) or not isinstance(address, int) or not 1 <= address <= 255:
        raise ValueError(f"hand address {address!r} must be 1..255 (0 is not allowed)")
    return address


def to_raw(value: float, scale: float) -> int:
    """A physical value as the int16 the hand reads: scaled, clamped to +-32767, truncated toward zero."""
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"target {value!r} is not finite")
    return int(max(min(v * scale, LIMIT), -LIMIT))


def _targets(header: int, values: Sequence[float], scale: float, variant: int, address: int) -> bytes:
    if len(values) != N_JOINTS:
        raise ValueError(f"{len(values)} targets given, the hand has {N_JOINTS} joints ({', '.join(JOINTS)})")
    payload = struct.pack("<BB6h", _check_address(address), header + _check_variant(variant),
                          *(to_raw(v, scale) for v in values))
    return framed(payload)


def position_command(degrees: Sequence[float], variant: int = 0, address: int = DEFAULT_ADDRESS) -> bytes:
    """Position targets, degrees per joint (index, middle, ring, pinky, thumb flexor, thumb rotator)."""
    return _targets(POSITION_HEADER, degrees, DEG_SCALE, variant, address)


def velocity_command(deg_per_s: Sequence[float], variant: int = 0, address: int = DEFAULT_ADDRESS) -> bytes:
    """Velocity targets, degrees per second per joint."""
    return _targets(VELOCITY_HEADER, deg_per_s, VEL_SCALE, variant, address)


def current_command(amps: Sequence[float], variant: int = 0, address: int = DEFAULT_ADDRESS) -> bytes:
    """Motor current (torque) targets, amperes per joint."""
    return _targets(CURRENT_HEADER, amps, CURRENT_SCALE, variant, address)


def grip_command(grip: int, speed: int = 255, address: int = DEFAULT_ADDRESS) -> bytes:
    """Start built-in grip ``grip`` (0..255; the ICD lists 0x00..0x20) at speed byte ``speed`` (0 stops)."""
    for name, v in (("grip", grip), ("speed", speed)):
        if isinstance(v, bool) or not isinstance(v, int) or not 0 <= v <= 255:
            raise ValueError(f"{name} {v!r} must be a byte 0..255")
    return framed(bytes([_check_address(address), GRIP_HEADER, grip, speed]))


def read_only_command(variant: int = 0, address: int = DEFAULT_ADDRESS) -> bytes:
    """Ask for a reply of ``variant`` without taking control of the hand."""
    return framed(bytes([_check_address(address), READ_ONLY_HEADER + _check_variant(variant)]))


def misc_command(header: int, address: int = DEFAULT_ADDRESS) -> bytes:
    """A header-only command, e.g. :data:`EXIT_API_HEADER` (leave API mode at once)."""
    return framed(bytes([_check_address(address), header & 0xFF]))


# --------------------------------------------------------------------------------------------- replies
@dataclass(frozen=True)
class Reply:
    """One decoded reply. Angles in degrees, currents in A, rotor velocities in rad/s, touch in raw counts."""

    header: int
    variant: int
    position: tuple[float, ...]  # (6,) degrees
    current: tuple[float, ...] | None  # (6,) A (variants 0, 2)
    velocity: tuple[float, ...] | None  # (6,) rotor rad/s (variants 1, 2)
    touch: tuple[int, ...] | None  # (30,) raw 12-bit counts, 6 per finger: index .. thumb (variants 0, 1)
    hot_cold: int  # bitmask, bit i = joint i
    raw: tuple[int, ...] = ()  # the int16 words as sent (positions and currents/velocities interleaved, ...)


def pack_touch(values: Sequence[int]) -> bytes:
    """30 unsigned 12-bit values -> 45 bytes, two values per three bytes, little-endian nibble order."""
    if len(values) != N_TOUCH:
        raise ValueError(f"{len(values)} touch values, expected {N_TOUCH}")
    out = bytearray()
    for a, b in zip(values[0::2], values[1::2], strict=True):
        if not (0 <= a <= 0xFFF and 0 <= b <= 0xFFF):
            raise ValueError("touch values must be 0..4095")
        out += bytes([a & 0xFF, (a >> 8) | ((b & 0x0F) << 4), b >> 4])
    return bytes(out)


def unpack_touch(data: bytes | bytearray) -> tuple[int, ...]:
    """45 bytes -> 30 values (the ICD's unpack_8bit_into_12bit)."""
    if len(data) != TOUCH_BYTES:
        raise ValueError(f"{len(data)} touch bytes, expected {TOUCH_BYTES}")
    out = []
    for i in range(0, TOUCH_BYTES, 3):
        b0, b1, b2 = data[i], data[i + 1], data[i + 2]
        out.append(b0 | ((b1 & 0x0F) << 8))
        out.append((b1 >> 4) | (b2 << 4))
    return tuple(out)


def touch_newtons(raw: int) -> float:
    """A touch count as an approximate force in N (ICD 3.4.6, uncalibrated placeholder constants; 0 -> 0)."""
    if raw <= 0:
        return 0.0
    volts = raw * 3.3 / 4096.0
    return FSR_C1 / (33000.0 / volts + 10000.0) + FSR_C2


def touch_newtons_table() -> tuple[float, ...]:
    """:func:`touch_newtons` of every 12-bit count 0..4095 (index it with the raw values)."""
    return tuple(touch_newtons(raw) for raw in range(4096))


def encode_reply(variant: int, position: Sequence[float], current: Sequence[float] | None = None,
                 velocity: Sequence[float] | None = None, touch: Sequence[int] | None = None, hot_cold: int = 0,
                 header: int | None = None) -> bytes:
    """The unstuffed bytes of a reply (with checksum), as the hand sends them; missing values are 0.

    For simulators and tests. ``header`` defaults to the position header of ``variant`` (0x10 + variant)."""
    _check_variant(variant)
    zeros = [0.0] * N_JOINTS
    cur, vel = list(current or zeros), list(velocity or zeros)
    words: list[int] = []
    for i in range(N_JOINTS):
        words.append(to_raw(position[i], DEG_SCALE))
        words.append(to_raw(vel[i], ROTOR_VEL_SCALE) if variant == 1 else to_raw(cur[i], CURRENT_SCALE))
    body = struct.pack("<B12h", POSITION_HEADER + variant if header is None else header, *words)
    if variant == 2:
        body += struct.pack("<6h", *(to_raw(v, ROTOR_VEL_SCALE) for v in vel))
    else:
        body += pack_touch(list(touch) if touch is not None else [0] * N_TOUCH)
    body += bytes([hot_cold & 0xFF])
    return body + bytes([checksum(body)])


def decode_reply(payload: bytes | bytearray) -> Reply:
    """An unstuffed reply (with its checksum) -> :class:`Reply` (ReplyError ``checksum`` / ``malformed``)."""
    data = bytes(payload)
    if not data or sum(data) & 0xFF:
        raise ReplyError("checksum", f"checksum mismatch on a {len(data)}-byte frame")
    header = data[0]
    variant = header & 0x0F
    if variant not in REPLY_LENGTHS:
        raise ReplyError("malformed", f"header 0x{header:02X} names no reply variant")
    if len(data) != REPLY_LENGTHS[variant]:
        raise ReplyError("malformed", f"variant {variant} reply of {len(data)} bytes, expected "
                                      f"{REPLY_LENGTHS[variant]}")
    words = struct.unpack_from("<12h", data, 1)
    position = tuple(w / DEG_SCALE for w in words[0::2])
    second = words[1::2]
    current = velocity = touch = None
    raw = words
    if variant == 2:
        vel_words = struct.unpack_from("<6h", data, 25)
        raw = words + vel_words
        current = tuple(w / CURRENT_SCALE for w in second)
        velocity = tuple(w / ROTOR_VEL_SCALE for w in vel_words)
    else:
        touch = unpack_touch(data[25:70])
        if variant == 0:
            current = tuple(w / CURRENT_SCALE for w in second)
        else:
            velocity = tuple(w / ROTOR_VEL_SCALE for w in second)
    return Reply(header, variant, position, current, velocity, touch, data[-2], raw)


class ReplyParser:
    """Incremental parser of the hand's byte stream: ``feed(chunk) -> [Reply, ...]``; never raises on garbage."""

    def __init__(self) -> None:
        self._tail = b""  # bytes after the last flag seen (an unfinished frame, or garbage)
        self.counters = {"frames": 0, "replies": 0, "checksum_errors": 0, "malformed": 0, "garbage_bytes": 0}

    def feed(self, chunk: bytes | bytearray) -> list[Reply]:
        data = self._tail + bytes(chunk)
        if FRAME not in data:
            self._tail = data
            self._drop_overlong()
            return []
        parts = data.split(_FLAG)
        self._tail = parts.pop()
        self._drop_overlong()
        out: list[Reply] = []
        for body in parts:
            if not body:
                continue  # adjacent flags: an end flag followed by the next frame's start flag
            if len(body) <= 2 or len(body) > MAX_FRAME:  # too short for any frame (RS485 adapters add stray
                # bytes around frames) or longer than any: garbage
                self.counters["garbage_bytes"] += len(body)
                continue
            self.counters["frames"] += 1
            try:
                out.append(decode_reply(unstuff(body)))
            except ReplyError as exc:
                self.counters["checksum_errors" if exc.reason == "checksum" else "malformed"] += 1
                self.counters["garbage_bytes"] += len(body)
                continue
            self.counters["replies"] += 1
        return out

    def _drop_overlong(self) -> None:
        if len(self._tail) > MAX_FRAME:  # no flag for longer than any frame: garbage, keep hunting for a flag
            self.counters["garbage_bytes"] += len(self._tail)
            self._tail = b""
