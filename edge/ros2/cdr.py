"""CDR (XCDR1, little endian) encoding of the messages of :mod:`edge.ros2.types`, as ROS 2 and rmw_zenoh send them.

Layout: a 4-byte encapsulation header ``00 01 00 00`` (CDR_LE), then the fields in order. Every primitive is
aligned to its own size (8 for float64 / int64) counted from the end of the header; a string is a uint32 length
that counts its terminating NUL, the UTF-8 bytes and the NUL; a sequence is a uint32 count and its elements; a
fixed array is its elements. Nothing pads the end.

Values are dicts of field name -> value (nested messages are dicts too). :func:`encode` fills a missing field with
its zero (0, "", empty sequence, zero message) and refuses an unknown one; primitive sequences may be lists or numpy
arrays (``uint8[]`` / ``byte[]`` also bytes). :func:`decode` returns primitive sequences as numpy arrays (``uint8[]``
as bytes) and raises :class:`edge.ros2.types.Ros2Error` for a payload that is not a whole valid message: wrong
header, any declared length past the end, a string without its NUL or not UTF-8, trailing bytes beyond alignment.
"""

from __future__ import annotations

import struct
from collections.abc import Mapping
from typing import Any

import numpy as np

from edge.ros2.types import PRIMITIVES, FieldType, Ros2Error, definition

ENCAPSULATION = b"\x00\x01\x00\x00"  # CDR_LE, options 0
_HEADER = len(ENCAPSULATION)
_U32 = struct.Struct("<I")
_STRUCTS = {name: struct.Struct("<" + code) for name, (code, _) in PRIMITIVES.items()}
_DTYPES = {"bool": "?", "byte": "u1", "char": "u1", "int8": "i1", "uint8": "u1", "int16": "<i2", "uint16": "<u2",
           "int32": "<i4", "uint32": "<u4", "int64": "<i8", "uint64": "<u8", "float32": "<f4", "float64": "<f8"}
_OCTETS = ("uint8", "byte")


# ------------------------------------------------------------------------------------------------ encode
class _Writer:
    __slots__ = ("buf",)

    def __init__(self) -> None:
        self.buf = bytearray(ENCAPSULATION)

    def align(self, size: int) -> None:
        pad = -(len(self.buf) - _HEADER) % size
        if pad:
            self.buf += b"\x00" * pad

    def primitive(self, base: str, value: Any, where: str) -> None:
        size = PRIMITIVES[base][1]
        self.align(size)
        try:
            self.buf += _STRUCTS[base].pack(value)
        except (struct.error, TypeError) as exc:
            raise Ros2Error(f"{where}: {value!r} is not a {base} ({exc})") from None

    def string(self, value: Any, where: str) -> None:
        if not isinstance(value, str):
            raise Ros2Error(f"{where}: expected a str, got {type(value).__name__}")
        data = value.encode()
        if b"\x00" in data:
            raise Ros2Error(f"{where}: a string may not contain NUL")
        self.align(4)
        self.buf += _U32.pack(len(data) + 1) + data + b"\x00"

    def count(self, n: int) -> None:
        self.align(4)
        self.buf += _U32.pack(n)


def _encode_field(w: _Writer, ftype: FieldType, value: Any, where: str) -> None:
    if ftype.array is None:
        _encode_one(w, ftype.base, value, where)
        return
    if ftype.base in PRIMITIVES:
        if ftype.base in _OCTETS and isinstance(value, (bytes, bytearray, memoryview)):
            data = bytes(value)
        else:
            try:
                arr = np.asarray(value, dtype=_DTYPES[ftype.base])
            except (TypeError, ValueError, OverflowError) as exc:
                raise Ros2Error(f"{where}: not a sequence of {ftype.base} ({exc})") from None
            if arr.ndim != 1:
                raise Ros2Error(f"{where}: expected a 1-D sequence of {ftype.base}, got shape {arr.shape}")
            data = arr.tobytes()
        n = len(data) // PRIMITIVES[ftype.base][1]
        _check_length(ftype, n, where)
        if ftype.array == -1:
            w.count(n)
        if n:
            w.align(PRIMITIVES[ftype.base][1])
            w.buf += data
        return
    items = list(value)
    _check_length(ftype, len(items), where)
    if ftype.array == -1:
        w.count(len(items))
    for i, item in enumerate(items):
        _encode_one(w, ftype.base, item, f"{where}[{i}]")


def _check_length(ftype: FieldType, n: int, where: str) -> None:
    if ftype.array not in (None, -1) and n != ftype.array:
        raise Ros2Error(f"{where}: a fixed array of {ftype.array}, got {n} values")
    if n > 0xFFFFFFFF:
        raise Ros2Error(f"{where}: {n} elements exceed a CDR sequence")


def _encode_one(w: _Writer, base: str, value: Any, where: str) -> None:
    if base in PRIMITIVES:
        w.primitive(base, value, where)
    elif base == "string":
        w.string(value, where)
    else:
        _encode_struct(w, base, value, where)


def _encode_struct(w: _Writer, type_name: str, value: Any, where: str) -> None:
    msg = definition(type_name)
    if value is None:
        value = {}
    if not isinstance(value, Mapping):
        raise Ros2Error(f"{where}: expected a mapping of fields of {type_name}, got {type(value).__name__}")
    names = {name for name, _ in msg.fields}
    unknown = [k for k in value if k not in names]
    if unknown:
        raise Ros2Error(f"{where}: {type_name} has no field {unknown[0]!r}")
    for name, ftype in msg.fields:
        field_value = value.get(name)
        if field_value is None:
            field_value = _zero(ftype)
        _encode_field(w, ftype, field_value, f"{where}.{name}" if where else name)


def _zero(ftype: FieldType) -> Any:
    if ftype.array == -1:
        return ()
    one: Any = 0 if ftype.base in PRIMITIVES else ("" if ftype.base == "string" else {})
    if ftype.base == "bool":
        one = False
    if ftype.base in ("float32", "float64"):
        one = 0.0
    return one if ftype.array is None else [one] * ftype.array


def encode(type_name: str, value: Mapping[str, Any] | None) -> bytes:
    """CDR bytes (with the encapsulation header) of a message ``value`` of ``type_name``."""
    w = _Writer()
    _encode_struct(w, type_name, value, "")
    return bytes(w.buf)


# ------------------------------------------------------------------------------------------------ decode
class _Reader:
    __slots__ = ("data", "pos", "type_name")

    def __init__(self, data: bytes, type_name: str) -> None:
        self.data, self.pos, self.type_name = data, _HEADER, type_name

    def fail(self, where: str, why: str) -> Ros2Error:
        return Ros2Error(f"{self.type_name} CDR: {where}: {why} (at byte {self.pos} of {len(self.data)})")

    def align(self, size: int) -> None:
        self.pos += -(self.pos - _HEADER) % size

    def take(self, n: int, where: str) -> bytes:
        if n < 0 or self.pos + n > len(self.data):
            raise self.fail(where, f"needs {n} bytes, the payload ends first")
        out = self.data[self.pos:self.pos + n]
        self.pos += n
        return out

    def primitive(self, base: str, where: str) -> Any:
        size = PRIMITIVES[base][1]
        self.align(size)
        value = _STRUCTS[base].unpack(self.take(size, where))[0]
        if base == "bool" and self.data[self.pos - 1] > 1:
            raise self.fail(where, "a bool must be 0 or 1")
        return value

    def count(self, where: str, element_size: int) -> int:
        self.align(4)
        n = _U32.unpack(self.take(4, where))[0]
        if n * element_size > len(self.data) - self.pos:  # a huge declared count fails before allocating
            raise self.fail(where, f"declares {n} elements, more than the payload holds")
        return n

    def string(self, where: str) -> str:
        self.align(4)
        n = _U32.unpack(self.take(4, where))[0]
        if n == 0:
            raise self.fail(where, "a string length counts its NUL, so it is at least 1")
        raw = self.take(n, where)
        if raw[-1] != 0:
            raise self.fail(where, "string without its terminating NUL")
        try:
            return raw[:-1].decode()
        except UnicodeDecodeError:
            raise self.fail(where, "string is not UTF-8") from None


def _decode_field(r: _Reader, ftype: FieldType, where: str) -> Any:
    if ftype.array is None:
        return _decode_one(r, ftype.base, where)
    if ftype.base in PRIMITIVES:
        size = PRIMITIVES[ftype.base][1]
        n = r.count(where, size) if ftype.array == -1 else ftype.array
        if n == 0:
            return b"" if ftype.base in _OCTETS else np.zeros(0, _DTYPES[ftype.base])
        r.align(size)
        raw = r.take(n * size, where)
        if ftype.base in _OCTETS:
            return raw
        arr = np.frombuffer(raw, dtype=_DTYPES[ftype.base])
        if ftype.base == "bool" and (arr.view("u1") > 1).any():
            raise r.fail(where, "a bool must be 0 or 1")
        return arr
    n = r.count(where, 1) if ftype.array == -1 else ftype.array
    return [_decode_one(r, ftype.base, f"{where}[{i}]") for i in range(n)]


def _decode_one(r: _Reader, base: str, where: str) -> Any:
    if base in PRIMITIVES:
        return r.primitive(base, where)
    if base == "string":
        return r.string(where)
    return _decode_struct(r, base, where)


def _decode_struct(r: _Reader, type_name: str, where: str) -> dict[str, Any]:
    return {name: _decode_field(r, ftype, f"{where}.{name}" if where else name)
            for name, ftype in definition(type_name).fields}


def decode(type_name: str, payload: bytes | bytearray | memoryview) -> dict[str, Any]:
    """The message of ``type_name`` in CDR ``payload`` (encapsulation header included), as a dict of fields."""
    definition(type_name)  # an unknown type is the caller's error, named as such
    data = bytes(payload)
    if len(data) < _HEADER:
        raise Ros2Error(f"{type_name} CDR: {len(data)} bytes, shorter than the encapsulation header")
    if data[:2] != ENCAPSULATION[:2]:
        raise Ros2Error(f"{type_name} CDR: encapsulation {data[:2].hex()} is not CDR little endian (0001)")
    r = _Reader(data, type_name)
    value = _decode_struct(r, type_name, "")
    if len(data) - r.pos >= 8:  # at most alignment padding may follow the last field
        raise r.fail("end", f"{len(data) - r.pos} bytes after the last field")
    return value
