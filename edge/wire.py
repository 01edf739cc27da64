"""The msgpack wire schema: one frozen dataclass, one ``encode_<kind>`` and one ``decode_<kind>`` per message.

Every payload is a msgpack map ``{"v": WIRE_VERSION, "k": <kind>, ...fields}``. Decoders never trust the
sender: they check the payload size, the version and kind, every field's type (``bool`` is not an int),
array lengths against the declared shape, size limits, and finiteness, and raise :class:`WireError` (a
``ValueError``) with a message naming the field. Nothing else escapes a decoder, so a subscriber callback
can ``except WireError`` and count the rejection (``peers.runtime.receiving``). Encoders enforce the
same ranges and limits (an encoder raises :class:`WireError` exactly for the values its decoder would reject:
NaN or infinite floats, negative durations, ids or grasp ids out of range, oversized payloads), so a peer finds
out when it builds a bad message rather than its subscribers dropping it.

Conventions: times are float64 seconds on the *sender's* clock (capture time of the sample, never the
Zenoh send timestamp); EMG is float32 volts, row-major (n, C), little-endian on the wire; gaze is
normalized scene-camera coordinates [0, 1]^2, origin top-left (values outside are allowed: the eye can
look past the camera's field); sizes are (width, height) pixels. Decoded arrays are read-only views on
the payload bytes (no copy); copy them if you need to write.

Messages (kind tag -> dataclass: fields, units):

- ``emg`` -> :class:`EmgChunk`: seq int >= 0; t0 s (device time of the first sample); fs Hz > 0; samples
  float32 (n, C) volts, 1 <= n <= 8192, 1 <= C <= 64. Sample i was captured at t0 + i / fs.
- ``gaze`` -> :class:`GazeSamples`: seq; t float64 (m,) s, non-decreasing; xy float32 (m, 2) normalized
  (finite where valid; NaN allowed where invalid); valid bool (m,); 1 <= m <= 4096.
- ``frame`` -> :class:`SceneFrame`: seq; t s (capture time); width, height px (1..8192); jpeg bytes
  (starting with the JPEG SOI marker, <= 16 MiB).
- ``frame_query`` -> :class:`FrameQuery`: t s (device clock); mode "nearest" | "before" (latest at or before t).
- ``fixation`` -> :class:`FixationEvent`: id int >= 0; t s (start, receiver clock); duration s >= 0; x, y
  normalized; dispersion (normalized units) >= 0; onset_id int (-1 none).
- ``grasp`` -> :class:`GraspCommand`: seq; t s (decision time, fusion clock); grasp id 0..255 and name;
  scores float32 (K,), K <= 64; cues tuple of cue names (:mod:`edge.cue_names`: "emg", "cnn"; the old spelling
  "vision" is read as "cnn"), <= 256; model_id str; source_t {stream name: time s} of the samples it answers.
- ``clock_probe`` -> :class:`ClockProbe`: id int; t0 s (requester clock at send).
- ``clock_reply`` -> :class:`ClockReply`: id; t0 (echoed); t1 s (device clock at receive); t2 s (at reply).
- ``posture`` -> :class:`PostureEvent`: t s (actuator clock); grasp id and name; reason ("command",
  "deadman", "start", "shutdown"); command_seq int (-1 none).
- ``cue`` -> :class:`ProtocolCue`: seq; t s (phase start, protocol clock); duration s >= 0 (planned length);
  phase "rest" | "grasp" | "end"; task int (-1 none); grasp id 0..255 and grasp_name; object str ("" none);
  repetition int >= 0 (1-based, 0 none); event "cue" | "pause" | "resume" | "skip" | "abort" | "end";
  run_id str (one per protocol run, so a restarted protocol is recognisable).
- ``health`` -> :class:`Health`: device str; t s; uptime s; status "ok" | "degraded" | "error";
  counters {str: int >= 0}; rates {str: float Hz}; message str.
- ``segment`` -> :class:`SegmentResult`: fixation_id int >= 0; t s (fixation time, fusion clock); frame_t s
  (the described frame's capture time, glasses clock: ask ``frame_query`` "nearest" for it); width, height px
  (1..8192); contour float32 (n, 2) normalized (x, y) polygon, 3 <= n <= 512; box (x0, y0, x1, y1) the patch
  fed to the CNN, normalized, end-exclusive, may reach past [0, 1] (padded); cost float (contour cost).
- ``hand_feedback`` -> :class:`HandFeedback` (schema ``hv`` :data:`HAND_FEEDBACK_VERSION`): seq; t s (actuator
  clock, when the hand's reply was read); hand str (driver name); joints tuple of n joint names, 1 <= n <= 32;
  position float32 (n,) degrees (finite); current float32 (n,) A and velocity float32 (n,) (the hand's unit;
  Ability Hand: motor rotor rad/s), NaN where the reply did not carry them; touch float32 (m,) N, 0 <= m <= 64
  (m = 0: not in this reply); target float32 (n,) degrees commanded (NaN: a built-in grip runs); hot_cold int
  0..255 (the hand's per-joint limit bitmask); limited int 0..2**32-1 (bit i: joint i held by the actuator's
  current or grip-force cap); grasp id 0..255 and grasp_name (the posture commanded).

``encode(msg)`` / ``decode(payload)`` dispatch on the dataclass / the kind tag (for recorders and monitors).
The pipeline's own events (:mod:`edge.pipeline`) become these messages in one place: :mod:`edge.event_messages`.
"""

from __future__ import annotations

import math
import operator
import struct
from dataclasses import dataclass, field
from typing import Any

import msgpack
import numpy as np

from edge.cue_names import canonical_cue

WIRE_VERSION = 1

MAX_EMG_SAMPLES = 8192
MAX_EMG_CHANNELS = 64
MAX_GAZE_SAMPLES = 4096
MAX_FRAME_SIDE = 8192
MAX_JPEG_BYTES = 16 * 1024 * 1024
MAX_SCORES = 64
MAX_NAME = 128
MAX_ENTRIES = 256  # dict entries / cue names
MAX_CONTOUR = 512  # points of a segment's contour polygon
MAX_SMALL_PAYLOAD = 64 * 1024  # every kind except emg, gaze, frame
JPEG_SOI = b"\xff\xd8"
MAX_ID = 2**63 - 1  # seq numbers and ids
MAX_UINT64 = 2**64 - 1  # health counters (msgpack's largest integer)
MAX_INDEX = 2**31 - 1  # protocol task and repetition numbers
MAX_GRASP = 255
HAND_FEEDBACK_VERSION = 1  # schema of the hand_feedback message (its field "hv"), within WIRE_VERSION
MAX_HAND_JOINTS = 32
MAX_TOUCH = 64


class WireError(ValueError):
    """A payload is not a valid message of the expected kind (the message names the field and why)."""


# --------------------------------------------------------------------------------------------- messages
@dataclass(frozen=True)
class EmgChunk:
    seq: int
    t0: float
    fs: float
    samples: np.ndarray  # (n, C) float32 volts

    @property
    def n_samples(self) -> int:
        return int(self.samples.shape[0])

    @property
    def n_channels(self) -> int:
        return int(self.samples.shape[1])

    def times(self) -> np.ndarray:
        """(n,) float64 capture times, seconds, device clock."""
        return self.t0 + np.arange(self.n_samples) / self.fs


@dataclass(frozen=True)
class GazeSamples:
    seq: int
    t: np.ndarray  # (m,) float64 s
    xy: np.ndarray  # (m, 2) float32 normalized
    valid: np.ndarray  # (m,) bool


@dataclass(frozen=True)
class SceneFrame:
    seq: int
    t: float
    width: int
    height: int
    jpeg: bytes


@dataclass(frozen=True)
class FrameQuery:
    t: float
    mode: str = "nearest"  # or "before"


@dataclass(frozen=True)
class FixationEvent:
    id: int
    t: float
    duration: float
    x: float
    y: float
    dispersion: float
    onset_id: int = -1


@dataclass(frozen=True)
class GraspCommand:
    seq: int
    t: float
    grasp: int
    name: str
    scores: np.ndarray  # (K,) float32
    cues: tuple[str, ...] = ("emg",)
    model_id: str = ""
    source_t: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ClockProbe:
    id: int
    t0: float


@dataclass(frozen=True)
class ClockReply:
    id: int
    t0: float
    t1: float
    t2: float


@dataclass(frozen=True)
class PostureEvent:
    t: float
    grasp: int
    name: str
    reason: str
    command_seq: int = -1


@dataclass(frozen=True)
class ProtocolCue:
    """One instruction of an acquisition protocol (what the subject is asked to do from time ``t``)."""

    seq: int
    t: float  # phase start, protocol clock, s
    duration: float  # planned phase length, s
    phase: str  # CUE_PHASES
    task: int = -1
    grasp: int = 0
    grasp_name: str = "rest"
    object: str = ""
    repetition: int = 0
    event: str = "cue"  # CUE_EVENTS
    run_id: str = ""


@dataclass(frozen=True)
class Health:
    device: str
    t: float
    uptime: float
    status: str = "ok"
    counters: dict[str, int] = field(default_factory=dict)
    rates: dict[str, float] = field(default_factory=dict)
    message: str = ""


@dataclass(frozen=True)
class SegmentResult:
    """What the fusion peer's vision worker segmented for one fixation (for observers; not on the control path)."""

    fixation_id: int
    t: float  # fixation time, fusion clock, s
    frame_t: float  # capture time of the described frame, glasses clock, s
    width: int  # frame size, px
    height: int
    contour: np.ndarray  # (n, 2) float32 normalized (x, y)
    box: tuple[float, float, float, float]  # patch (x0, y0, x1, y1), normalized
    cost: float = 0.0


@dataclass(frozen=True)
class HandFeedback:
    """One reply of a real hand (joint positions, currents/velocities, touch), as the actuator read it."""

    seq: int
    t: float  # actuator clock, s
    hand: str  # driver name, e.g. "ability-hand"
    joints: tuple[str, ...]  # joint names, the order of every (n,) array
    position: np.ndarray  # (n,) float32 degrees
    current: np.ndarray  # (n,) float32 A, NaN where not reported
    velocity: np.ndarray  # (n,) float32, the hand's unit (Ability Hand: rotor rad/s), NaN where not reported
    touch: np.ndarray  # (m,) float32 N, m = 0 when the reply has no touch data
    target: np.ndarray  # (n,) float32 degrees commanded, NaN while a built-in grip runs
    hot_cold: int = 0  # the hand's bitmask (Ability Hand: bit i = joint i limited by its own protection)
    limited: int = 0  # bit i: joint i held by the actuator's current limit or grip-force cap
    grasp: int = 0
    grasp_name: str = "rest"


HEALTH_STATUS = ("ok", "degraded", "error")
FRAME_QUERY_MODES = ("nearest", "before")
CUE_PHASES = ("rest", "grasp", "end")
CUE_EVENTS = ("cue", "pause", "resume", "skip", "abort", "end")

# --------------------------------------------------------------------------------------------- helpers
_packer_opts: dict[str, Any] = {"use_bin_type": True}


def _pack(kind: str, fields: dict[str, Any], max_bytes: int = 0) -> bytes:
    """The payload; ``max_bytes`` (default :data:`MAX_SMALL_PAYLOAD`) is the limit the decoder enforces."""
    fields["v"] = WIRE_VERSION
    fields["k"] = kind
    payload = msgpack.packb(fields, **_packer_opts)
    limit = max_bytes or MAX_SMALL_PAYLOAD
    if len(payload) > limit:
        raise WireError(f"{kind}: payload of {len(payload)} bytes exceeds the limit of {limit}")
    return payload


def _unpack(payload: Any, kind: str, max_bytes: int) -> dict[str, Any]:
    if isinstance(payload, memoryview):
        payload = payload.tobytes()
    if not isinstance(payload, (bytes, bytearray)):
        raise WireError(f"{kind}: payload must be bytes, got {type(payload).__name__}")
    if len(payload) > max_bytes:
        raise WireError(f"{kind}: payload of {len(payload)} bytes exceeds the limit of {max_bytes}")
    try:
        # msgpack >= 1.0 bounds every declared str/bin/array/map length by the buffer length, so a huge
        # declared length fails fast without allocating; the payload itself is bounded above.
        obj = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises many exception types on garbage
        raise WireError(f"{kind}: malformed msgpack ({type(exc).__name__}: {exc})") from None
    if not isinstance(obj, dict):
        raise WireError(f"{kind}: payload must be a msgpack map, got {type(obj).__name__}")
    version = obj.get("v")
    if type(version) is not int or version != WIRE_VERSION:
        raise WireError(f"{kind}: unsupported wire version {version!r} (this build speaks {WIRE_VERSION})")
    if obj.get("k") != kind:
        raise WireError(f"{kind}: message kind is {obj.get('k')!r}, expected {kind!r}")
    return obj


def _int(obj: dict, kind: str, name: str, lo: int, hi: int) -> int:
    value = obj.get(name)
    if type(value) is not int:
        raise WireError(f"{kind}.{name}: expected an int, got {type(value).__name__}")
    if not lo <= value <= hi:
        raise WireError(f"{kind}.{name}: {value} outside [{lo}, {hi}]")
    return value


def _float(obj: dict, kind: str, name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    value = obj.get(name)
    if type(value) is int:
        value = float(value)
    if type(value) is not float:
        raise WireError(f"{kind}.{name}: expected a float, got {type(value).__name__}")
    if not math.isfinite(value):
        raise WireError(f"{kind}.{name}: not finite ({value})")
    if not lo <= value <= hi:
        raise WireError(f"{kind}.{name}: {value} outside [{lo}, {hi}]")
    return value


def _str(obj: dict, kind: str, name: str, max_len: int = MAX_NAME, choices: tuple[str, ...] | None = None) -> str:
    value = obj.get(name)
    if type(value) is not str:
        raise WireError(f"{kind}.{name}: expected a str, got {type(value).__name__}")
    if len(value) > max_len:
        raise WireError(f"{kind}.{name}: longer than {max_len} characters")
    if choices is not None and value not in choices:
        raise WireError(f"{kind}.{name}: {value!r} is not one of {choices}")
    return value


def _bytes(obj: dict, kind: str, name: str, length: int | None = None, max_len: int | None = None) -> bytes:
    value = obj.get(name)
    if type(value) is not bytes:
        raise WireError(f"{kind}.{name}: expected bytes, got {type(value).__name__}")
    if length is not None and len(value) != length:
        raise WireError(f"{kind}.{name}: {len(value)} bytes, the declared shape needs {length}")
    if max_len is not None and len(value) > max_len:
        raise WireError(f"{kind}.{name}: {len(value)} bytes exceeds the limit of {max_len}")
    return value


# encoder side: the same ranges as the decoders' _int/_float/_str, on Python or numpy values
def _enc_int(value: Any, kind: str, name: str, lo: int, hi: int) -> int:
    try:
        out = operator.index(value)  # int, numpy integer, bool
    except TypeError:
        if not (isinstance(value, (float, np.floating)) and math.isfinite(value) and float(value).is_integer()):
            raise WireError(f"{kind}.{name}: expected an int, got {value!r}") from None
        out = int(value)
    if not lo <= out <= hi:
        raise WireError(f"{kind}.{name}: {out} outside [{lo}, {hi}]")
    return out


def _enc_float(value: Any, kind: str, name: str, lo: float = -math.inf, hi: float = math.inf) -> float:
    try:
        out = float(value)
    except (TypeError, ValueError):
        raise WireError(f"{kind}.{name}: expected a float, got {type(value).__name__}") from None
    if not math.isfinite(out):
        raise WireError(f"{kind}.{name}: not finite ({out})")
    if not lo <= out <= hi:
        raise WireError(f"{kind}.{name}: {out} outside [{lo}, {hi}]")
    return out


def _check_name(value: str, kind: str, name: str, max_len: int = MAX_NAME,
                choices: tuple[str, ...] | None = None) -> str:
    if not isinstance(value, str) or len(value) > max_len:
        raise WireError(f"{kind}.{name}: expected a str of at most {max_len} characters")
    if choices is not None and value not in choices:
        raise WireError(f"{kind}.{name}: {value!r} is not one of {choices}")
    return str(value)


def _enc_entries(mapping: Any, kind: str, name: str) -> dict:
    if not isinstance(mapping, dict) or len(mapping) > MAX_ENTRIES:
        raise WireError(f"{kind}.{name}: expected a map of at most {MAX_ENTRIES} entries")
    return mapping


def _finite_array(a: np.ndarray, kind: str, name: str) -> np.ndarray:
    if not np.isfinite(a).all():
        raise WireError(f"{kind}.{name}: NaN or inf")
    return a


# --------------------------------------------------------------------------------------------- emg
_EMG_MAX_BYTES = MAX_EMG_SAMPLES * MAX_EMG_CHANNELS * 4 + 1024


def encode_emg(msg: EmgChunk) -> bytes:
    """Encode an EMG chunk (samples are converted to little-endian float32; they must be finite)."""
    k = "emg"
    samples = np.ascontiguousarray(msg.samples, dtype="<f4")
    n, c = samples.shape if samples.ndim == 2 else (0, 0)
    if not (1 <= n <= MAX_EMG_SAMPLES and 1 <= c <= MAX_EMG_CHANNELS):
        raise WireError(f"emg.samples: shape {samples.shape} must be (n, C), n <= {MAX_EMG_SAMPLES}, "
                        f"C <= {MAX_EMG_CHANNELS}")
    _finite_array(samples, k, "samples")
    return _pack(k, {"seq": _enc_int(msg.seq, k, "seq", 0, MAX_ID), "t0": _enc_float(msg.t0, k, "t0"),
                     "fs": _enc_float(msg.fs, k, "fs", 1e-9, 1e7), "ch": int(c), "n": int(n), "x": samples.tobytes()},
                 _EMG_MAX_BYTES)


def decode_emg(payload: bytes) -> EmgChunk:
    obj = _unpack(payload, "emg", _EMG_MAX_BYTES)
    seq, t0, fs, ch, n, data = (obj.get(k) for k in ("seq", "t0", "fs", "ch", "n", "x"))
    # fast path (the hot one: 100 chunks/s per armband); anything unusual goes through the validators
    if not (type(seq) is int and type(t0) is float and type(fs) is float and type(ch) is int and type(n) is int
            and type(data) is bytes and 0 <= seq < 2**63 and 1 <= ch <= MAX_EMG_CHANNELS
            and 1 <= n <= MAX_EMG_SAMPLES and math.isfinite(t0) and 1e-9 <= fs <= 1e7 and len(data) == n * ch * 4):
        seq = _int(obj, "emg", "seq", 0, MAX_ID)
        t0 = _float(obj, "emg", "t0")
        fs = _float(obj, "emg", "fs", 1e-9, 1e7)
        ch = _int(obj, "emg", "ch", 1, MAX_EMG_CHANNELS)
        n = _int(obj, "emg", "n", 1, MAX_EMG_SAMPLES)
        data = _bytes(obj, "emg", "x", length=n * ch * 4)
    samples = np.frombuffer(data, dtype="<f4").reshape(n, ch)
    if not np.isfinite(samples).all():
        raise WireError("emg.x: samples contain NaN or inf")
    return EmgChunk(seq, t0, fs, samples)


# --------------------------------------------------------------------------------------------- gaze
_GAZE_MAX_BYTES = MAX_GAZE_SAMPLES * (8 + 8 + 1) + 1024


def encode_gaze(msg: GazeSamples) -> bytes:
    """Encode gaze samples: times finite and non-decreasing; valid samples' coordinates finite."""
    k = "gaze"
    t = np.ascontiguousarray(msg.t, dtype="<f8")
    xy = np.ascontiguousarray(msg.xy, dtype="<f4")
    valid = np.ascontiguousarray(msg.valid, dtype=bool)
    m = len(t) if t.ndim == 1 else 0
    if not 1 <= m <= MAX_GAZE_SAMPLES or xy.shape != (m, 2) or valid.shape != (m,):
        raise WireError(f"gaze: shapes t {t.shape}, xy {xy.shape}, valid {valid.shape} disagree or too long")
    _finite_array(t, k, "t")
    if m > 1 and (np.diff(t) < 0).any():
        raise WireError("gaze.t: times go backwards within the message")
    _finite_array(xy[valid], k, "xy (a valid sample)")
    return _pack(k, {"seq": _enc_int(msg.seq, k, "seq", 0, MAX_ID), "n": m, "t": t.tobytes(), "xy": xy.tobytes(),
                     "ok": valid.view(np.uint8).tobytes()}, _GAZE_MAX_BYTES)


def decode_gaze(payload: bytes) -> GazeSamples:
    obj = _unpack(payload, "gaze", _GAZE_MAX_BYTES)
    seq = _int(obj, "gaze", "seq", 0, MAX_ID)
    m = _int(obj, "gaze", "n", 1, MAX_GAZE_SAMPLES)
    t = np.frombuffer(_bytes(obj, "gaze", "t", length=8 * m), dtype="<f8")
    xy = np.frombuffer(_bytes(obj, "gaze", "xy", length=8 * m), dtype="<f4").reshape(m, 2)
    ok = np.frombuffer(_bytes(obj, "gaze", "ok", length=m), dtype=np.uint8)
    if not np.isfinite(t).all():
        raise WireError("gaze.t: times contain NaN or inf")
    if m > 1 and (np.diff(t) < 0).any():
        raise WireError("gaze.t: times go backwards within the message")
    if (ok > 1).any():
        raise WireError("gaze.ok: validity flags must be 0 or 1")
    valid = ok.view(bool)
    if not np.isfinite(xy[valid]).all():
        raise WireError("gaze.xy: a valid sample has NaN or inf coordinates")
    return GazeSamples(seq, t, xy, valid)


# --------------------------------------------------------------------------------------------- frame
def encode_frame(msg: SceneFrame) -> bytes:
    k = "frame"
    jpeg = bytes(msg.jpeg)
    if jpeg[:2] != JPEG_SOI:
        raise WireError("frame.jpeg: not a JPEG (missing SOI marker)")
    if len(jpeg) > MAX_JPEG_BYTES:
        raise WireError(f"frame.jpeg: {len(jpeg)} bytes exceeds the limit of {MAX_JPEG_BYTES}")
    return _pack(k, {"seq": _enc_int(msg.seq, k, "seq", 0, MAX_ID), "t": _enc_float(msg.t, k, "t"),
                     "w": _enc_int(msg.width, k, "width", 1, MAX_FRAME_SIDE),
                     "h": _enc_int(msg.height, k, "height", 1, MAX_FRAME_SIDE), "jpeg": jpeg}, MAX_JPEG_BYTES + 1024)


def decode_frame(payload: bytes) -> SceneFrame:
    obj = _unpack(payload, "frame", MAX_JPEG_BYTES + 1024)
    seq = _int(obj, "frame", "seq", 0, MAX_ID)
    t = _float(obj, "frame", "t")
    w = _int(obj, "frame", "w", 1, MAX_FRAME_SIDE)
    h = _int(obj, "frame", "h", 1, MAX_FRAME_SIDE)
    jpeg = _bytes(obj, "frame", "jpeg", max_len=MAX_JPEG_BYTES)
    if jpeg[:2] != JPEG_SOI:
        raise WireError("frame.jpeg: not a JPEG (missing SOI marker)")
    return SceneFrame(seq, t, w, h, jpeg)


def encode_frame_query(msg: FrameQuery) -> bytes:
    k = "frame_query"
    return _pack(k, {"t": _enc_float(msg.t, k, "t"),
                     "mode": _check_name(msg.mode, k, "mode", choices=FRAME_QUERY_MODES)})


def decode_frame_query(payload: bytes) -> FrameQuery:
    obj = _unpack(payload, "frame_query", MAX_SMALL_PAYLOAD)
    return FrameQuery(_float(obj, "frame_query", "t"), _str(obj, "frame_query", "mode", choices=FRAME_QUERY_MODES))


# --------------------------------------------------------------------------------------------- fixation
def encode_fixation(msg: FixationEvent) -> bytes:
    k = "fixation"
    return _pack(k, {"id": _enc_int(msg.id, k, "id", 0, MAX_ID), "t": _enc_float(msg.t, k, "t"),
                     "dur": _enc_float(msg.duration, k, "duration", 0.0), "x": _enc_float(msg.x, k, "x"),
                     "y": _enc_float(msg.y, k, "y"), "disp": _enc_float(msg.dispersion, k, "dispersion", 0.0),
                     "onset": _enc_int(msg.onset_id, k, "onset_id", -1, MAX_ID)})


def decode_fixation(payload: bytes) -> FixationEvent:
    k = "fixation"
    obj = _unpack(payload, k, MAX_SMALL_PAYLOAD)
    return FixationEvent(_int(obj, k, "id", 0, MAX_ID), _float(obj, k, "t"), _float(obj, k, "dur", 0.0),
                         _float(obj, k, "x"), _float(obj, k, "y"), _float(obj, k, "disp", 0.0),
                         _int(obj, k, "onset", -1, MAX_ID))


# --------------------------------------------------------------------------------------------- grasp
def encode_grasp(msg: GraspCommand) -> bytes:
    """Encode a grasp command; cue names are written canonically (:func:`edge.cue_names.canonical_cue`)."""
    k = "grasp"
    scores = np.ascontiguousarray(msg.scores, dtype="<f4").reshape(-1)
    if len(scores) > MAX_SCORES:
        raise WireError(f"grasp.scores: {len(scores)} scores exceeds {MAX_SCORES}")
    _finite_array(scores, k, "scores")
    if len(msg.cues) > MAX_ENTRIES:
        raise WireError(f"grasp.cues: more than {MAX_ENTRIES} cues")
    return _pack(k, {"seq": _enc_int(msg.seq, k, "seq", 0, MAX_ID), "t": _enc_float(msg.t, k, "t"),
                     "g": _enc_int(msg.grasp, k, "grasp", 0, MAX_GRASP), "name": _check_name(msg.name, k, "name"),
                     "sc": scores.tobytes(), "cues": [canonical_cue(_check_name(c, k, "cues")) for c in msg.cues],
                     "model": _check_name(msg.model_id, k, "model_id"),
                     "src": {_check_name(s, k, "source_t"): _enc_float(v, k, "source_t")
                             for s, v in _enc_entries(msg.source_t, k, "source_t").items()}})


def decode_grasp(payload: bytes) -> GraspCommand:
    k = "grasp"
    obj = _unpack(payload, k, MAX_SMALL_PAYLOAD)
    seq = _int(obj, k, "seq", 0, MAX_ID)
    t = _float(obj, k, "t")
    grasp = _int(obj, k, "g", 0, MAX_GRASP)
    name = _str(obj, k, "name")
    raw = _bytes(obj, k, "sc", max_len=4 * MAX_SCORES)
    if len(raw) % 4:
        raise WireError("grasp.sc: length is not a whole number of float32")
    # finiteness without a numpy ufunc (the per-command path of the actuator, 100 Hz: numpy's call costs dominate)
    if not all(map(math.isfinite, struct.unpack(f"<{len(raw) // 4}f", raw))):
        raise WireError("grasp.sc: scores contain NaN or inf")
    scores = np.frombuffer(raw, dtype="<f4")
    cues = obj.get("cues")
    if (type(cues) is not list or len(cues) > MAX_ENTRIES
            or not all(type(c) is str and len(c) <= MAX_NAME for c in cues)):
        raise WireError(f"grasp.cues: expected a list of at most {MAX_ENTRIES} short strings")
    model = _str(obj, k, "model")
    src = obj.get("src")
    if type(src) is not dict or len(src) > MAX_ENTRIES:
        raise WireError(f"grasp.src: expected a map of at most {MAX_ENTRIES} entries, got {type(src).__name__}")
    source_t = {}
    for s, v in src.items():
        if type(s) is not str or len(s) > MAX_NAME:
            raise WireError("grasp.src: keys must be short strings")
        if type(v) not in (int, float):
            raise WireError(f"grasp.src[{s!r}]: expected a number, got {type(v).__name__}")
        source_t[s] = _float(src, k, s)
    return GraspCommand(seq, t, grasp, name, scores, tuple(canonical_cue(c) for c in cues), model, source_t)


# --------------------------------------------------------------------------------------------- clock
def encode_clock_probe(msg: ClockProbe) -> bytes:
    k = "clock_probe"
    return _pack(k, {"id": _enc_int(msg.id, k, "id", 0, MAX_ID), "t0": _enc_float(msg.t0, k, "t0")})


def decode_clock_probe(payload: bytes) -> ClockProbe:
    obj = _unpack(payload, "clock_probe", MAX_SMALL_PAYLOAD)
    return ClockProbe(_int(obj, "clock_probe", "id", 0, MAX_ID), _float(obj, "clock_probe", "t0"))


def encode_clock_reply(msg: ClockReply) -> bytes:
    k = "clock_reply"
    return _pack(k, {"id": _enc_int(msg.id, k, "id", 0, MAX_ID), "t0": _enc_float(msg.t0, k, "t0"),
                     "t1": _enc_float(msg.t1, k, "t1"), "t2": _enc_float(msg.t2, k, "t2")})


def decode_clock_reply(payload: bytes) -> ClockReply:
    k = "clock_reply"
    obj = _unpack(payload, k, MAX_SMALL_PAYLOAD)
    return ClockReply(_int(obj, k, "id", 0, MAX_ID), _float(obj, k, "t0"), _float(obj, k, "t1"),
                      _float(obj, k, "t2"))


# --------------------------------------------------------------------------------------------- posture
def encode_posture(msg: PostureEvent) -> bytes:
    k = "posture"
    return _pack(k, {"t": _enc_float(msg.t, k, "t"), "g": _enc_int(msg.grasp, k, "grasp", 0, MAX_GRASP),
                     "name": _check_name(msg.name, k, "name"), "why": _check_name(msg.reason, k, "reason"),
                     "cseq": _enc_int(msg.command_seq, k, "command_seq", -1, MAX_ID)})


def decode_posture(payload: bytes) -> PostureEvent:
    k = "posture"
    obj = _unpack(payload, k, MAX_SMALL_PAYLOAD)
    return PostureEvent(_float(obj, k, "t"), _int(obj, k, "g", 0, MAX_GRASP), _str(obj, k, "name"), _str(obj, k, "why"),
                        _int(obj, k, "cseq", -1, MAX_ID))


# --------------------------------------------------------------------------------------------- cue
def encode_cue(msg: ProtocolCue) -> bytes:
    k = "cue"
    return _pack(k, {"seq": _enc_int(msg.seq, k, "seq", 0, MAX_ID), "t": _enc_float(msg.t, k, "t"),
                     "dur": _enc_float(msg.duration, k, "duration", 0.0),
                     "ph": _check_name(msg.phase, k, "phase", choices=CUE_PHASES),
                     "task": _enc_int(msg.task, k, "task", -1, MAX_INDEX),
                     "g": _enc_int(msg.grasp, k, "grasp", 0, MAX_GRASP),
                     "gname": _check_name(msg.grasp_name, k, "grasp_name"), "obj": _check_name(msg.object, k, "object"),
                     "rep": _enc_int(msg.repetition, k, "repetition", 0, MAX_INDEX),
                     "ev": _check_name(msg.event, k, "event", choices=CUE_EVENTS),
                     "run": _check_name(msg.run_id, k, "run_id")})


def decode_cue(payload: bytes) -> ProtocolCue:
    k = "cue"
    obj = _unpack(payload, k, MAX_SMALL_PAYLOAD)
    return ProtocolCue(_int(obj, k, "seq", 0, MAX_ID), _float(obj, k, "t"), _float(obj, k, "dur", 0.0),
                       _str(obj, k, "ph", choices=CUE_PHASES), _int(obj, k, "task", -1, MAX_INDEX),
                       _int(obj, k, "g", 0, MAX_GRASP), _str(obj, k, "gname"), _str(obj, k, "obj"),
                       _int(obj, k, "rep", 0, MAX_INDEX), _str(obj, k, "ev", choices=CUE_EVENTS),
                       _str(obj, k, "run"))


# --------------------------------------------------------------------------------------------- health
def encode_health(msg: Health) -> bytes:
    """Encode a health message (the free-text ``message`` is cut to 1,024 characters)."""
    k = "health"
    return _pack(k, {"dev": _check_name(msg.device, k, "device"), "t": _enc_float(msg.t, k, "t"),
                     "up": _enc_float(msg.uptime, k, "uptime", 0.0),
                     "st": _check_name(msg.status, k, "status", choices=HEALTH_STATUS),
                     "cnt": {_check_name(n, k, "counters"): _enc_int(v, k, f"counters[{n!r}]", 0, MAX_UINT64)
                             for n, v in _enc_entries(msg.counters, k, "counters").items()},
                     "rate": {_check_name(n, k, "rates"): _enc_float(v, k, f"rates[{n!r}]")
                              for n, v in _enc_entries(msg.rates, k, "rates").items()},
                     "msg": str(msg.message)[:1024]})


def decode_health(payload: bytes) -> Health:
    k = "health"
    obj = _unpack(payload, k, MAX_SMALL_PAYLOAD)
    device = _str(obj, k, "dev")
    t = _float(obj, k, "t")
    uptime = _float(obj, k, "up", 0.0)
    status = _str(obj, k, "st", choices=HEALTH_STATUS)
    counters, rates = obj.get("cnt"), obj.get("rate")
    if type(counters) is not dict or type(rates) is not dict or max(len(counters), len(rates)) > MAX_ENTRIES:
        raise WireError(f"health.cnt/rate: expected maps of at most {MAX_ENTRIES} entries")
    for n, v in counters.items():
        if type(n) is not str or len(n) > MAX_NAME or type(v) is not int or v < 0:
            raise WireError(f"health.cnt[{n!r}]: expected str -> int >= 0")
    for n in rates:
        if type(n) is not str or len(n) > MAX_NAME:
            raise WireError(f"health.rate[{n!r}]: keys must be short strings")
        _float(rates, k, n)
    return Health(device, t, uptime, status, dict(counters), {n: float(v) for n, v in rates.items()},
                  _str(obj, k, "msg", max_len=1024))


# --------------------------------------------------------------------------------------------- segment
def encode_segment(msg: SegmentResult) -> bytes:
    k = "segment"
    contour = np.ascontiguousarray(msg.contour, dtype="<f4")
    if contour.ndim != 2 or contour.shape[1] != 2 or not 3 <= len(contour) <= MAX_CONTOUR:
        raise WireError(f"segment.contour: expected (n, 2) with 3 <= n <= {MAX_CONTOUR}, got {contour.shape}")
    if not np.isfinite(contour).all():
        raise WireError("segment.contour: NaN or inf")
    if len(msg.box) != 4:
        raise WireError("segment.box: needs 4 values")
    return _pack(k, {"id": _enc_int(msg.fixation_id, k, "fixation_id", 0, MAX_ID), "t": _enc_float(msg.t, k, "t"),
                     "ft": _enc_float(msg.frame_t, k, "frame_t"),
                     "w": _enc_int(msg.width, k, "width", 1, MAX_FRAME_SIDE),
                     "h": _enc_int(msg.height, k, "height", 1, MAX_FRAME_SIDE), "n": len(contour),
                     "ct": contour.tobytes(), "box": [_enc_float(v, k, "box") for v in msg.box],
                     "cost": _enc_float(msg.cost, k, "cost")})


def decode_segment(payload: bytes) -> SegmentResult:
    k = "segment"
    obj = _unpack(payload, k, MAX_SMALL_PAYLOAD)
    fid = _int(obj, k, "id", 0, MAX_ID)
    t, frame_t = _float(obj, k, "t"), _float(obj, k, "ft")
    width, height = _int(obj, k, "w", 1, MAX_FRAME_SIDE), _int(obj, k, "h", 1, MAX_FRAME_SIDE)
    n = _int(obj, k, "n", 3, MAX_CONTOUR)
    contour = np.frombuffer(_bytes(obj, k, "ct", length=8 * n), dtype="<f4").reshape(n, 2)
    if not np.isfinite(contour).all():
        raise WireError("segment.ct: contour contains NaN or inf")
    box = obj.get("box")
    if type(box) is not list or len(box) != 4 or not all(type(v) in (int, float) for v in box):
        raise WireError("segment.box: expected 4 numbers")
    box_t = tuple(_float({"box": v}, k, "box") for v in box)
    return SegmentResult(fid, t, frame_t, width, height, contour, box_t, _float(obj, k, "cost"))


# --------------------------------------------------------------------------------------------- hand_feedback
def _f32_vector(value: Any, kind: str, name: str, n: int | None, max_n: int, allow_nan: bool) -> np.ndarray:
    a = np.ascontiguousarray(value, dtype="<f4").reshape(-1)
    if (n is not None and len(a) != n) or len(a) > max_n:
        raise WireError(f"{kind}.{name}: {len(a)} values, expected {n if n is not None else f'at most {max_n}'}")
    if not np.isfinite(a).all() and (not allow_nan or np.isinf(a).any()):  # (one ufunc in the common case)
        raise WireError(f"{kind}.{name}: {'inf' if allow_nan else 'NaN or inf'}")
    return a


def encode_hand_feedback(msg: HandFeedback) -> bytes:
    k = "hand_feedback"
    joints = [_check_name(j, k, "joints") for j in msg.joints]
    n = len(joints)
    if not 1 <= n <= MAX_HAND_JOINTS:
        raise WireError(f"{k}.joints: {n} joints, expected 1..{MAX_HAND_JOINTS}")
    arrays = {"pos": _f32_vector(msg.position, k, "position", n, n, False),
              "cur": _f32_vector(msg.current, k, "current", n, n, True),
              "vel": _f32_vector(msg.velocity, k, "velocity", n, n, True),
              "touch": _f32_vector(msg.touch, k, "touch", None, MAX_TOUCH, False),
              "tgt": _f32_vector(msg.target, k, "target", n, n, True)}
    return _pack(k, {"hv": HAND_FEEDBACK_VERSION, "seq": _enc_int(msg.seq, k, "seq", 0, MAX_ID),
                     "t": _enc_float(msg.t, k, "t"), "hand": _check_name(msg.hand, k, "hand"), "j": joints,
                     **{f: a.tobytes() for f, a in arrays.items()},
                     "hc": _enc_int(msg.hot_cold, k, "hot_cold", 0, 255),
                     "lim": _enc_int(msg.limited, k, "limited", 0, 2**32 - 1),
                     "g": _enc_int(msg.grasp, k, "grasp", 0, MAX_GRASP), "gname": _check_name(msg.grasp_name, k,
                                                                                             "grasp_name")})


class HandFeedbackEncoder:
    """``hand_feedback`` payloads of one hand from plain float sequences: the bytes :func:`encode_hand_feedback`
    gives for the same values (same checks, same float32 rounding, same map order), without building arrays.

    For a driver's per-reply path (50..1000 Hz): the hand name and joints are checked once, and a reply's
    fields need no numpy (whose per-call cost dominates when a thread wakes with cold caches). ``None`` for
    ``current``, ``velocity`` or ``target`` is the all-NaN vector (not reported / a built-in grip runs), for
    ``touch`` no touch data."""

    KIND = "hand_feedback"

    def __init__(self, hand: str, joints: tuple[str, ...]) -> None:
        k = self.KIND
        self.hand = _check_name(hand, k, "hand")
        self.joints = [_check_name(j, k, "joints") for j in joints]
        self.n = len(self.joints)
        if not 1 <= self.n <= MAX_HAND_JOINTS:
            raise WireError(f"{k}.joints: {self.n} joints, expected 1..{MAX_HAND_JOINTS}")
        self._nan = np.full(self.n, np.nan, "<f4").tobytes()

    def _vector(self, values: Any, name: str, allow_nan: bool, n: int | None, max_n: int,
                absent: bytes | None = None) -> bytes:
        k = self.KIND
        if values is None:
            if absent is None:
                raise WireError(f"{k}.{name}: expected {n} values, got None")
            return absent
        count = len(values)
        if (n is not None and count != n) or count > max_n:
            raise WireError(f"{k}.{name}: {count} values, expected {n if n is not None else f'at most {max_n}'}")
        try:
            out = struct.pack(f"<{count}f", *values)
        except OverflowError:  # beyond float32: numpy's cast would give inf, rejected the same way
            raise WireError(f"{k}.{name}: {'inf' if allow_nan else 'NaN or inf'}") from None
        if not all(map(math.isfinite, values)) and (not allow_nan or any(map(math.isinf, values))):
            raise WireError(f"{k}.{name}: {'inf' if allow_nan else 'NaN or inf'}")
        return out

    def encode(self, seq: int, t: float, position: Any, current: Any, velocity: Any, touch: Any, target: Any,
               hot_cold: int, limited: int, grasp: int, grasp_name: str) -> bytes:
        k, n = self.KIND, self.n
        return _pack(k, {"hv": HAND_FEEDBACK_VERSION, "seq": _enc_int(seq, k, "seq", 0, MAX_ID),
                         "t": _enc_float(t, k, "t"), "hand": self.hand, "j": self.joints,
                         "pos": self._vector(position, "position", False, n, n),
                         "cur": self._vector(current, "current", True, n, n, self._nan),
                         "vel": self._vector(velocity, "velocity", True, n, n, self._nan),
                         "touch": self._vector(touch, "touch", False, None, MAX_TOUCH, b""),
                         "tgt": self._vector(target, "target", True, n, n, self._nan),
                         "hc": _enc_int(hot_cold, k, "hot_cold", 0, 255),
                         "lim": _enc_int(limited, k, "limited", 0, 2**32 - 1),
                         "g": _enc_int(grasp, k, "grasp", 0, MAX_GRASP),
                         "gname": _check_name(grasp_name, k, "grasp_name")})


def decode_hand_feedback(payload: bytes) -> HandFeedback:
    k = "hand_feedback"
    obj = _unpack(payload, k, MAX_SMALL_PAYLOAD)
    if type(obj.get("hv")) is not int or obj["hv"] != HAND_FEEDBACK_VERSION:
        raise WireError(f"{k}: unsupported schema hv={obj.get('hv')!r} (this build reads {HAND_FEEDBACK_VERSION})")
    joints = obj.get("j")
    if (type(joints) is not list or not 1 <= len(joints) <= MAX_HAND_JOINTS
            or not all(type(j) is str and len(j) <= MAX_NAME for j in joints)):
        raise WireError(f"{k}.j: expected a list of 1..{MAX_HAND_JOINTS} joint names")
    n = len(joints)

    def vec(name: str, allow_nan: bool, length: int | None = None) -> np.ndarray:
        raw = _bytes(obj, k, name, length=None if length is None else 4 * length, max_len=4 * MAX_TOUCH)
        if len(raw) % 4:
            raise WireError(f"{k}.{name}: length is not a whole number of float32")
        a = np.frombuffer(raw, dtype="<f4")
        if not np.isfinite(a).all() and (not allow_nan or np.isinf(a).any()):
            raise WireError(f"{k}.{name}: {'inf' if allow_nan else 'NaN or inf'}")
        return a

    return HandFeedback(_int(obj, k, "seq", 0, MAX_ID), _float(obj, k, "t"), _str(obj, k, "hand"), tuple(joints),
                        vec("pos", False, n), vec("cur", True, n), vec("vel", True, n), vec("touch", False),
                        vec("tgt", True, n), _int(obj, k, "hc", 0, 255), _int(obj, k, "lim", 0, 2**32 - 1),
                        _int(obj, k, "g", 0, MAX_GRASP), _str(obj, k, "gname"))


# --------------------------------------------------------------------------------------------- dispatch
ENCODERS = {EmgChunk: encode_emg, GazeSamples: encode_gaze, SceneFrame: encode_frame, FrameQuery: encode_frame_query,
            FixationEvent: encode_fixation, GraspCommand: encode_grasp, ClockProbe: encode_clock_probe,
            ClockReply: encode_clock_reply, PostureEvent: encode_posture, ProtocolCue: encode_cue,
            Health: encode_health, SegmentResult: encode_segment, HandFeedback: encode_hand_feedback}
DECODERS = {"emg": decode_emg, "gaze": decode_gaze, "frame": decode_frame, "frame_query": decode_frame_query,
            "fixation": decode_fixation, "grasp": decode_grasp, "clock_probe": decode_clock_probe,
            "clock_reply": decode_clock_reply, "posture": decode_posture, "cue": decode_cue, "health": decode_health,
            "segment": decode_segment, "hand_feedback": decode_hand_feedback}

Message = (EmgChunk | GazeSamples | SceneFrame | FrameQuery | FixationEvent | GraspCommand | ClockProbe | ClockReply
           | PostureEvent | ProtocolCue | Health | SegmentResult | HandFeedback)


def encode(msg: Message) -> bytes:
    """Encode any message (dispatch on its dataclass)."""
    try:
        encoder = ENCODERS[type(msg)]
    except KeyError:
        raise WireError(f"no encoder for {type(msg).__name__}") from None
    return encoder(msg)


def peek_kind(payload: bytes) -> str:
    """The kind tag of a payload without validating the fields (raises WireError on garbage)."""
    try:
        obj = msgpack.unpackb(payload, raw=False, max_bin_len=MAX_JPEG_BYTES + 1024, max_ext_len=0)
    except Exception as exc:
        raise WireError(f"malformed msgpack ({type(exc).__name__})") from None
    kind = obj.get("k") if isinstance(obj, dict) else None
    if type(kind) is not str or kind not in DECODERS:  # (an unhashable tag must not raise TypeError)
        raise WireError(f"unknown message kind {kind!r}")
    return kind


def decode(payload: bytes) -> Message:
    """Decode a payload of any kind (dispatch on its kind tag)."""
    return DECODERS[peek_kind(payload)](payload)
