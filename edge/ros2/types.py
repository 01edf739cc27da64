"""The ROS 2 message types the project speaks: ``.msg`` definitions, DDS names, RIHS01 hashes, ``ros2msg`` schemas.

Definitions are the ROS 2 Jazzy ``.msg`` files (comments and constants left out: none of these types has a
constant). A definition is parsed once into :class:`MsgDef` (fields of :class:`FieldType`), which drives both the
CDR codec (:mod:`edge.ros2.cdr`) and the type hash.

Type hash (REP 2011, ``rosidl_generator_type_description``): SHA-256 of the JSON type description
``{"type_description": {"type_name", "fields": [{"name", "type": {"type_id", "capacity", "string_capacity",
"nested_type_name"}}]}, "referenced_type_descriptions": [... every nested type, sorted by name]}`` written by
``json.dumps`` with its default separators and keys in that order, hex, prefixed ``RIHS01_``. Field type ids are
``type_description_interfaces/msg/FieldType``'s: nested 1, int8 2 ... float64 11, char 13, bool 15, byte 16, string
17; + 48 for a fixed array (capacity = its length), + 144 for an unbounded sequence. Checked in the tests against
the hashes ROS publishes for ``std_msgs/msg/String`` (rmw_zenoh's design document) and
``sensor_msgs/msg/JointState``.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from functools import cache


class Ros2Error(ValueError):
    """Bad ROS 2 input: an unknown type, a payload that is not valid CDR of its type, a bad name or domain."""


#: primitive -> (struct code, size in bytes); char is uint8 in ROS 2, byte is an octet
PRIMITIVES: dict[str, tuple[str, int]] = {
    "bool": ("?", 1), "byte": ("B", 1), "char": ("B", 1), "int8": ("b", 1), "uint8": ("B", 1),
    "int16": ("h", 2), "uint16": ("H", 2), "int32": ("i", 4), "uint32": ("I", 4), "int64": ("q", 8),
    "uint64": ("Q", 8), "float32": ("f", 4), "float64": ("d", 8),
}
_TYPE_IDS = {"int8": 2, "uint8": 3, "int16": 4, "uint16": 5, "int32": 6, "uint32": 7, "int64": 8, "uint64": 9,
             "float32": 10, "float64": 11, "char": 13, "bool": 15, "byte": 16, "string": 17}
_NESTED_ID, _ARRAY_OFFSET, _SEQUENCE_OFFSET = 1, 48, 144

#: full type name -> .msg text (nested types written as ``pkg/Name``, as in the ROS sources)
DEFINITIONS: dict[str, str] = {
    "builtin_interfaces/msg/Time": "int32 sec\nuint32 nanosec\n",
    "std_msgs/msg/Header": "builtin_interfaces/Time stamp\nstring frame_id\n",
    "std_msgs/msg/String": "string data\n",
    "std_msgs/msg/MultiArrayDimension": "string label\nuint32 size\nuint32 stride\n",
    "std_msgs/msg/MultiArrayLayout": "MultiArrayDimension[] dim\nuint32 data_offset\n",
    "std_msgs/msg/Float32MultiArray": "MultiArrayLayout layout\nfloat32[] data\n",
    "sensor_msgs/msg/JointState": ("std_msgs/Header header\nstring[] name\nfloat64[] position\nfloat64[] velocity\n"
                                   "float64[] effort\n"),
    "sensor_msgs/msg/CompressedImage": "std_msgs/Header header\nstring format\nuint8[] data\n",
    "geometry_msgs/msg/Point": "float64 x\nfloat64 y\nfloat64 z\n",
    "geometry_msgs/msg/PointStamped": "std_msgs/Header header\nPoint point\n",
}
MESSAGE_TYPES = tuple(DEFINITIONS)


@dataclass(frozen=True)
class FieldType:
    """``base``: a primitive, ``"string"`` or a full nested type name; ``array``: None (one value), -1 (unbounded
    sequence ``T[]``) or N (fixed array ``T[N]``)."""

    base: str
    array: int | None = None

    @property
    def nested(self) -> bool:
        return self.base not in PRIMITIVES and self.base != "string"


@dataclass(frozen=True)
class MsgDef:
    name: str  # full type name, e.g. "std_msgs/msg/String"
    fields: tuple[tuple[str, FieldType], ...]
    text: str  # the .msg text


def _resolve(type_text: str, package: str) -> str:
    if type_text in PRIMITIVES or type_text == "string":
        return type_text
    parts = type_text.split("/")
    if len(parts) == 1:
        return f"{package}/msg/{parts[0]}"
    if len(parts) == 2:
        return f"{parts[0]}/msg/{parts[1]}"
    return type_text


def _parse_field_type(text: str, package: str, where: str) -> FieldType:
    base, array = text, None
    if text.endswith("]"):
        base, _, count = text[:-1].partition("[")
        if count == "":
            array = -1
        elif count.isdigit() and int(count) > 0:
            array = int(count)
        else:  # bounded sequences and strings are not used by the project's types
            raise Ros2Error(f"{where}: unsupported array {text!r}")
    return FieldType(_resolve(base, package), array)


@cache
def definition(type_name: str) -> MsgDef:
    """The parsed definition of a full type name (``pkg/msg/Name``); Ros2Error for an unknown type."""
    text = DEFINITIONS.get(type_name)
    if text is None:
        raise Ros2Error(f"unknown ROS 2 message type {type_name!r} (known: {', '.join(MESSAGE_TYPES)})")
    package = type_name.split("/")[0]
    fields = []
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if not line:
            continue
        type_text, name = line.split()
        fields.append((name, _parse_field_type(type_text, package, type_name)))
    return MsgDef(type_name, tuple(fields), text)


def dependencies(type_name: str) -> list[str]:
    """Every nested type ``type_name`` uses, transitively, in first-use order (depth first)."""
    seen: list[str] = []

    def visit(name: str) -> None:
        for _, ftype in definition(name).fields:
            if ftype.nested and ftype.base not in seen:
                seen.append(ftype.base)
                visit(ftype.base)

    visit(type_name)
    return seen


def _description(type_name: str) -> dict:
    fields = []
    for name, ftype in definition(type_name).fields:
        tid = _NESTED_ID if ftype.nested else _TYPE_IDS[ftype.base]
        capacity = 0
        if ftype.array == -1:
            tid += _SEQUENCE_OFFSET
        elif ftype.array is not None:
            tid += _ARRAY_OFFSET
            capacity = ftype.array
        fields.append({"name": name, "type": {"type_id": tid, "capacity": capacity, "string_capacity": 0,
                                              "nested_type_name": ftype.base if ftype.nested else ""}})
    return {"type_name": type_name, "fields": fields}


def type_description_json(type_name: str) -> str:
    """The JSON text the RIHS01 hash is taken over (REP 2011)."""
    description = {"type_description": _description(type_name),
                   "referenced_type_descriptions": [_description(n) for n in sorted(dependencies(type_name))]}
    return json.dumps(description)


@cache
def type_hash(type_name: str) -> str:
    """``RIHS01_<sha256 hex>`` of a message type, computed from its type description."""
    return "RIHS01_" + hashlib.sha256(type_description_json(type_name).encode()).hexdigest()


def dds_type_name(type_name: str) -> str:
    """``std_msgs/msg/String`` -> ``std_msgs::msg::dds_::String_`` (the name rmw_zenoh puts in its keys)."""
    definition(type_name)
    package, kind, name = type_name.split("/")
    return f"{package}::{kind}::dds_::{name}_"


def msg_schema(type_name: str) -> str:
    """The ``ros2msg`` schema text of MCAP (and ``ros2 bag``): the type's .msg text, then each dependency after a
    line of 80 ``=`` and ``MSG: pkg/Name``."""
    parts = [definition(type_name).text]
    for dep in dependencies(type_name):
        package, _, name = dep.split("/")
        parts.append(f"{'=' * 80}\nMSG: {package}/{name}\n{definition(dep).text}")
    return "".join(parts)
